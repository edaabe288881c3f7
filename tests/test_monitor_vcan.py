"""``driveline-rt monitor`` on real SocketCAN: the service publishes on vcan0, the monitor shows it.

Part of the vcan suite (``-m vcan``, run by scripts/run-vcan-tests). No timing is asserted:
system calls are slow inside user-mode Linux.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import pytest

pytestmark = pytest.mark.vcan
CHANNEL = os.environ.get("DRIVELINE_VCAN", "vcan0")


def test_monitor_shows_what_the_service_publishes_on_vcan(tmp_path):
    cli = [sys.executable, "-m", "driveline_rt"]
    service_log = (tmp_path / "service.log").open("w")
    service = subprocess.Popen([*cli, "run", "--channel", CHANNEL], stdout=subprocess.DEVNULL,
                               stderr=service_log)
    try:
        monitor = subprocess.run([*cli, "monitor", "--channel", CHANNEL, "--duration", "6"],
                                 capture_output=True, text=True, timeout=180)
    finally:
        service.send_signal(signal.SIGTERM)
        service.wait(timeout=60)
    assert monitor.returncode == 0, monitor.stderr
    out = monitor.stdout
    # No input frames on the bus: the service says so instead of publishing a torque.
    assert "valid NO" in out and "shaft torque   -" in out
    assert re.search(r"invalid inputs: .*engine torque", out)
    est1 = re.search(r"DRV_EST1\s+(\d+)", out)
    assert est1 and int(est1.group(1)) > 10, out
    assert re.search(r"DRV_STATUS\s+[1-9]", out), out

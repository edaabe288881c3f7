"""The soak on the host: a short offline + live run of ``driveline-rt soak`` on python-can's
virtual bus, and proof that its checks catch a lost frame, tick or send. The 30 s CI version on
real SocketCAN is tests/test_soak_vcan.py; the hour-long one is run by hand (docs/faults.md)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from simcache import simulate_cached

from driveline_rt.analysis.soak import repeated_frames, soak_live, soak_offline
from driveline_rt.can.j1939 import make_can_id
from driveline_rt.onboard.pipeline import load_runtime
from driveline_rt.onboard.service import Service
from driveline_rt.params import default_config_dir
from driveline_rt.service_config import load_service_config

CONFIG_DIR = default_config_dir()


@pytest.fixture(scope="module")
def runtime():
    return load_runtime(load_service_config(CONFIG_DIR / "service.toml"))


@pytest.fixture(scope="module")
def frames():
    _, _, frames = simulate_cached(CONFIG_DIR / "scenarios" / "tipin_gear8.toml")
    return frames


def test_soak_command_offline_and_live_on_the_virtual_bus_accounts_for_everything():
    proc = subprocess.run(
        [sys.executable, "-m", "driveline_rt", "soak", "--offline-s", "60", "--live-s", "5",
         "--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(proc.stdout)
    assert report["ok"] is True
    offline, live = report["parts"]
    assert (offline["name"], live["name"]) == ("offline", "live")
    for part in (offline, live):
        assert part["failures"] == []
        assert part["frames_sent"] > 0 and part["frames_rejected"] == 0
        assert part["frames_in"] == part["frames_expected_in"]
        assert part["rss_growth_mib"] <= 8.0
    # the simulated drive has 270 frames/s; 60 s of it, repeated with a 1 s gap after 20 s
    assert 55 * 250 < offline["frames_sent"] < 60 * 300
    assert abs(offline["ticks"] - offline["ticks_expected"]) <= 1
    assert offline["ticks"] >= 59.9 / 0.01
    assert live["ticks"] == round(6.0 / 0.01)  # --live-s plus the second the loop runs on
    assert abs(live["ticks_expected"] - live["ticks"] - live["skipped_ticks"]) <= 1
    assert live["frames_out"] + live["frames_out_dropped"] == live["frames_out_expected"]
    assert live["frames_out_seen"] == live["frames_out"] and live["alive_gaps"] == 0
    # DRV_EST1 every tick, EST2 and EST3 every 10th, STATUS and STATUS2 every 100th
    n = live["ticks"]
    # nothing in the 250 ms of the address claim
    assert 0 < live["frames_held"] <= 25 + 2 * 3 + 2
    assert live["frames_out_expected"] == n + 2 * (n // 10) + 2 * (n // 100) - live["frames_held"]


def test_repeated_frames_cover_the_duration_in_time_order_without_overlap(frames):
    out = list(repeated_frames(frames, 50.0))
    times = [f.t_s for f in out]
    assert times == sorted(times)
    assert times[-1] < 50.0 and times[-1] > 50.0 - 1.5  # 1 s gap between copies at most
    span = math.ceil(frames[-1][0] + 0.01)
    # each copy is the scenario's frames in full, shifted by a whole number of spans
    n_full = 50 // span
    assert len(out) >= n_full * len(frames)
    assert out[len(frames)][1:] == frames[0][1:] and out[len(frames)][0] == frames[0][0] + span


def test_offline_soak_fails_when_a_frame_is_rejected(runtime, frames):
    """A frame with a wrong DLC in the traffic must make the soak fail, not vanish."""
    bad = [*frames[:100], frames[100]._replace(can_id=make_can_id(3, 0xF004, 0x00),
                                               data=b"\x01\x02"), *frames[101:]]
    part = soak_offline(runtime, bad, 20.0)
    assert part.frames_rejected == 1
    assert "frames rejected" in part.failures


def test_live_soak_fails_when_the_service_loses_a_received_frame(runtime, frames, monkeypatch):
    real = Service._handle
    seen = [0]

    def lossy(self, msg, t):
        seen[0] += 1
        if seen[0] % 500:  # every 500th frame is never decoded
            real(self, msg, t)

    monkeypatch.setattr(Service, "_handle", lossy)
    part = soak_live(runtime, frames, 3.0)
    assert part.frames_in < part.frames_expected_in
    assert any(f.startswith("frames_in ") for f in part.failures), part.failures


def test_live_soak_fails_when_a_counted_send_never_reaches_the_bus(runtime, frames,
                                                                   monkeypatch):
    real = Service._send
    calls = [0]

    def leaky(self, msg, t):
        calls[0] += 1
        if calls[0] % 200:
            real(self, msg, t)
        else:  # counted as sent, but nothing went out
            self.counters.frames_out += 1

    monkeypatch.setattr(Service, "_send", leaky)
    part = soak_live(runtime, frames, 3.0)
    assert part.frames_out_seen < part.frames_out
    assert any(f.startswith("the listener saw") for f in part.failures), part.failures
    assert any("alive counter" in f for f in part.failures), part.failures

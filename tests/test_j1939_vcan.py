"""A proper J1939 node on vcan0 (issue 14): `driveline-rt run` and `driveline-rt sim-ecu` as
separate processes, can-utils as the peers (`candump -L` records everything, `cansend` sends
the Request and the winning claim for 0x2A, `cangen` is the second EEC1 sender; the intruder on
0x00 is a python-can socket, as its claims must come 0.2 s apart). One session covers every row,
so the user-mode kernel boots the service once. Nothing is judged on wall time: every deadline
is checked on the frames' own timestamps in candump's log.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import pytest
from judging import GEAR8_SETTLE_S, REQUIRED_MAX_AGE_S, longest_fresh_stretch_s, require

from driveline_rt.can.address_claim import CLAIM_WAIT_S, J1939Name
from driveline_rt.can.dbc import load_database
from driveline_rt.can.j1939 import pgn_of, shortest_period_s
from driveline_rt.can.logs import CanLogReader
from driveline_rt.can.source_guard import RateWatch
from driveline_rt.offline.plant.ecu import ECU_NAMES
from driveline_rt.params import default_config_dir

pytestmark = pytest.mark.vcan

CONFIG_DIR = default_config_dir()
CHANNEL = os.environ.get("DRIVELINE_VCAN", "vcan0")
OUR_SA = 0x2A
#: The longest gap between the service's own DRV_EST1 frames (10 ms cycle) over which its loop
#: still counts as keeping time: three ticks.
OWN_MAX_GAP_S = 0.03
#: A higher-priority NAME than ours (any lower value wins) and a lower-priority one than the
#: simulated engine's, for the intruder on 0x00.
WINNER_NAME = 1
INTRUDER_NAME = ECU_NAMES[0x00].value + 0x1000


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "driveline_rt", *args]


def _cansend(can_id: int, data: bytes) -> None:
    subprocess.run(["cansend", CHANNEL, f"{can_id:08X}#{data.hex().upper()}"], check=True,
                   timeout=30)


def _seen(bus: can.BusABC, pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None and pred(msg):
            return True
    return False


def _wait_ready(sock: socket.socket, proc: subprocess.Popen, log: Path) -> None:
    end = time.monotonic() + 600.0
    while time.monotonic() < end:
        assert proc.poll() is None, log.read_text()
        try:
            if sock.recv(512).startswith(b"READY=1"):
                return
        except TimeoutError:
            continue
    raise AssertionError("the service never sent READY=1")


def _spoofed_eec1(db) -> bytes:
    """An EEC1 payload with its own torque (60 %) and speed (1500 rpm), the rest n/a."""
    msg = db.get_message_by_name("EEC1")
    raw = {s.name: (1 << s.length) - 1 for s in msg.signals}
    raw.update(ActualEngPercentTorque=185, ActualEngPercentTorqueHighRes=0, EngSpeed=12000)
    return bytes(msg.encode(raw, scaling=False, strict=False))


def _session(tmp_path: Path, db) -> tuple[list, str, dict]:
    """sim-ecu and the service on vcan0, candump recording; the peers act at fixed offsets
    from the first EEC1 seen. Returns the recording, the service log and the marks."""
    rec = tmp_path / "all.log"
    dump = subprocess.Popen(["candump", "-L", CHANNEL], stdout=rec.open("w"),
                            stderr=subprocess.PIPE)
    name = f"driveline-rt-j1939-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(1.0)
    log = tmp_path / "service.err"
    service = subprocess.Popen(_cli("run", "--config", str(CONFIG_DIR / "service.toml"),
                                    "--channel", CHANNEL),
                               env=dict(os.environ, NOTIFY_SOCKET="@" + name),
                               stderr=log.open("w"), stdout=subprocess.DEVNULL)
    listen = can.Bus(interface="socketcan", channel=CHANNEL,
                     can_filters=[{"can_id": 0x00F00400, "can_mask": 0x03FFFFFF,
                                   "extended": True}])
    claims = can.Bus(interface="socketcan", channel=CHANNEL,
                     can_filters=[{"can_id": 0x00EEFF00, "can_mask": 0x03FFFF00,
                                   "extended": True}])
    intruder = can.Bus(interface="socketcan", channel=CHANNEL)
    ecu = None
    marks: dict = {}
    spoof = _spoofed_eec1(db)
    try:
        _wait_ready(sock, service, log)
        ecu = subprocess.Popen(
            _cli("sim-ecu", "--channel", CHANNEL, "--scenario",
                 str(CONFIG_DIR / "scenarios" / "tipin_gear8.toml")),
            stdout=subprocess.DEVNULL, stderr=(tmp_path / "ecu.err").open("w"))
        assert listen.recv(600.0) is not None, "sim-ecu never sent EEC1"
        t0 = time.monotonic()

        def at(offset_s: float) -> None:
            time.sleep(max(0.0, t0 + offset_s - time.monotonic()))

        at(3.0)
        # Request for Address Claimed; asked again if the answer is not seen (a starved guest
        # may drop frames while the service does not run)
        for _ in range(5):
            while claims.recv(0.0) is not None:
                pass  # only an answer to this Request counts
            _cansend(0x18EAFFF9, bytes((0x00, 0xEE, 0x00)))
            if _seen(claims, lambda m: m.arbitration_id & 0xFF == OUR_SA, 5.0):
                break
        at(5.0)
        # a second process sends EEC1 from 0x00 beside the engine, 2 s at 10 ms
        subprocess.run(["cangen", CHANNEL, "-e", "-I", "0CF00400", "-L", "8", "-D",
                        spoof.hex().upper(), "-g", "10", "-n", "200"], check=True, timeout=120)
        # each fault starts 3 s after the previous one ended (cangen may take much longer than
        # its 2 s in a starved guest), so "valid again" has room to show
        t1 = time.monotonic() - t0 + 3.0
        for k in range(8):  # a node claims 0x00 with another NAME, 1.4 s (one process: a
            at(t1 + 0.2 * k)  # cansend per claim takes seconds to start in the guest)
            intruder.send(can.Message(arbitration_id=0x18EEFF00, is_extended_id=True,
                                      data=INTRUDER_NAME.to_bytes(8, "little")))
        at(t1 + 1.4 + 3.0)
        _cansend(0x18EEFF00 | OUR_SA, WINNER_NAME.to_bytes(8, "little"))
        at(t1 + 1.4 + 5.0)
    finally:
        for bus in (listen, claims, intruder):
            bus.shutdown()
        if ecu is not None:
            ecu.send_signal(signal.SIGTERM)
            ecu.wait(60)
        service.send_signal(signal.SIGTERM)
        rc = service.wait(60)
        time.sleep(0.3)
        dump.send_signal(signal.SIGINT)
        dump.wait(10)
        sock.close()
    text = log.read_text()
    assert rc == 0 and "Traceback" not in text, text
    marks["spoof"] = spoof
    return list(CanLogReader(rec)), text, marks


def _valid_again(rows, frames, t0: float, t1: float, what: str) -> None:
    """Some DRV_EST1 in (t0, t1) is valid, if the sim-ecu's inputs were on time there for
    long enough to settle in (a starved guest's sim-ecu falls behind for seconds)."""
    after = [(round(t - t0, 3), r["EstValid"], r["InvalidInputs"]) for t, r in rows
             if t0 < t < t1]
    if any(v == 1 for _, v, _ in after):
        return
    # the service's own DRV_EST1 counts as an input here: settling is counted in ticks, and a
    # starved guest runs the service's loop late too (seen: 30 frames in 2.6 s, 1.2 s of fresh
    # inputs, so 32 ticks did not fit)
    ages = {**REQUIRED_MAX_AGE_S, (0xFF40, OUR_SA): OWN_MAX_GAP_S}
    stretch = longest_fresh_stretch_s(frames, t0, t1, ages)
    require(stretch > GEAR8_SETTLE_S + 0.1,
            f"{what}: the inputs and the service's own ticks were on time for {stretch:.2f} s "
            f"at most in {t1 - t0:.1f} s")
    raise AssertionError(f"not valid again {what} in {t1 - t0:.1f} s, with the inputs on time "
                         f"for {stretch:.2f} s: {after[::20]}")


def _is_drv(f) -> bool:
    return (f.can_id >> 8) & 0xFFF0 == 0xFF40


def test_vcan_address_claim_request_conflicts_and_a_second_sender(tmp_path):
    db = load_database()
    frames, text, marks = _session(tmp_path, db)
    est1 = db.get_message_by_name("DRV_EST1")
    status2 = db.get_message_by_name("DRV_STATUS2")
    ours = [f for f in frames if f.can_id & 0xFF == OUR_SA]
    # 1. our Address Claimed before any DRV_* frame, and 250 ms before the first
    claim = ours[0]
    assert claim.can_id & 0x03FFFFFF == 0x00EEFF00 | OUR_SA, "the first frame from 0x2A"
    name = int.from_bytes(claim.data, "little")
    assert name == J1939Name(identity_number=42, function=130, industry_group=1).value
    first_drv = next(f for f in ours if _is_drv(f))
    assert first_drv.t_s - claim.t_s >= CLAIM_WAIT_S
    # the simulated ECUs claimed their addresses before sending
    for sa in (0x00, 0x03, 0x0B):
        first = next(f for f in frames if f.can_id & 0xFF == sa)
        assert (first.can_id >> 8) & 0xFFFF == 0xEEFF, f"ECU 0x{sa:02X} claims first"
        assert int.from_bytes(first.data, "little") == ECU_NAMES[sa].value
    # 2. the Request is answered by us (and by the ECUs)
    i_req = next(i for i, f in enumerate(frames) if f.can_id & 0x1FFFFFFF == 0x18EAFFF9)
    answers = {f.can_id & 0xFF for f in frames[i_req:] if (f.can_id >> 8) & 0xFFFF == 0xEEFF}
    assert {OUR_SA, 0x00, 0x03, 0x0B} <= answers
    rows = [(f.t_s, est1.decode(f.data, decode_choices=False)) for f in frames
            if (f.can_id >> 8) & 0xFFFF == 0xFF40]
    # 3. the second EEC1 sender: invalid within 0.5 s, while it lasts, valid again after
    spoofed = [f.t_s for f in frames if (f.can_id >> 8) & 0xFFFF == 0xF004
               and bytes(f.data) == marks["spoof"]]
    assert len(spoofed) == 200
    s0, s1 = spoofed[0], spoofed[-1]
    # seen within 0.5 s plus what the engine's own EEC1 was behind its schedule when the second
    # sender began (source_guard: a sender that fell behind may catch up; a starved guest's
    # sim-ecu falls behind), measured on the log with the guard's own rule
    eec1 = db.get_message_by_name("EEC1")
    watch = RateWatch(shortest_period_s(pgn_of(eec1.frame_id), eec1.cycle_time))
    for f in frames:
        if f.t_s >= s0:
            break
        if (f.can_id >> 8) & 0xFFFF == 0xF004 and f.can_id & 0xFF == 0x00:
            watch.verdict(f.t_s, bytes(f.data))
    seen_s = 0.5 + max(0.0, watch.behind_s)
    during = [r for t, r in rows if s0 + seen_s <= t <= s1]
    near = [round(t - s0, 3) for t, _ in rows if s0 - 0.1 < t < s1 + 0.5]
    assert during, (f"no DRV_EST1 within {s1 - s0:.3f} s of second sender after its first "
                    f"0.5 s; DRV_EST1 near it, s after its first frame: {near[:40]}")
    engine = sum(1 for f in frames if (f.can_id >> 8) & 0xFFFF == 0xF004 and s0 <= f.t_s <= s1
                 and bytes(f.data) != marks["spoof"])
    wrong = [(round(t - s0, 3), r["EstValid"], r["InvalidInputs"]) for t, r in rows
             if s0 + seen_s <= t <= s1 and not (r["EstValid"] == 0 and r["InvalidInputs"] & 3 == 3)]
    assert not wrong, (f"valid while the second sender ({200 / (s1 - s0):.0f} frames/s beside "
                       f"the engine's {engine / (s1 - s0):.0f}) sent, from {seen_s:.3f} s: "
                       f"{wrong[:20]}")
    first_invalid = next(t for t, r in rows if t >= s0 and r["EstValid"] == 0)
    intrusions = [f.t_s for f in frames if f.can_id & 0x03FFFFFF == 0x00EEFF00
                  and int.from_bytes(f.data, "little") == INTRUDER_NAME]
    assert len(intrusions) == 8
    c0, c1 = intrusions[0], intrusions[-1]
    _valid_again(rows, frames, s1 + 0.5, c0, "after the second sender")
    # 4. a node claims 0x00 with another NAME: the engine's inputs are invalid while it lasts
    during = [r for t, r in rows if c0 + 0.1 <= t <= c1]
    assert during and all(r["EstValid"] == 0 and r["InvalidInputs"] & 3 == 3 for r in during)
    engine_defends = [f for f in frames if f.can_id & 0x03FFFFFF == 0x00EEFF00 and f.t_s > c0
                      and int.from_bytes(f.data, "little") == ECU_NAMES[0x00].value]
    assert engine_defends, "the simulated engine defends its address"
    # 5. a higher-priority claim for 0x2A: Cannot Claim, no DRV_* from 0x2A 250 ms after it
    lost = next(f.t_s for f in frames if f.can_id & 0x03FFFFFF == 0x00EEFF00 | OUR_SA
                and int.from_bytes(f.data, "little") == WINNER_NAME)
    _valid_again(rows, frames, c1 + 0.5, lost, "after the address conflict")
    late = [f.t_s - lost for f in ours if _is_drv(f) and f.t_s > lost + CLAIM_WAIT_S]
    assert not late, f"DRV_* frames from 0x2A up to {max(late):.3f} s after losing it"
    assert any(f.can_id & 0x03FFFFFF == 0x00EEFFFE and f.t_s > lost
               and int.from_bytes(f.data, "little") == name for f in frames), "Cannot Claim"
    # the counters say why: DRV_STATUS2 and the log line
    s2 = [status2.decode(f.data, decode_choices=False) for f in ours
          if (f.can_id >> 8) & 0xFFFF == 0xFF43]
    # episodes: at least one per fault (a starved sender's gaps longer than the 0.5 s hold
    # split one fault into several)
    assert s2 and s2[-1]["SourceConflicts"] >= 2 and s2[-1]["ClaimState"] == 1
    line = [x for x in text.splitlines() if "counters:" in x][-1]
    c = {k: int(v, 0) for k, v in re.findall(r"(\w+)=(0x[0-9A-Fa-f]+|\d+)", line)}
    assert c["rate_conflicts"] >= 1 and c["name_conflicts"] >= 1
    assert c["claims_lost"] == 1 and c["claim_state"] == 2 and c["rejected"] == 0
    assert "claimed our address 0x2A with a higher priority" in text
    assert "source address 0x00 is contested" in text
    assert text.count(" is contested: ") == c["rate_conflicts"] + c["name_conflicts"], \
        "logged once per episode"
    worst = max((f.t_s - lost for f in ours if _is_drv(f) and f.t_s > lost), default=0.0)
    print(f"second sender: invalid {first_invalid - s0:.3f} s after its first frame; last "
          f"DRV_* {worst * 1e3:.1f} ms after the winning claim; counters {c}")

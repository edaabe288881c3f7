"""The fault matrix's bus rows on real SocketCAN (vcan0): the service runs as `driveline-rt run`,
faults come from canplayer logs, python-can sockets, `ip link` and `tc`. Counters are read from
the service's own last log line and from DRV_STATUS. Nothing here asserts timing (system calls
are slow inside the user-mode kernel); waits are generous."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import can
import numpy as np
import pytest
from judging import GEAR8_SETTLE_S, REQUIRED_MAX_AGE_S, require
from simcache import simulate_cached

from driveline_rt.can.dbc import load_database
from driveline_rt.can.frame import CanFrame
from driveline_rt.can.j1939 import make_can_id, pgn_of
from driveline_rt.can.logs import write_candump_log
from driveline_rt.offline.playback import play
from driveline_rt.onboard.service import CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_RESTARTED
from driveline_rt.params import default_config_dir
from driveline_rt.signals import InputFlag

pytestmark = pytest.mark.vcan

CONFIG_DIR = default_config_dir()
CHANNEL = os.environ.get("DRIVELINE_VCAN", "vcan0")
EEC1, ETC1, ETC2, HRW = 0xF004, 0xF002, 0xF005, 0xFE6E
EST1_PGN, STATUS_PGN = 0xFF40, 0xFF42
T0 = 1_700_000_000.0


@pytest.fixture(scope="module")
def gear8():
    _, trace, frames = simulate_cached(CONFIG_DIR / "scenarios" / "tipin_gear8.toml")
    return trace, frames


@pytest.fixture(scope="module")
def db():
    return load_database()


def _config(tmp_path: Path, *edits: tuple[str, str]) -> Path:
    base = CONFIG_DIR / "service.toml"
    text = base.read_text().replace("counters_interval_s = 10.0", "counters_interval_s = 1.0")
    text = text.replace('dbc = "../dbc/', f'dbc = "{CONFIG_DIR.parent}/dbc/')
    for key in ("vehicle", "gain_table"):
        text = text.replace(f'{key} = "', f'{key} = "{CONFIG_DIR}/', 1)
    for old, new in edits:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "service.toml"
    path.write_text(text)
    return path


class _Service:
    """`driveline-rt run` on vcan0 under a fake notify socket; its stderr goes to a file."""

    def __init__(self, tmp_path: Path, config: Path, startup_timeout_s: float) -> None:
        self.log = tmp_path / "service.err"
        name = f"driveline-rt-faults-{uuid.uuid4().hex}"
        self._notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._notify.bind("\0" + name)
        self._notify.settimeout(1.0)
        env = dict(os.environ, NOTIFY_SOCKET="@" + name)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "driveline_rt", "run", "--config", str(config), "--channel",
             CHANNEL], env=env, stderr=self.log.open("w"), stdout=subprocess.DEVNULL)
        self.timeout_s = startup_timeout_s
        try:
            self._wait_ready()
        except BaseException:
            self.proc.kill()  # never leave a service running on vcan0 for the next test
            self.proc.wait()
            self._notify.close()
            raise

    def _wait_ready(self) -> None:
        end = time.monotonic() + self.timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"service exited early: {self.log.read_text()}")
            try:
                if self._notify.recv(512).startswith(b"READY=1"):
                    return
            except TimeoutError:
                continue
        raise AssertionError(f"service never sent READY=1 within {self.timeout_s:.0f} s")

    def wait_log(self, pattern: str, since: int = 0) -> int:
        """Until the service's log matches ``pattern`` after character ``since`` (a generous
        deadline, a fifth of the start-up's); returns where the match ends."""
        end = time.monotonic() + self.timeout_s / 5
        while time.monotonic() < end:
            m = re.compile(pattern).search(self.log.read_text(), since)
            if m:
                return m.end()
            assert self.proc.poll() is None, self.log.read_text()
            time.sleep(0.1)
        raise AssertionError(f"the service never logged {pattern!r} within "
                             f"{self.timeout_s / 5:.0f} s: {self.log.read_text()}")

    def wait_counters(self, done, since: int, what: str) -> None:
        """Until a `counters:` line logged after character ``since`` satisfies ``done``."""
        end = time.monotonic() + self.timeout_s / 5
        while time.monotonic() < end:
            text = self.log.read_text()[since:]
            if any(done(_numbers(x)) for x in text.splitlines() if "counters:" in x):
                return
            assert self.proc.poll() is None, self.log.read_text()
            time.sleep(0.1)
        raise AssertionError(f"{what}: not within {self.timeout_s / 5:.0f} s: "
                             f"{self.log.read_text()}")

    def stop(self) -> tuple[int, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        rc = self.proc.wait(timeout=self.timeout_s)
        self._notify.close()
        return rc, self.log.read_text()


def _numbers(line: str) -> dict[str, int]:
    return {k: int(v, 0) for k, v in re.findall(r"(\w+)=(0x[0-9A-Fa-f]+|\d+)", line)}


def counters(log_text: str) -> dict[str, int]:
    """The last `counters:` line of the service log as numbers."""
    return _numbers([x for x in log_text.splitlines() if "counters:" in x][-1])


class _Monitor:
    """Records DRV_EST1 and DRV_STATUS with python-can (survives the link going down), and the
    required inputs, so that each DRV_EST1 says whether its inputs were fresh on the bus
    (``_fresh``: judged on the kernel's receive timestamps, not on when this thread ran): each
    input no older than its timeout, and none of them stale within the settling time before
    (a peer that stalls on a busy machine makes the inputs stale, and the observer then
    rightly settles again before it claims a torque), nor named invalid by the service itself
    (InvalidInputs) within that time: a service starved on a busy machine sees inputs stale
    that were fresh on the bus, and settles again after that too. A service that never takes
    its inputs back makes no estimate fresh, which the tests' counts of fresh estimates catch."""

    def __init__(self, db) -> None:
        self.est1 = db.get_message_by_name("DRV_EST1")
        self.status = db.get_message_by_name("DRV_STATUS")
        self.rows: list[tuple[float, str, dict]] = []
        self.errors = 0
        self._last_input = dict.fromkeys(REQUIRED_MAX_AGE_S, -float("inf"))
        self._fresh_since = dict.fromkeys(REQUIRED_MAX_AGE_S, float("inf"))
        self._named_invalid_t = -float("inf")  # the last DRV_EST1 with InvalidInputs set
        self._bus = can.Bus(interface="socketcan", channel=CHANNEL, can_filters=[
            {"can_id": p << 8, "can_mask": 0x03FFFF00, "extended": True}
            for p in (EST1_PGN, STATUS_PGN, *{pgn for pgn, _ in REQUIRED_MAX_AGE_S})])
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self._bus.recv(0.1)
            except can.CanError:
                self.errors += 1
                time.sleep(0.05)
                continue
            if m is None or m.is_error_frame:
                continue
            pgn = pgn_of(m.arbitration_id)
            key = (pgn, m.arbitration_id & 0xFF)
            if key in self._last_input:
                if m.timestamp - self._last_input[key] > REQUIRED_MAX_AGE_S[key]:
                    self._fresh_since[key] = m.timestamp  # it was stale until this frame
                self._last_input[key] = m.timestamp
            elif pgn == EST1_PGN:
                d = self.est1.decode(m.data, decode_choices=False)
                t = m.timestamp
                if d["InvalidInputs"]:
                    self._named_invalid_t = t
                d["_fresh"] = t - self._named_invalid_t >= GEAR8_SETTLE_S and all(
                    t - self._last_input[k] <= age and t - self._fresh_since[k] >= GEAR8_SETTLE_S
                    for k, age in REQUIRED_MAX_AGE_S.items())
                self.rows.append((time.monotonic(), "EST1", d))
            elif pgn == STATUS_PGN:
                self.rows.append((time.monotonic(), "STATUS",
                                  self.status.decode(m.data, decode_choices=False)))

    def est1_rows(self, since: float = 0.0, until: float = float("inf")) -> list[dict]:
        return [d for t, k, d in self.rows if k == "EST1" and since <= t < until]

    def wait_for(self, done, timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        while not done():
            assert time.monotonic() < end, f"{what} not within {timeout_s:.0f} s"
            time.sleep(0.05)

    def last_status(self) -> dict:
        return [d for _, k, d in self.rows if k == "STATUS"][-1]

    def close(self) -> None:
        self._stop.set()
        self._th.join(5)
        self._bus.shutdown()




@contextmanager
def _session(tmp_path: Path, db, startup_timeout_s: float, *edits: tuple[str, str]):
    service = _Service(tmp_path, _config(tmp_path, *edits), startup_timeout_s)
    mon = _Monitor(db)
    result: dict = {}
    try:
        yield service, mon, result
    finally:
        time.sleep(0.5)
        rc, text = service.stop()
        mon.close()
        result.update(rc=rc, log=text)


def _canplayer(tmp_path: Path, frames, name: str = "faults.log") -> None:
    """Play (t, id, data[, is_error]) frames with canplayer at their original spacing."""
    path = tmp_path / name
    rows = [CanFrame(T0 + f[0], *f[1:]) for f in sorted(frames, key=lambda f: f[0])]
    write_candump_log(path, rows, channel=CHANNEL)
    proc = subprocess.run(["canplayer", "-I", str(path)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr


def _valid(rows: list[dict]) -> np.ndarray:
    return np.array([r["EstValid"] == 1 for r in rows], dtype=bool)


def _valid_at_the_end(rows: list[dict], n: int) -> float:
    """Valid fraction of the last ``n`` estimates made from fresh inputs before the log ran out
    (after it every input goes stale and the outputs rightly invalid; on a slow machine a peer
    that falls behind makes inputs stale too, and an estimate then rightly says so)."""
    fresh = [r for r in rows if r["_fresh"]]
    require(len(fresh) >= n, f"only {len(fresh)} of {len(rows)} estimates made from fresh "
                             f"inputs; the others by cause "
                             f"{_by_cause(r for r in rows if not r['_fresh'])}")
    valid = _valid(fresh)
    last = np.flatnonzero(valid)[-1]
    return float(valid[max(0, last - n + 1): last + 1].mean())


def _assert_valid_at_the_end(rows: list[dict], n: int, what: str, result: dict) -> float:
    """``_valid_at_the_end(rows, n) > 0.9``, saying why the others were invalid if not."""
    share = _valid_at_the_end(rows, n)
    warnings = [x for x in result["log"].splitlines() if "WARNING" in x or "ERROR" in x]
    assert share > 0.9, (f"{what}: {share:.2f} of the last {n} valid; invalid ones by cause "
                         f"{_why_invalid(rows)}; counters {counters(result['log'])}; "
                         f"last warnings {warnings[-6:]}")
    return share


def _by_cause(rows) -> dict[str, int]:
    """How many of ``rows`` had which InvalidInputs and mode: for the message of a failed
    assertion."""
    out: dict[str, int] = {}
    for r in rows:
        key = f"inputs=0x{int(r['InvalidInputs']):X} mode={int(r['EstMode'])}"
        out[key] = out.get(key, 0) + 1
    return out


def _why_invalid(rows: list[dict]) -> dict[str, int]:
    """The fresh-input estimates that were invalid, by cause."""
    return _by_cause(r for r in rows if r["_fresh"] and r["EstValid"] != 1)


@pytest.fixture(scope="module")
def pinned() -> set[tuple[int, int]]:
    from driveline_rt.onboard.pipeline import load_runtime
    from driveline_rt.service_config import load_service_config

    rt = load_runtime(load_service_config(CONFIG_DIR / "service.toml"))
    return set(rt.mapping.filter_pgns())


def _passes_filters(frames, pinned: set[tuple[int, int]]) -> int:
    """How many of ``frames`` the service's kernel filters let through (error frames have
    their own filter: all of them)."""
    return sum(1 for f in frames if (len(f) > 3 and f[3])
               or (pgn_of(f[1]), f[1] & 0xFF) in pinned)


def _all_or_kernel_dropped(got: int, sent: int, c: dict[str, int]) -> bool:
    """``sent`` frames of a kind: all of them ``got``, except those the kernel dropped when a
    slow loop let the receive queue fill (counted, though not by kind)."""
    return sent - c["kernel_dropped"] <= got <= sent


def _check_clean_exit(result: dict) -> None:
    assert result["rc"] == 0, result["log"]
    assert "Traceback" not in result["log"]


# --- rows ---------------------------------------------------------------------------------------

def test_vcan_silent_engine_ecu_makes_outputs_invalid_naming_it_then_valid_again(
        tmp_path, db, gear8, pinned, startup_timeout_s):
    _, frames = gear8
    # 4 s after the engine is back: on a busy machine the peers stall and the observer then
    # rightly settles again, so fewer estimates there are made from fresh, settled inputs
    cut, back, end = 3.0, 4.0, 8.0
    played = [f for f in frames if f[0] < end and not (cut <= f[0] < back and pgn_of(f[1]) == EEC1)]
    # DRV_STATUS every 10 ticks, so that some fall inside the silence whatever the machine's
    # speed (at 1 s a slow start can put every one outside its 0.9 s)
    with _session(tmp_path, db, startup_timeout_s,
                  ("status_period_s = 1.0", "status_period_s = 0.1")) as (_, mon, result):
        _canplayer(tmp_path, played)
    _check_clean_exit(result)
    rows = mon.est1_rows()
    valid = _valid(rows)
    flags = np.array([r["InvalidInputs"] for r in rows])
    c = counters(result["log"])
    # enough estimates to judge (a loop starved by a busy machine skips ticks: it publishes one
    # per tick that ran, and the judging below is on the ones made from fresh inputs)
    require(len(rows) > 100, f"only {len(rows)} estimates")
    engine = InputFlag.ENGINE_SPEED | InputFlag.ENGINE_TORQUE
    # (before the first frames and after the log every input is stale: look in between)
    first_valid, last_valid = np.flatnonzero(valid)[[0, -1]]
    named = np.flatnonzero(~valid & ((flags & engine) == engine))
    named = named[(named > first_valid) & (named < last_valid)]
    assert named.size > 20, "invalid while the engine ECU is silent, naming its inputs"
    assert all(rows[i]["EstShaftTorque"] > 1e5 for i in named), "torque sent as not available"
    # valid again once the engine ECU is back (judged where the inputs were fresh and settled)
    back = [r for r in rows[named[-1] + 1:] if r["_fresh"]]
    require(len(back) >= 50, f"only {len(back)} fresh estimates after the engine ECU is back")
    assert _valid(back).mean() > 0.9, (
        f"valid again once the engine ECU is back: {len(back)} fresh estimates after it, "
        f"invalid ones by cause {_why_invalid(rows[named[-1] + 1:])}")
    assert valid[: named[0]].any()
    # STATUS StaleInputs named the engine while it was silent
    statuses = [d for _, k, d in mon.rows if k == "STATUS"]
    assert any(s["StaleInputs"] & engine == engine for s in statuses)
    assert c["frames_in"] + c["kernel_dropped"] == _passes_filters(played, pinned)


def test_vcan_bad_dlc_error_frames_and_spoofed_sources_are_counted_or_filtered(
        tmp_path, db, gear8, pinned, startup_timeout_s):
    _, frames = gear8
    end = 6.0
    good = [f for f in frames if f[0] < end]
    eec1_id = next(f[1] for f in good if pgn_of(f[1]) == EEC1)
    bad_dlc = [(2.0 + k * 0.05 + 0.002, eec1_id, b"\x01\x02\x03") for k in range(40)]
    errors = [(2.0 + k * 0.1 + 0.004, CAN_ERR_CRTL, bytes([0, 0x04, 0, 0, 0, 0, 0, 0]), True)
              for k in range(10)]
    spoof = [(f[0] + 0.0005, make_can_id(6, pgn_of(f[1]), 0x01), bytes([0xFF, 0xFF, 0xFA, 0xFF,
                                                                        0xFA, 0, 0, 0]))
             for f in good if pgn_of(f[1]) in (EEC1, HRW, ETC1, ETC2) and f[0] >= 1.0]
    # DRV_STATUS every 10 ticks: the last one then follows the last junk at any speed
    with _session(tmp_path, db, startup_timeout_s,
                  ("status_period_s = 1.0", "status_period_s = 0.1")) as (_, mon, result):
        _canplayer(tmp_path, good + bad_dlc + errors + spoof)
    _check_clean_exit(result)
    c = counters(result["log"])
    assert _all_or_kernel_dropped(c["bad_dlc"], len(bad_dlc), c), c
    assert _all_or_kernel_dropped(c["error_frames"], len(errors), c), c
    assert c["bus_errors"] == c["error_frames"]
    # the kernel filters pin the sources: not one spoofed frame reached the process
    assert c["wrong_source"] == 0
    assert c["frames_in"] + c["kernel_dropped"] == (_passes_filters(good, pinned) + len(bad_dlc)
                                                    + len(errors))
    assert c["rejected"] == c["bad_dlc"] + c["error_frames"]
    assert "CAN controller problem" in result["log"]
    _assert_valid_at_the_end(mon.est1_rows(), 200, "estimates unaffected by the junk", result)
    status = mon.last_status()
    assert status["FramesRejected"] == c["rejected"]
    assert status["BusErrors"] == c["bus_errors"] % 16


def test_vcan_spoofed_sources_are_counted_when_kernel_filters_are_off(tmp_path, db, gear8,
                                                                      startup_timeout_s):
    _, frames = gear8
    # 6 s: the spoofs double the EEC1 and HRW traffic, and in a starved guest a 4 s log left
    # 78 estimates from fresh inputs, too few to judge by
    good = [f for f in frames if f[0] < 6.0]
    spoof = [(f[0] + 0.0005, make_can_id(6, pgn_of(f[1]), 0x17), f[2])
             for f in good if pgn_of(f[1]) in (EEC1, HRW) and f[0] >= 1.0]
    with _session(tmp_path, db, startup_timeout_s,
                  ("kernel_filters = true", "kernel_filters = false")) as (_, mon, result):
        _canplayer(tmp_path, good + spoof)
    _check_clean_exit(result)
    c = counters(result["log"])
    assert _all_or_kernel_dropped(c["wrong_source"], len(spoof), c), c
    assert c["rejected"] == c["wrong_source"]
    _assert_valid_at_the_end(mon.est1_rows(), 100, "estimates unaffected by the spoofs", result)


def test_vcan_bus_off_and_controller_errors_are_logged_counted_and_recovered(
        tmp_path, db, gear8, startup_timeout_s):
    _, frames = gear8
    good = [f for f in frames if f[0] < 7.0]
    errs = [(2.5, CAN_ERR_CRTL, bytes([0, 0x10, 0, 0, 0, 0, 0, 0]), True),  # error passive
            (3.0, CAN_ERR_BUSOFF, bytes(8), True),
            (3.5, CAN_ERR_RESTARTED, bytes(8), True)]
    with _session(tmp_path, db, startup_timeout_s,
                  ("status_period_s = 1.0", "status_period_s = 0.1")) as (_, mon, result):
        _canplayer(tmp_path, good + errs)
    _check_clean_exit(result)
    c = counters(result["log"])
    assert _all_or_kernel_dropped(c["error_frames"], 3, c), c
    assert _all_or_kernel_dropped(c["bus_errors"], 2, c), c
    log = result["log"]
    assert "ERROR" in log and "bus-off" in log
    assert "restarted after bus-off" in log and "CAN controller problem" in log
    assert "could not enable CAN error frames" not in log
    assert mon.last_status()["BusErrors"] == c["bus_errors"]
    _assert_valid_at_the_end(mon.est1_rows(), 150, "valid again after the restart", result)


def test_vcan_tenfold_flood_filtered_by_the_kernel_newest_sample_used(
        tmp_path, db, gear8, pinned, startup_timeout_s):
    _, frames = gear8
    # The flood (2-4 s) is 4,300 frames/s; inside the single-CPU user-mode kernel canplayer
    # falls behind it by a second or more, and the service's inputs go stale while it catches
    # up. Four calm seconds after the flood are where "valid again" is judged.
    end = 8.0
    good = [f for f in frames if f[0] < end]
    window = [f for f in good if 2.0 <= f[0] < 4.0]
    relevant = [(f[0] + 5e-5 * k, f[1], f[2]) for f in window if pgn_of(f[1]) in (EEC1, HRW)
                for k in range(1, 10)]
    irrelevant = [(2.0 + 2.0 * k / (10 * len(window)), make_can_id(6, 0xFE80 + k % 64, 0x21),
                   bytes(8)) for k in range(10 * len(window))]
    with _session(tmp_path, db, startup_timeout_s) as (_, mon, result):
        _canplayer(tmp_path, good + relevant + irrelevant)
    _check_clean_exit(result)
    c = counters(result["log"])
    # the kernel filters dropped every irrelevant frame; every relevant one was decoded, or
    # dropped because a slow loop let the receive queue fill, and counted
    assert c["frames_in"] + c["kernel_dropped"] == _passes_filters(good, pinned) + len(relevant)
    assert c["rejected"] == 0
    assert c["skipped"] >= c["overruns"] >= 0
    rows = mon.est1_rows()
    valid = _valid(rows)
    assert all(r["EstShaftTorque"] > 1e5 for r, v in zip(rows, valid, strict=True)
               if not v), \
        "an invalid estimate carried a number"
    tail = _assert_valid_at_the_end(rows, 100, "valid again after the flood", result)
    print(f"flood: {len(rows)} estimates, {valid.mean():.0%} valid, {tail:.0%} of the last 100; "
          f"skipped {c['skipped']}, overruns {c['overruns']}, kernel dropped "
          f"{c['kernel_dropped']}")
    assert c["frames_out"] >= len(rows)


def _ip(*args: str) -> None:
    proc = subprocess.run(["ip", "link", "set", CHANNEL, *args], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_vcan_interface_down_then_up_no_crash_invalid_while_down_resumes(
        tmp_path, db, gear8, startup_timeout_s):
    """Each phase lasts until the service shows it (events with generous deadlines), not for a
    fixed wall time: the link stays down until a counters line has the speeds stale."""
    _, frames = gear8
    ecu = can.Bus(interface="socketcan", channel=CHANNEL)
    stop = threading.Event()
    stats = {}
    speeds = int(InputFlag.ENGINE_SPEED | InputFlag.WHEEL_SPEED)

    def ecu_run():  # the whole 20 s scenario, or until the test has seen what it waits for
        stats["play"] = play(ecu, frames, stop=stop)

    def n_valid(since: float = 0.0) -> int:
        return int(_valid(mon.est1_rows(since=since)).sum())

    def n_fresh(since: float = 0.0) -> int:
        return sum(1 for r in mon.est1_rows(since=since) if r["_fresh"])

    try:
        with _session(tmp_path, db, startup_timeout_s) as (service, mon, result):
            th = threading.Thread(target=ecu_run, daemon=True)
            th.start()
            mon.wait_for(lambda: n_valid() >= 50 or not th.is_alive(), startup_timeout_s / 5,
                         "50 valid estimates")
            if not th.is_alive():
                require(n_fresh() >= 50, f"only {n_fresh()} estimates from fresh inputs "
                                         "while the ECU played its scenario")
                raise AssertionError("no 50 valid estimates while the ECU played its scenario")
            t_down = time.monotonic()
            _ip("down")
            try:
                # The kernel reports the link going down (ENETDOWN) once per socket, to
                # whichever of send or receive asks first; later sends fail on the device
                # and receives just find nothing. So only the send failure is certain.
                at = service.wait_log(r"CAN send failed")
                service.wait_counters(lambda c: c["stale"] & speeds == speeds, at,
                                      "a counters line with both speeds stale")
                assert service.proc.poll() is None, "the service survived the link going down"
            finally:
                _ip("up")
            t_up = time.monotonic()
            mon.wait_for(lambda: n_fresh(since=t_up) >= 150 or not th.is_alive(),
                         startup_timeout_s / 5, "fresh estimates after the link came back")
            stop.set()
            th.join(startup_timeout_s / 5)
    finally:
        stop.set()
        _ip("up")
        ecu.shutdown()
    _check_clean_exit(result)
    log = result["log"]
    c = counters(log)
    assert c["dropped"] >= 1 and "CAN send failed" in log
    before = _valid(mon.est1_rows(until=t_down))
    after = mon.est1_rows(since=t_up)
    assert before.any()
    _assert_valid_at_the_end(after, 150, "valid again without a restart", result)
    # while down nothing can be sent (DRV_EST1 included), so the service's own counters lines
    # tell: engine and wheel speed fresh, then stale while down, then fresh again
    stale = [int(m, 16) & speeds for m in re.findall(r"stale=(0x[0-9A-Fa-f]+)", log)]
    fresh_runs = "".join("s" if x == speeds else ("f" if x == 0 else "?") for x in stale)
    # ("?": a line that fell while one speed was back and the other not yet)
    assert re.search(r"f+[s?]*s[s?]*f+", fresh_runs), fresh_runs
    assert stats["play"].dropped > 0, "the ECU could not send while the link was down"


@contextmanager
def _tx_queue_that_drops():
    """A pfifo of length 0 on vcan0: every transmit fails with ENOBUFS from the kernel, as a
    full controller queue does on real hardware (vcan itself never queues)."""
    proc = subprocess.run(["tc", "qdisc", "add", "dev", CHANNEL, "root", "pfifo", "limit", "0"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    try:
        yield
    finally:
        subprocess.run(["tc", "qdisc", "del", "dev", CHANNEL, "root"], capture_output=True)


def test_vcan_enobufs_drops_and_counts_sends_and_the_loop_keeps_ticking(tmp_path, db,
                                                                        startup_timeout_s):
    with _session(tmp_path, db, startup_timeout_s) as (service, mon, result):
        mon.wait_for(lambda: len(mon.est1_rows()) > 50, startup_timeout_s / 5,
                     "DRV_EST1 on the bus")
        with _tx_queue_that_drops():
            n_before = len(mon.est1_rows())
            service.wait_counters(lambda c: c["dropped"] > 50, 0, "50 sends dropped")
            t_back = time.monotonic()
        mon.wait_for(lambda: len(mon.est1_rows(since=t_back)) > 100, startup_timeout_s / 5,
                     "DRV_EST1 again once the queue drains")
    _check_clean_exit(result)
    log = result["log"]
    c = counters(log)
    assert "ENOBUFS" in log
    assert c["dropped"] > 50, "each refused frame dropped and counted"
    # the loop neither blocked nor stopped: it ticked on and sent again once the queue drained
    assert c["ticks"] > n_before + 50 + 100
    assert mon.last_status()["FramesOutDropped"] == c["dropped"] % 16


def test_vcan_a_stopped_loop_loses_frames_in_the_kernel_and_counts_every_one(
        tmp_path, db, gear8, pinned, startup_timeout_s):
    """While the process is stopped (SIGSTOP: what a starved loop looks like to the kernel) its
    receive queue fills and the kernel drops the rest: every frame is decoded or counted."""
    _, frames = gear8
    played = [f for f in frames if f[0] < 3.0]
    with _session(tmp_path, db, startup_timeout_s) as (service, mon, result):
        service.proc.send_signal(signal.SIGSTOP)
        try:
            _canplayer(tmp_path, played)
        finally:
            service.proc.send_signal(signal.SIGCONT)
        mon.wait_for(lambda: len(mon.est1_rows()) > 20, startup_timeout_s / 5, "DRV_EST1 again")
    _check_clean_exit(result)
    c = counters(result["log"])
    print(f"stopped loop: {c['frames_in']} frames in, {c['kernel_dropped']} dropped by the kernel")
    assert c["kernel_dropped"] > 0, "a receive queue cannot hold 3 s of traffic"
    assert c["frames_in"] > 0
    assert c["frames_in"] + c["kernel_dropped"] == _passes_filters(played, pinned)

"""End to end on real SocketCAN (vcan0), with can-utils as the peers that record and play logs.

Selected with ``-m vcan``; `scripts/run-vcan-tests` runs them on the host where vcan0 exists and
inside a user-mode Linux kernel where the host kernel has no CAN. They never skip: no vcan0 is a
failure. System calls are slow inside UML, so nothing here asserts timing; accuracy bounds are
relative to the offline replay of the same frames, and live accuracy is judged only on the ticks
whose inputs were fresh: on a slow or busy machine the peers fall behind their schedule, and an
estimate made from late inputs is late, not wrong. Every frame is accounted for: candump counts
what its socket dropped (``-d``), the service what the kernel dropped for it.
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

import numpy as np
import pytest
from judging import require, tick_times
from simcache import simulate_cached

from driveline_rt.can.dbc import load_database
from driveline_rt.can.logs import CanLogReader, write_candump_log
from driveline_rt.offline.evaluate import evaluate, load_csv
from driveline_rt.offline.replay import replay_frames
from driveline_rt.offline.simulate import LOG_EPOCH_S
from driveline_rt.onboard.pipeline import load_runtime
from driveline_rt.params import default_config_dir
from driveline_rt.service_config import load_service_config

pytestmark = pytest.mark.vcan

CONFIG_DIR = default_config_dir()
CHANNEL = os.environ.get("DRIVELINE_VCAN", "vcan0")
EST1_PGN = 0xFF40
STATUS_PGN = 0xFF42


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "driveline_rt", *args]


class _Notify:
    """A fake systemd notify socket: tells us when the service is READY."""

    def __init__(self) -> None:
        self.name = f"driveline-rt-vcan-{uuid.uuid4().hex}"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind("\0" + self.name)
        self.sock.settimeout(1.0)

    @property
    def address(self) -> str:
        return "@" + self.name

    def wait_ready(self, proc: subprocess.Popen, timeout: float) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if proc.poll() is not None:
                raise AssertionError(f"service exited early: {proc.stderr.read()}")
            try:
                if self.sock.recv(512).startswith(b"READY=1"):
                    return
            except TimeoutError:
                continue
        raise AssertionError(f"service never sent READY=1 within {timeout:.0f} s")

    def close(self) -> None:
        self.sock.close()


def _start_service(config: Path, notify: _Notify, log_path: Path,
                   startup_timeout_s: float) -> subprocess.Popen:
    env = dict(os.environ, NOTIFY_SOCKET=notify.address)
    proc = subprocess.Popen(_cli("run", "--config", str(config), "--channel", CHANNEL),
                            env=env, stderr=log_path.open("w"), stdout=subprocess.DEVNULL)
    proc.stderr = log_path.open()  # read back through the same file
    try:
        notify.wait_ready(proc, startup_timeout_s)
    except BaseException:
        proc.kill()  # never leave a service running on vcan0 for the next test
        proc.wait()
        raise
    return proc


def _stop(proc: subprocess.Popen, timeout: float = 30.0) -> int:
    proc.send_signal(signal.SIGTERM)
    return proc.wait(timeout=timeout)


def _start_candump(path: Path, pgns: tuple[int, ...] | None = None) -> subprocess.Popen:
    # filters id:mask match the PGN at any priority and source address; none: record everything.
    # An 8 MiB receive buffer (-r, forced as root) so a recorder on a busy machine keeps up;
    # what it still drops, -d counts.
    spec = CHANNEL + ("," + ",".join(f"{(p << 8):08X}:03FFFF00" for p in pgns) if pgns else "")
    proc = subprocess.Popen(["candump", "-d", "-r", str(8 << 20), "-L", spec],
                            stdout=path.open("w"), stderr=subprocess.PIPE)
    time.sleep(0.5)
    assert proc.poll() is None, proc.stderr.read()
    return proc


def _stop_candump(proc: subprocess.Popen, path: Path, startup_timeout_s: float) -> None:
    """Stop candump once it has caught up: with a big receive buffer a starved candump lags
    behind the bus, and a SIGINT then would lose what is still queued without counting it. It
    has caught up when its recording stops growing (3 s; the peers have finished by now)."""
    end = time.monotonic() + startup_timeout_s
    size, since = -1, time.monotonic()
    while time.monotonic() < end and time.monotonic() - since < 3.0:
        now = path.stat().st_size
        if now != size:
            size, since = now, time.monotonic()
        time.sleep(0.25)
    proc.send_signal(signal.SIGINT)
    proc.wait(startup_timeout_s)


def _split_recording(path: Path) -> int:
    """Take candump's ``DROPCOUNT`` lines (``-d``) out of a recording; returns how many frames
    its socket dropped in all."""
    lines = path.read_text().splitlines(keepends=True)
    drops = [int(m) for x in lines if x.startswith("DROPCOUNT")
             for m in re.findall(r"total drops (\d+)", x)]
    path.write_text("".join(x for x in lines if not x.startswith("DROPCOUNT")))
    return max(drops, default=0)


def _decode_recording(path: Path, first_input_id: int | None = None):
    """DRV_EST1 and DRV_STATUS rows of a candump recording, decoded with cantools; with
    ``first_input_id`` also the time the replayed log's first frame was seen on the bus."""
    db = load_database()
    est1 = db.get_message_by_name("DRV_EST1")
    status = db.get_message_by_name("DRV_STATUS")
    rows, statuses = [], []
    first_seen = None
    for f in CanLogReader(path):
        pgn = (f.can_id >> 8) & 0x3FFFF
        if first_seen is None and f.can_id == first_input_id:
            first_seen = f.t_s
        if pgn == EST1_PGN:
            rows.append((f.t_s, est1.decode(f.data, decode_choices=False)))
        elif pgn == STATUS_PGN:
            statuses.append((f.t_s, status.decode(f.data, decode_choices=False)))
    if first_input_id is not None:
        return rows, statuses, first_seen
    return rows, statuses


def _delays_ms(rows) -> str:
    """For the record: how long after its tick's deadline each DRV_EST1 reached the bus."""
    t = np.array([r[0] for r in rows])
    p50, p90, p99 = np.percentile((t - tick_times(t)) * 1e3, [50, 90, 99])
    return f"DRV_EST1 on the bus {p50:.1f} / {p90:.1f} / {p99:.1f} ms (p50/p90/p99) after its tick"


def _estimates(rows, t_shift: float) -> dict[str, np.ndarray]:
    t = tick_times(np.array([r[0] for r in rows])) - t_shift
    valid = np.array([r[1]["EstValid"] == 1 for r in rows])
    torque = np.where(valid, [r[1]["EstShaftTorque"] for r in rows], np.nan)
    slope = np.where(valid, [r[1]["EstRoadSlope"] for r in rows], np.nan)
    mode = np.array([r[1]["EstMode"] for r in rows], dtype=float)
    return {"t_s": t, "shaft_torque_nm": torque, "road_slope_rad": slope, "mode": mode,
            "valid": valid.astype(float)}


def _offline_figures(log: Path, truth: dict) -> dict:
    rt = load_runtime(load_service_config(CONFIG_DIR / "service.toml"))
    res = replay_frames(CanLogReader(log), rt.pipeline(), rt.config.config.loop.period_s)
    est = _columns(res.rows, 0.0)
    return evaluate(est, truth), est


def _columns(rows, t_add: float) -> dict[str, np.ndarray]:
    """An offline replay's rows as evaluate's columns, ``t_add`` added to their times."""
    return {"t_s": np.array([r[0] for r in rows]) + t_add,
            "shaft_torque_nm": np.array([r[1] for r in rows]),
            "road_slope_rad": np.array([r[2] for r in rows]),
            "mode": np.array([r[3] for r in rows], dtype=float),
            "valid": np.array([r[4] for r in rows], dtype=float)}


def _replayed_as_recorded(inputs, est1_t: np.ndarray, fresh: np.ndarray, t_shift: float,
                          config: Path = CONFIG_DIR / "service.toml") -> dict[str, np.ndarray]:
    """The frames as the bus carried them (``inputs``, recorded by candump), replayed offline
    on the live loop's own deadlines, for the ticks that were ``fresh`` live: what the service
    should have said from what it was given. A starved guest's peers send late and in bursts;
    the nominal log's offline replay knows nothing of that, this one has the same inputs."""
    rt = load_runtime(load_service_config(config))
    period_s = rt.config.config.loop.period_s
    deadlines = tick_times(est1_t, period_s)
    # the offline ticks fall on whole multiples of the period: move the frames so that the
    # live deadlines do too
    phase = float(np.mod(deadlines[0], period_s))
    frames = [f._replace(t_s=f.t_s - phase) for f in inputs]
    # (the rows' times count from the whole second of the first frame)
    t_add = float(np.floor(frames[0].t_s)) + phase
    est = _columns(replay_frames(frames, rt.pipeline(), period_s).rows, t_add)
    live_fresh = dict(zip(np.round((deadlines - phase) / period_s).astype(np.int64), fresh,
                          strict=True))
    keep = np.array([live_fresh.get(k, False)
                     for k in np.round((est["t_s"] - phase) / period_s).astype(np.int64)],
                    dtype=bool)
    est["t_s"] -= t_shift
    return {k: v[keep] for k, v in est.items()}


def _truth_dict(trace) -> dict:
    return {"t_s": trace.t_s, "shaft_torque_nm": trace.shaft_torque_nm,
            "road_slope_rad": trace.road_slope_rad,
            "in_backlash": trace.in_backlash.astype(float), "gear": trace.gear.astype(float)}


def _through_service(tmp_path: Path, config: Path, peer: list[str], startup_timeout_s: float,
                     pgns: tuple[int, ...] | None = None) -> tuple[str, Path, int]:
    """Start the service on vcan0 and candump, run ``peer`` (the frames' source) to its end,
    stop both, and return the service's stderr, the recording and how many frames candump
    dropped. The service must exit 0 on SIGTERM and log no traceback."""
    notify = _Notify()
    service = _start_service(config, notify, tmp_path / "service.err", startup_timeout_s)
    rec = tmp_path / "outputs.log"
    dump = _start_candump(rec, pgns)
    try:
        done = subprocess.run(peer, capture_output=True, text=True, timeout=300 + startup_timeout_s)
        assert done.returncode == 0, done.stderr
        time.sleep(0.3)
    finally:
        # the service first: while it runs it publishes every tick, the recording never stops
        # growing, and candump would be waited for until the (machine-scaled) timeout
        rc = _stop(service, startup_timeout_s)
        _stop_candump(dump, rec, startup_timeout_s)
        notify.close()
    err = (tmp_path / "service.err").read_text()
    assert rc == 0, err
    assert "Traceback" not in err
    return err, rec, _split_recording(rec)


def _all_recorded_or_dropped(inputs: list, sent: int, dropped: int) -> bool:
    """Every one of the ``sent`` input frames is in the recording, except at most the frames
    candump's socket counted as dropped (its count covers our outputs too)."""
    return sent - dropped <= len(inputs) <= sent




def _settle_window_s(config: Path, gear: int) -> float:
    """How far back a late input still shows in an estimate: an input older than its timeout
    (0.1 s) re-initialises the observer, which then settles for a period of the driveline's
    first mode in ``gear`` before it claims a torque again."""
    rt = load_runtime(load_service_config(config))
    obs = rt.pipeline().observer
    return obs._gears[gear - 1].settle_ticks * rt.table.period_s + 0.1 + 0.03


def _fresh(est1_t: np.ndarray, recorded, nominal, origin: float, *, window_s: float,
           late_s: float = 0.02, period_s: float = 0.01) -> np.ndarray:
    """Which DRV_EST1 (bus times ``est1_t``, one per tick) were made from fresh inputs by a loop
    that kept its rate: over the last ``window_s`` (``_settle_window_s``) every input frame
    reached the bus within ``late_s`` of its schedule (``origin`` + its time in ``nominal``)
    and the loop ran at least 90 % of its ticks (after a stall the observer's error decays
    over that time too), and the newest frame of each input is at most one period + ``late_s``
    old.

    Frames are matched to their schedule by their order per CAN id; a frame candump dropped
    makes the later ones of its id look a period late, which only leaves more ticks out."""
    ran = np.searchsorted(est1_t, est1_t, side="right") - np.searchsorted(
        est1_t, est1_t - window_s)
    fresh = ran >= 0.9 * window_s / period_s
    pgns = (0xF004, 0xFE6E, 0xFEBF, 0xF002, 0xF005)  # EEC1, HRW, EBC2, ETC1, ETC2
    ids = {f[1] for f in nominal if (f[1] >> 8) & 0x3FFFF in pgns}  # CanFrames or tuples
    for can_id in ids:
        due = origin + np.array([f[0] for f in nominal if f[1] == can_id])
        seen = np.array([f.t_s for f in recorded if f.can_id == can_id])
        assert 0 < len(seen) <= len(due)
        late = seen - due[: len(seen)]
        period = float(np.median(np.diff(due)))
        newest = np.searchsorted(seen, est1_t) - 1
        start = np.searchsorted(seen, est1_t - window_s)
        for i, (k0, k1) in enumerate(zip(start, newest, strict=True)):
            fresh[i] &= bool(k1 >= 0 and est1_t[i] - seen[k1] <= period + late_s
                             and np.max(late[k0: k1 + 1], initial=-1.0) <= late_s)
    return fresh


def _why_invalid(rows, fresh: np.ndarray, err: str) -> str:
    """For a failed assertion: the invalid estimates among the fresh ones by InvalidInputs and
    mode, and what the service logged about its inputs and its loop."""
    causes: dict[str, int] = {}
    for (_, d), f in zip(rows, fresh, strict=True):
        if f and d["EstValid"] != 1:
            key = f"inputs=0x{int(d['InvalidInputs']):X} mode={int(d['EstMode'])}"
            causes[key] = causes.get(key, 0) + 1
    said = [x.split(": ", 1)[-1] for x in err.splitlines()
            if "WARNING" in x or "ERROR" in x or "inputs" in x]
    last = [x.split("counters: ", 1)[-1] for x in err.splitlines() if "counters:" in x][-1:]
    return (f"invalid fresh estimates by cause {causes}; the service said {said[-12:]}; "
            f"its last counters {last}")


def test_sim_ecu_to_service_to_candump_matches_the_truth(tmp_path, startup_timeout_s):
    scenario = CONFIG_DIR / "scenarios" / "tipin_gear8.toml"
    truth_csv = tmp_path / "truth.csv"
    err, rec, dump_dropped = _through_service(
        tmp_path, CONFIG_DIR / "service.toml",
        _cli("sim-ecu", "--channel", CHANNEL, "--scenario", str(scenario), "--truth",
             str(truth_csv)), startup_timeout_s,
        pgns=None)
    rows, statuses = _decode_recording(rec)
    # the simulated ECUs send from the source addresses a real truck uses, EC1 as a BAM
    recorded = list(CanLogReader(rec))
    sources = {(f.can_id >> 8) & 0x3FFFF: f.can_id & 0xFF for f in recorded}
    assert sources[0xF004] == 0x00 and sources[0xF002] == 0x03 and sources[0xF005] == 0x03
    assert sources[0xFE6E] == 0x0B and sources[0xFEBF] == 0x0B
    bam = [f for f in recorded if (f.can_id >> 8) & 0x3FF00 == 0xEC00 and f.data[0] == 0x20]
    assert bam and bam[0].data[5:8] == bytes((0xE3, 0xFE, 0x00)), "EC1 announced by TP.CM BAM"
    assert len(rows) > 1000, "the service published DRV_EST1 on every tick"
    assert statuses, "and DRV_STATUS"
    assert statuses[-1][1]["FramesRejected"] == 0
    truth = load_csv(truth_csv, ("t_s", "t_wall_s", "shaft_torque_nm"))
    wall0 = float(truth["t_wall_s"][0] - truth["t_s"][0])
    _, trace, frames = simulate_cached(scenario)
    # every frame the ECUs sent is in the recording, or counted as dropped by candump's socket
    # (the ECUs' J1939 address claims and answers to Requests are network management, not
    # the scenario's frames)
    inputs = [f for f in recorded if f.can_id & 0xFF != 0x2A
              and (f.can_id >> 16) & 0xFF not in (0xEA, 0xEE)]
    assert _all_recorded_or_dropped(inputs, len(frames), dump_dropped)
    est = _estimates(rows, wall0)
    fresh = _fresh(np.array([r[0] for r in rows]), inputs, frames, wall0,
                   window_s=_settle_window_s(CONFIG_DIR / "service.toml", 8))
    ticks = (est["t_s"] >= 2.0) & (est["t_s"] <= trace.t_s[-1])
    live = evaluate({k: v[fresh] for k, v in est.items()}, truth)
    live_all = evaluate(est, truth)
    log = tmp_path / "same.log"
    write_candump_log(log, (f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames))
    offline, _ = _offline_figures(log, _truth_dict(trace))
    as_sent = evaluate(_replayed_as_recorded(inputs, np.array([r[0] for r in rows]), fresh,
                                             wall0), truth)
    print(f"live on {CHANNEL}, {fresh[ticks].mean():.0%} of the ticks with fresh inputs: {live}"
          f"\nlive, all ticks: {live_all}\noffline, the frames as recorded: {as_sent}"
          f"\noffline, the nominal log: {offline}\ncandump dropped {dump_dropped}"
          f"; {_delays_ms(rows)}")
    require(fresh[ticks].mean() > 0.25,
            f"only {fresh[ticks].mean():.0%} of the ticks with fresh inputs to judge accuracy")
    assert live["valid_fraction"] > 0.9, _why_invalid(rows, fresh, err)
    # the accuracy of the same frames replayed offline on the same ticks, give or take what
    # the loop's own timing costs (what the peers' timing costs is in both)
    assert live["torque_rms_pct_of_peak"] <= 1.5 * as_sent["torque_rms_pct_of_peak"] + 1.0


def test_canplayer_replay_of_a_simulated_log_gives_what_offline_replay_gives(tmp_path,
                                                                           startup_timeout_s):
    scenario = CONFIG_DIR / "scenarios" / "tipin_gear4.toml"
    _, trace, frames = simulate_cached(scenario)
    log = tmp_path / "sim.log"
    write_candump_log(log, (f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames),
                      channel=CHANNEL)
    err, rec, dump_dropped = _through_service(tmp_path, CONFIG_DIR / "service.toml",
                                              ["canplayer", "-I", str(log)], startup_timeout_s)
    first = next(iter(CanLogReader(log)))
    rows, _, seen = _decode_recording(rec, first.can_id)
    assert seen is not None
    recorded = list(CanLogReader(rec))
    inputs = [f for f in recorded if f.can_id & 0xFF != 0x2A]
    assert _all_recorded_or_dropped(inputs, len(frames), dump_dropped)
    # align the live recording on the moment the log's first frame went onto the bus
    origin = seen - (first.t_s - LOG_EPOCH_S)
    live = _estimates(rows, origin)
    fresh = _fresh(np.array([r[0] for r in rows]), inputs, frames, origin,
                   window_s=_settle_window_s(CONFIG_DIR / "service.toml", 4))
    ticks = (live["t_s"] >= 2.0) & (live["t_s"] <= trace.t_s[-1])
    offline_fig, _ = _offline_figures(log, _truth_dict(trace))
    as_sent = _replayed_as_recorded(inputs, np.array([r[0] for r in rows]), fresh, origin)
    as_sent_fig = evaluate(as_sent, _truth_dict(trace))
    live_fig = evaluate({k: v[fresh] for k, v in live.items()}, _truth_dict(trace))
    print(f"live, {fresh[ticks].mean():.0%} of the ticks with fresh inputs: {live_fig}"
          f"\noffline, the frames as recorded: {as_sent_fig}\noffline, the log: {offline_fig}"
          f"\ncandump dropped {dump_dropped}; {_delays_ms(rows)}")
    require(fresh[ticks].mean() > 0.25,
            f"only {fresh[ticks].mean():.0%} of the ticks with fresh inputs to judge accuracy")
    assert live_fig["valid_fraction"] > 0.9, _why_invalid(rows, fresh, err)
    assert live_fig["torque_rms_pct_of_peak"] <= 1.5 * as_sent_fig["torque_rms_pct_of_peak"] + 1.0
    # the two estimate series agree where both are valid: the service says what the offline
    # pipeline says from the same frames on the same ticks
    both = np.interp(live["t_s"], as_sent["t_s"], as_sent["shaft_torque_nm"])
    ok = (np.isfinite(live["shaft_torque_nm"]) & np.isfinite(both) & (live["t_s"] > 2.0)
          & fresh)
    peak = offline_fig["torque_peak_nm"]
    diff = np.sqrt(np.mean((live["shaft_torque_nm"][ok] - both[ok]) ** 2))
    assert diff < 0.08 * peak


def test_real_truck_log_replays_without_errors_valid_only_while_a_gear_is_engaged(
        tmp_path, shared_dir, startup_timeout_s):
    src = shared_dir / "data" / "real-truck" / "normal-drive.log"
    # the recording is candump's screen format: canplayer reads only -L, so convert it first
    log = tmp_path / "real.log"
    n = write_candump_log(log, CanLogReader(src), channel=CHANNEL)
    assert n == 19957
    err, rec, dump_dropped = _through_service(
        tmp_path, CONFIG_DIR / "service_real_truck.toml", ["canplayer", "-I", str(log)],
        startup_timeout_s)
    assert "ERROR" not in err
    first = next(iter(CanLogReader(log)))
    rows, statuses, seen = _decode_recording(rec, first.can_id)
    assert statuses and statuses[-1][1]["FramesRejected"] == 0
    est = _estimates(rows, seen - first.t_s)
    played = [(f.t_s - first.t_s, f.can_id, f.data) for f in CanLogReader(log)]
    recorded = list(CanLogReader(rec))
    inputs = [f for f in recorded if f.can_id & 0xFF != 0x2A]
    assert _all_recorded_or_dropped(inputs, len(played), dump_dropped)
    fresh = _fresh(np.array([r[0] for r in rows]), inputs, played, seen,
                   window_s=_settle_window_s(CONFIG_DIR / "service_real_truck.toml", 4))
    t, valid, mode = est["t_s"], est["valid"].astype(bool), est["mode"]
    # shift in process at about 4.8-6.0 s and 9.0-10.3 s; converter unlocked for the first 1.2 s
    for a, b in ((5.0, 5.8), (9.2, 10.1), (0.2, 1.0)):
        window = (t > a) & (t < b)
        assert window.any()
        assert not valid[window].any(), f"a torque claimed during {a}-{b} s"
        assert np.all(mode[window] >= 2)
    steady = (t > 12.0) & (t < 28.0)
    print(f"real truck: {fresh[steady].mean():.0%} of the steady ticks with fresh inputs, "
          f"{valid[steady & fresh].mean():.1%} of those valid; candump dropped {dump_dropped}")
    require(fresh[steady].mean() > 0.25,
            f"only {fresh[steady].mean():.0%} of the steady ticks with fresh inputs to judge")
    assert valid[steady & fresh].mean() > 0.95, (
        f"valid in gear 4 with the converter locked: {_why_invalid(rows, fresh & steady, err)}")


def test_replay_onto_the_bus_puts_the_logs_frames_out_in_order_like_canplayer(tmp_path,
                                                                             startup_timeout_s):
    scenario = CONFIG_DIR / "scenarios" / "tipin_gear1.toml"
    _, _, frames = simulate_cached(scenario)
    frames = [f for f in frames if f[0] < 3.0]
    log = tmp_path / "short.log"
    write_candump_log(log, (f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames),
                      channel=CHANNEL)
    rec = tmp_path / "rec.log"
    dump = _start_candump(rec)
    try:
        done = subprocess.run(_cli("replay", str(log), "--channel", CHANNEL),
                              capture_output=True, text=True, timeout=120 + startup_timeout_s)
        assert done.returncode == 0, done.stderr
        time.sleep(0.3)
    finally:
        _stop_candump(dump, rec, startup_timeout_s)
    dropped = _split_recording(rec)
    got = [(f.can_id, f.data) for f in CanLogReader(rec)]
    want = [(f.can_id, f.data) for f in frames]
    if dropped == 0:
        assert got == want
    else:  # in order, and what is missing is what candump's socket counted as dropped
        it = iter(want)
        assert all(g in it for g in got) and len(got) + dropped == len(want)
    # paced like the original: the recording spans about what the log spans
    stamps = [f.t_s for f in CanLogReader(rec)]
    assert stamps[-1] - stamps[0] > 0.8 * (frames[-1][0] - frames[0][0])

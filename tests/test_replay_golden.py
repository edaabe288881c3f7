"""The optimised offline replay gives bit-for-bit the estimates of a plain reference replay.

The reference is computed here, the slow and obvious way, on every run: lines split and parsed
one by one, each mapped message decoded with cantools' ``Message.decode``, BAM reassembled, the
J1939 availability and range rules and the signal combinations applied as the codec documents
them, then the same ``Sampler`` and observer class, ticked on replay's documented time base
(``t_origin + n·period``; a tick sees the frames stamped before it). So the test follows the
observer and gain tables as they are tuned; it needs no regenerating unless the *rules* change
(the codec's combinations or replay's time base), and then this file changes with them.

The log is a short simulated tip-in/back-out (both observer modes) inside full-bus filler
traffic (the real truck's other PGNs, as ``driveline-rt bench`` builds it), plus the edge
frames of ``tests/files/replay_edge_frames.log``. Rows are compared as ``repr`` of every field,
so NaNs compare and a last-bit difference fails.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from simcache import simulate_cached

from driveline_rt.analysis.bench import traffic
from driveline_rt.can.j1939 import (
    CAN_ERR_FLAG,
    PGN_TP_CM,
    PGN_TP_DT,
    BamReassembler,
    pgn_of,
)
from driveline_rt.can.logs import CanLogReader
from driveline_rt.offline.replay import replay_frames
from driveline_rt.offline.simulate import LOG_EPOCH_S
from driveline_rt.onboard.observer import make_estimator
from driveline_rt.onboard.pipeline import LoadedRuntime, load_runtime
from driveline_rt.onboard.sampler import Sampler
from driveline_rt.service_config import load_service_config
from driveline_rt.signals import ObserverInputs, ObserverOutputs

ROOT = Path(__file__).resolve().parents[1]
EDGE_FRAMES = Path(__file__).parent / "files" / "replay_edge_frames.log"
DURATION_S = 6.0
PERIOD_S = 0.01  # EEC1's, the fastest mapped message
SCENARIO = f"""\
description = "golden replay: tip-in and back-out through the backlash, gear 4"
vehicle = "{ROOT / 'config' / 'truck_4x2.toml'}"
duration_s = {DURATION_S}
seed = 11
mass_kg = 30000.0
backlash_half_rad = 0.04
initial_speed_kmh = 11.5
gears = [[0.0, 4]]
engine_torque_nm = [[0.0, 300.0], [1.5, 300.0], [1.8, 1500.0], [3.2, 1500.0], [3.5, -150.0]]
grade_pct = [[0.0, 0.0], [6.0, 2.0]]
"""


@pytest.fixture(scope="module")
def runtime() -> LoadedRuntime:
    return load_runtime(load_service_config(ROOT / "config" / "service.toml"))


@pytest.fixture(scope="module")
def golden_log(tmp_path_factory, shared_dir) -> Path:
    work = tmp_path_factory.mktemp("golden")
    scen = work / "scenario.toml"
    scen.write_text(SCENARIO, encoding="utf-8")
    _, _, frames = simulate_cached(scen)
    other = traffic.other_traffic(shared_dir / "data" / "real-truck" / "normal-drive.log")
    sched = traffic.full_bus(frames, DURATION_S, DURATION_S, other=other)
    lines = [(t, f"vcan0 {cid:08X}#{data.hex().upper()}") for t, cid, data, _, _ in sched.frames()]
    for line in EDGE_FRAMES.read_text(encoding="ascii").splitlines():
        if line.startswith("("):
            stamp, rest = line.split(" ", 1)
            t_edge, ident = float(stamp[1:-1]), rest.split()[1].split("#")[0]
            # an edge frame of a mapped message the engine sends every period stands in for
            # the engine's frame before it: one extra frame beside the engine's is the start
            # of a second sender (test_j1939_address_claim.py), not what these frames test
            own = [i for i, (t, r) in enumerate(lines) if r.split("#")[0].endswith(ident)
                   and t_edge - PERIOD_S < t < t_edge]
            if own and len(rest.split("#")[1]) >= 16:
                del lines[own[-1]]
            lines.append((t_edge, rest))
    lines.append((DURATION_S + 0.0005, "vcan0 18FEF100#F7FFFFFFFFFFFFFF"))  # unread, last
    lines.sort(key=lambda x: x[0])
    path = work / "golden.log"
    path.write_text("".join(f"({LOG_EPOCH_S + t:.6f}) {rest}\n" for t, rest in lines),
                    encoding="ascii")
    return path


# --- the reference -------------------------------------------------------------------------------

def _reference_value(inp, raw: dict, phys: dict, radius: float) -> float | None:
    """The SI value of one mapped input, or None when not available / out of range."""
    values: list[float | None] = []
    for k, (layout, si) in enumerate(zip(inp.layouts, inp.si_factors, strict=True)):
        r = raw[layout.name]
        assert r >= 0, "the reference handles unsigned inputs only"
        if k == 0 and r in inp.raw_indicators:
            values.append(inp.raw_indicators[r])
            continue
        if r > layout.available_max_raw:
            values.append(None)
            continue
        v = phys[layout.name]
        lo = -math.inf if layout.minimum is None else layout.minimum
        hi = math.inf if layout.maximum is None else layout.maximum
        factor = si / radius if inp.per_wheel_radius else si
        values.append(v * factor if lo <= v <= hi else None)
    head, rest = values[0], [v for v in values[1:] if v is not None]
    if inp.combine in ("single", "sum"):
        return None if head is None else head + sum(rest)
    if inp.combine == "mean":
        usable = ([] if head is None else [head]) + rest
        if not usable:
            return None
        return ((0.0 if head is None else head) + sum(rest)) / len(usable)
    # first_plus_mean_rest
    return None if head is None or not rest else head + sum(rest) / len(rest)


def reference_rows(path: Path, rt: LoadedRuntime) -> list[tuple]:
    period = rt.config.config.loop.period_s
    radius = rt.table.wheel_radius_m
    mapped: dict[tuple[int, int], list] = {}
    for inp in rt.mapping.inputs:
        if inp.message is not None:
            mapped.setdefault((inp.pgn, inp.source_address), []).append(inp)
    bam_keys = {(i.pgn, i.source_address) for i in rt.mapping.inputs if i.via_bam}
    bam = BamReassembler(pgns={p for p, _ in bam_keys}, sources={s for _, s in bam_keys})
    sampler = Sampler.from_mapping(rt.mapping)
    observer = make_estimator(rt.config.config.loop.observer, rt.table)
    inputs, outputs = ObserverInputs(), ObserverOutputs()

    frames = []
    for line in path.read_text(encoding="ascii").splitlines():
        stamp, _channel, frame = line.split()
        id_s, data_s = frame.split("#", 1)
        if data_s.startswith("R"):
            continue  # remote: the reader skips it
        frames.append((float(stamp[1:-1]), int(id_s, 16), len(id_s) == 8, bytes.fromhex(data_s)))

    def decode(t: float, can_id: int, extended: bool, data: bytes) -> None:
        if not extended or can_id & CAN_ERR_FLAG:
            return
        pgn, sa = pgn_of(can_id), can_id & 0xFF
        if pgn in (PGN_TP_CM, PGN_TP_DT) and (can_id >> 8) & 0xFF == 0xFF:  # PDU1: DA, global
            done = bam.feed(t, can_id, data)
            if done is None:
                return
            pgn, sa, data = done
        elif len(data) > 8:
            return
        inps = mapped.get((pgn, sa))
        if not inps:
            return
        message = inps[0].message
        raw = message.decode(data, decode_choices=False, scaling=False, allow_truncated=True)
        phys = message.decode(data, decode_choices=False, scaling=True, allow_truncated=True)
        if any(lay.name not in raw for i in inps for lay in i.layouts):
            return  # shorter than its mapped signals: rejected as a whole
        for inp in inps:
            value = _reference_value(inp, raw, phys, radius)
            if value is None:
                sampler.mark_unavailable(inp.index, t)
            else:
                sampler.update(inp.index, t, value)

    t_origin = float(math.floor(frames[0][0]))
    n = math.floor((frames[0][0] - t_origin) / period)
    t_last = frames[-1][0]
    rows = []
    i = 0
    while True:
        n += 1
        tick = t_origin + n * period
        if tick > t_last:
            break
        while frames[i][0] < tick:
            decode(*frames[i])
            i += 1
        sampler.sample(tick, inputs)
        observer.step(inputs, outputs)
        o = outputs
        rows.append((tick - t_origin, o.shaft_torque_nm, o.road_slope_rad, o.mode, o.valid,
                     o.gear, o.engine_speed_rad_s, o.wheel_speed_rad_s, o.backlash_pos_rad,
                     inputs.invalid_inputs, o.backlash_half_rad_est, o.ratio_error_est,
                     o.torque_offset_nm_est, o.torque_scale_est))
    return rows


def _first_difference(a: list[tuple], b: list[tuple]) -> str:
    for k, (x, y) in enumerate(zip(a, b, strict=False)):
        if repr(x) != repr(y):
            return f"row {k}: {x!r} != {y!r}"
    return f"{len(a)} rows vs {len(b)}"


# --- the tests ----------------------------------------------------------------------------------

def test_replay_estimates_are_bit_identical_to_the_plain_cantools_reference(golden_log, runtime):
    res = replay_frames(CanLogReader(golden_log), runtime.pipeline(),
                        runtime.config.config.loop.period_s)
    ref = reference_rows(golden_log, runtime)
    assert len(ref) > 500
    assert any(r[3] == 0 for r in ref) and any(r[3] == 1 for r in ref), "both modes exercised"
    assert sum(1 for r in ref if r[4]) > 300, "mostly valid estimates"
    assert [repr(r) for r in res.rows] == [repr(r) for r in ref], _first_difference(res.rows, ref)


def test_skipping_unread_frames_keeps_rows_counts_and_counters_of_a_full_iteration(
        golden_log, runtime):
    period = runtime.config.config.loop.period_s
    fast_pipe, plain_pipe = runtime.pipeline(), runtime.pipeline()
    reader = CanLogReader(golden_log)
    fast = replay_frames(reader, fast_pipe, period)
    plain = replay_frames(list(CanLogReader(golden_log)), plain_pipe, period)  # no skipping
    assert reader.skipped_frames > 0.8 * fast.frames, "most of a full bus is skipped"
    assert [repr(r) for r in fast.rows] == [repr(r) for r in plain.rows]
    assert (fast.frames, fast.ticks, fast.t_origin, fast.duration_s) == (
        plain.frames, plain.ticks, plain.t_origin, plain.duration_s)
    assert fast_pipe.decoder.counters == plain_pipe.decoder.counters
    c = fast_pipe.decoder.counters
    assert (c.error_frames, c.wrong_source, c.bad_dlc) == (1, 1, 1)
    assert reader.remote_frames == 1

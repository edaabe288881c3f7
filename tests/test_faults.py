"""The fault matrix of docs/faults.md, host side: decoder, sampler, observer and pipeline on
recorded time, the service loop on python-can's virtual bus (and a bus that fails on purpose),
bad configs and logs through the CLI, and the real truck log. The rows that need a real bus are
in test_faults_vcan.py."""

from __future__ import annotations

import errno
import logging
import math
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
from simcache import simulate_cached

from driveline_rt.can.j1939 import make_can_id, pgn_of
from driveline_rt.can.logs import CanLogReader
from driveline_rt.offline.replay import replay_frames
from driveline_rt.onboard.pipeline import EstimationPipeline, load_runtime
from driveline_rt.onboard.service import CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_RESTARTED, Service
from driveline_rt.params import default_config_dir
from driveline_rt.service_config import load_service_config
from driveline_rt.signals import InputFlag, Mode

CONFIG_DIR = default_config_dir()
CONFIG = CONFIG_DIR / "service.toml"
REAL_CONFIG = CONFIG_DIR / "service_real_truck.toml"
PERIOD_S = 0.01
EEC1, ETC1, ETC2, HRW = 0xF004, 0xF002, 0xF005, 0xFE6E
NA_TORQUE_NM = 125_000  # DRV_EST1's not-available raw value decodes above this


@pytest.fixture(scope="module")
def runtime():
    return load_runtime(load_service_config(CONFIG))


@pytest.fixture(scope="module")
def gear8():
    _, trace, frames = simulate_cached(CONFIG_DIR / "scenarios" / "tipin_gear8.toml")
    return trace, frames


@pytest.fixture(scope="module")
def upshift():
    _, trace, frames = simulate_cached(CONFIG_DIR / "scenarios" / "upshift_1_to_6.toml")
    return trace, frames


def _pgn(can_id: int) -> int:
    return pgn_of(can_id)


def _run(pipe, frames, t_end: float, period: float = PERIOD_S) -> dict[str, np.ndarray]:
    """Tick ``pipe`` at n·period up to ``t_end``, feeding every (t, id, data[, err, ext]) frame
    stamped before each tick; one row per tick."""
    rows = []
    it = iter(sorted(frames, key=lambda f: f[0]))
    nxt = next(it, None)
    for n in range(1, round(t_end / period) + 1):
        t = n * period
        while nxt is not None and nxt[0] < t:
            pipe.feed(*nxt)
            nxt = next(it, None)
        out = pipe.tick(t)
        rows.append((t, out.valid, out.shaft_torque_nm, out.mode, pipe.inputs.invalid_inputs,
                     pipe.sampler.stale_inputs, out.gear, out.road_slope_rad))
    cols = list(zip(*rows, strict=True))
    names = ("t", "valid", "torque", "mode", "invalid", "stale", "gear", "slope")
    return {k: np.array(v) for k, v in zip(names, cols, strict=True)}


def _truth_at(trace, t: np.ndarray) -> np.ndarray:
    return np.interp(t, trace.t_s, trace.shaft_torque_nm)


def _set_raw(db, can_id: int, data: bytes, **raw: int) -> bytes:
    """``data`` with the named signals' raw values replaced (cantools, not our codec)."""
    msg = db.get_message_by_frame_id(can_id & 0x1FFFFFFF)
    values = msg.decode(data, decode_choices=False, scaling=False)
    values.update(raw)
    return bytes(msg.encode(values, scaling=False, strict=False))


def _message(db, pgn: int):
    return next(m for m in db.messages if pgn_of(m.frame_id) == pgn)


# --- an input stops -----------------------------------------------------------------------------

SILENT_ECUS = {
    # ECU: (PGNs it stops sending, the input flags the outputs must name, first timeout)
    "engine": ((EEC1,), InputFlag.ENGINE_TORQUE | InputFlag.ENGINE_SPEED, "engine_speed"),
    "transmission": ((ETC1, ETC2), InputFlag.TRANSMISSION_STATE, "shift_in_process"),
    "brakes": ((HRW,), InputFlag.WHEEL_SPEED, "wheel_speed"),
}


@pytest.mark.parametrize("ecu", sorted(SILENT_ECUS))
def test_silent_ecu_makes_outputs_invalid_within_two_ticks_naming_the_input_and_recovers(
        runtime, gear8, ecu):
    pgns, flags, first_input = SILENT_ECUS[ecu]
    _, frames = gear8
    cut, back = 3.0, 3.8
    kept = [f for f in frames if not (cut <= f[0] < back and _pgn(f[1]) in pgns)]
    last = max(f[0] for f in frames if f[0] < cut and _pgn(f[1]) in pgns)
    timeout = getattr(runtime.config.config.inputs, first_input).timeout_s
    pipe = runtime.pipeline()
    r = _run(pipe, kept, 6.0)
    t, valid = r["t"], r["valid"]
    assert valid[(t > 2.0) & (t < cut)].all(), "valid while every ECU sends"
    gone = t[(t > cut) & ~valid]
    assert gone.size and gone[0] <= last + timeout + 2 * PERIOD_S + 1e-9
    assert gone[0] > last + timeout - PERIOD_S
    silent = (t > last + timeout + 2 * PERIOD_S) & (t < back)
    assert not valid[silent].any()
    assert np.all(r["mode"][silent] == Mode.INVALID)
    assert np.all(np.isnan(r["torque"][silent])), "no torque number while an input is missing"
    # which input: DRV_EST1 InvalidInputs and DRV_STATUS StaleInputs carry its flag
    assert np.all((r["invalid"][silent] & flags) != 0)
    assert np.all((r["stale"][silent] & flags) != 0)
    assert np.all((r["invalid"][silent] & ~int(flags | InputFlag.GEAR)) == 0)
    db = runtime.db
    est1 = db.get_message_by_name("DRV_EST1")
    status = db.get_message_by_name("DRV_STATUS")
    pipe2 = runtime.pipeline()
    _run(pipe2, kept, back - 0.05)
    e1 = est1.decode(_encoder(runtime).encode_est1(pipe2.outputs, pipe2.inputs.invalid_inputs),
                     decode_choices=False)
    st = status.decode(_encoder(runtime).encode_status(
        pipe2.decoder.counters, stale_inputs=pipe2.sampler.stale_inputs), decode_choices=False)
    assert e1["EstValid"] == 0 and e1["InvalidInputs"] & flags and e1["EstShaftTorque"] > 1e5
    assert st["StaleInputs"] & flags
    # back: valid again without anything restarted
    assert valid[(t > back + 1.0)].mean() > 0.95


def _encoder(runtime):
    from driveline_rt.can.codec import OutputEncoder

    return OutputEncoder(runtime.db, 0x2A)


# --- not available, error and out-of-range raw values -------------------------------------------

RAW_FAULTS = [
    # (input, PGN, signal, raw value, counter that must grow)
    ("engine_speed", EEC1, "EngSpeed", 0xFFFF, "not_available"),
    ("engine_speed", EEC1, "EngSpeed", 0xFE00, "not_available"),  # J1939 'error'
    ("engine_speed", EEC1, "EngSpeed", 0xFB00, "not_available"),  # reserved range
    ("engine_torque", EEC1, "ActualEngPercentTorque", 0xFF, "not_available"),
    ("engine_torque", EEC1, "ActualEngPercentTorque", 0xFE, "not_available"),
    ("wheel_speed", HRW, "RearAxleLeftWheelSpeed", 0xFFFF, None),  # the right wheel still counts
    ("current_gear", ETC2, "TransCurrentGear", 0xFF, "not_available"),
    ("current_gear", ETC2, "TransCurrentGear", 0xFE, "not_available"),
    ("shift_in_process", ETC1, "TransShiftInProcess", 3, "not_available"),
    ("shift_in_process", ETC1, "TransShiftInProcess", 2, "not_available"),  # 2-bit 'error'
    ("driveline_engaged", ETC1, "TransDrivelineEngaged", 3, "not_available"),
]


@pytest.mark.parametrize(("name", "pgn", "signal", "raw", "counter"), RAW_FAULTS,
                         ids=[f"{s}={r:#x}" for _, _, s, r, _ in RAW_FAULTS])
def test_not_available_and_error_raw_values_are_missing_never_numbers(
        runtime, gear8, name, pgn, signal, raw, counter):
    _, frames = gear8
    db = runtime.db
    a, b = 3.0, 3.5
    hit = 0
    bad = []
    for f in frames:
        if a <= f[0] < b and _pgn(f[1]) == pgn:
            bad.append((f[0], f[1], _set_raw(db, f[1], f[2], **{signal: raw})))
            hit += 1
        else:
            bad.append(f)
    pipe = runtime.pipeline()
    r = _run(pipe, bad, 5.0)
    t, valid = r["t"], r["valid"]
    first = min(f[0] for f in frames if a <= f[0] and _pgn(f[1]) == pgn)
    inside = (t > first + PERIOD_S) & (t < b)
    c = pipe.decoder.counters
    clean = runtime.pipeline()
    _run(clean, frames, 5.0)
    # the simulated AMT sends its converter lockup as 'not available' in every ETC1
    base = clean.decoder.counters
    if counter is None:  # a mean over wheels: one wheel missing leaves a number
        assert valid[inside].all() and c.not_available == base.not_available
        return
    assert getattr(c, counter) - getattr(base, counter) == hit, "every one is flagged"
    assert not valid[inside].any() and np.all(np.isnan(r["torque"][inside]))
    flag = runtime.mapping[name].flag
    assert np.all(r["invalid"][inside] & flag)
    assert valid[t > b + 1.0].mean() > 0.95


def test_both_rear_wheels_not_available_is_missing(runtime, gear8):
    _, frames = gear8
    db = runtime.db
    bad = [(f[0], f[1], _set_raw(db, f[1], f[2], RearAxleLeftWheelSpeed=0xFFFF,
                                  RearAxleRightWheelSpeed=0xFE00))
           if 3.0 <= f[0] < 3.5 and _pgn(f[1]) == HRW else f for f in frames]
    pipe = runtime.pipeline()
    r = _run(pipe, bad, 4.0)
    inside = (r["t"] > 3.02) & (r["t"] < 3.5)
    assert not r["valid"][inside].any()
    assert np.all(r["invalid"][inside] & InputFlag.WHEEL_SPEED)
    assert pipe.decoder.counters.not_available > 0


def test_out_of_dbc_range_value_is_missing_not_a_number(runtime, gear8, tmp_path):
    """A vehicle DBC may give a narrower range than J1939's (here EngSpeed [0|3000] rpm): a
    raw value inside J1939's available range but outside the DBC's is out of range, not a
    number, and the outputs go invalid."""
    from driveline_rt.can.dbc import load_database
    from driveline_rt.can.mapping import compile_mapping

    text = (CONFIG_DIR.parent / "dbc" / "driveline_rt.dbc").read_text()
    narrow = tmp_path / "narrow.dbc"
    narrow.write_text(text.replace('EngSpeed : 24|16@1+ (0.125,0) [0|8031.875]',
                                   'EngSpeed : 24|16@1+ (0.125,0) [0|3000]'))
    db = load_database(narrow)
    mapping = compile_mapping(runtime.config.config.inputs, db,
                              wheel_radius_m=runtime.vehicle.vehicle.wheel_radius_m)
    _, frames = gear8
    bad = []
    n = 0
    for f in frames:
        if 3.0 <= f[0] < 3.3 and _pgn(f[1]) == EEC1:
            bad.append((f[0], f[1], _set_raw(db, f[1], f[2], EngSpeed=3500 * 8)))
            n += 1
        elif f[0] < 4.5:
            bad.append(f)
    pipe = EstimationPipeline(db, mapping, runtime.table)
    r = _run(pipe, bad, 4.5)
    c = pipe.decoder.counters
    assert c.out_of_range == n and c.frames_rejected == n  # a required input: frame rejected
    first = min(f[0] for f in bad if 3.0 <= f[0] and _pgn(f[1]) == EEC1)
    inside = (r["t"] > first + PERIOD_S) & (r["t"] < 3.3)
    assert not r["valid"][inside].any() and np.all(np.isnan(r["torque"][inside]))
    assert np.all(r["invalid"][inside] & InputFlag.ENGINE_SPEED)
    # valid again once the observer has settled (one period of gear 8's first mode, 0.32 s)
    assert r["valid"][r["t"] > 3.7].all()


# --- malformed frames ---------------------------------------------------------------------------

def test_short_long_empty_error_and_remote_frames_are_counted_and_ignored(runtime, gear8):
    _, frames = gear8
    eec1_id = next(f[1] for f in frames if _pgn(f[1]) == EEC1)
    junk = []
    for k in range(50):
        t = 3.0 + k * 0.01 + 0.003
        junk += [(t, eec1_id, b"\x01\x02\x03"),           # truncated
                 (t, eec1_id, bytes(12)),                  # over-long (an FD frame)
                 (t, eec1_id, b""),                        # empty
                 (t, CAN_ERR_CRTL, bytes(8), True),        # error frame
                 (t, eec1_id, b"", False, True, True)]     # remote request
    frames = [f for f in frames if f[0] < 5.0]
    clean = runtime.pipeline()
    ref = _run(clean, frames, 5.0)
    pipe = runtime.pipeline()
    r = _run(pipe, frames + junk, 5.0)
    c = pipe.decoder.counters
    assert c.bad_dlc == 150 and c.error_frames == 50 and c.remote == 50
    assert c.frames_rejected == 250
    assert c.frames_in == clean.decoder.counters.frames_in + len(junk)
    # the good frames around them give exactly the same estimates
    np.testing.assert_array_equal(r["valid"], ref["valid"])
    np.testing.assert_allclose(r["torque"], ref["torque"], equal_nan=True)


# --- spoofing and address-claim fights ----------------------------------------------------------

def test_our_pgns_from_an_unexpected_source_are_counted_and_ignored(runtime, gear8):
    frames = [f for f in gear8[1] if f[0] < 5.9]
    db = runtime.db
    spoof = []
    for f in frames:
        pgn = _pgn(f[1])
        if pgn in (EEC1, HRW, ETC1, ETC2):
            sa = 0x17 if pgn != EEC1 else 0x01
            # absurd values: full torque at 3000 rpm, 200 km/h, neutral
            msg = _message(db, pgn)
            data = _set_raw(db, msg.frame_id, f[2], **{
                EEC1: {"ActualEngPercentTorque": 250, "EngSpeed": 24000},
                HRW: {"RearAxleLeftWheelSpeed": 51200, "RearAxleRightWheelSpeed": 51200},
                ETC1: {"TransShiftInProcess": 1},
                ETC2: {"TransCurrentGear": 125},
            }[pgn])
            spoof.append((f[0] + 0.001, make_can_id(6, pgn, sa), data))
    # address claimed (PGN 0xEE00) by two ECUs fighting for our address
    claims = [(0.5 + k * 0.1, make_can_id(6, 0xEE00, 0x2A), bytes(8)) for k in range(40)]
    ref = _run(runtime.pipeline(), frames, 6.0)
    pipe = runtime.pipeline()
    r = _run(pipe, frames + spoof + claims, 6.0)
    c = pipe.decoder.counters
    assert c.wrong_source == len(spoof) and c.frames_rejected == len(spoof)
    np.testing.assert_array_equal(r["valid"], ref["valid"])
    np.testing.assert_allclose(r["torque"], ref["torque"], equal_nan=True)
    # and the kernel filters only let the pinned sources through
    for flt in runtime.mapping.can_filters():
        assert flt["can_mask"] & 0xFF == 0xFF, "filters match the source address"


# --- floods and the newest sample ---------------------------------------------------------------

def test_the_newest_sample_before_a_tick_is_the_one_used(runtime, gear8):
    _, frames = gear8
    pipe = runtime.pipeline()
    eec1 = [f for f in frames if _pgn(f[1]) == EEC1]
    _run(pipe, [f for f in frames if f[0] < 2.0], 2.0)
    db = runtime.db
    t = 2.0 + 0.001
    for rpm_raw in (8000, 9000, 10_000):  # 1000, 1125, 1250 rpm within one tick
        pipe.feed(t, eec1[0][1], _set_raw(db, eec1[0][1], eec1[0][2], EngSpeed=rpm_raw))
        t += 0.002
    pipe.tick(2.01)
    assert pipe.inputs.engine_speed_rad_s == pytest.approx(1250 * math.pi / 30)


def test_a_tenfold_flood_of_relevant_and_irrelevant_ids_changes_no_estimate(runtime, gear8):
    _, frames = gear8
    flood = []
    for f in frames:
        # the same frame nine more times within the next 9 us, never across a tick: relevant
        # IDs at 10x; the estimates must be exactly those without the flood
        if (2.0 <= f[0] < 6.0 and _pgn(f[1]) in (EEC1, HRW)
                and math.floor(f[0] / PERIOD_S) == math.floor((f[0] + 1e-5) / PERIOD_S)):
            flood += [(f[0] + 1e-6 * k, f[1], f[2]) for k in range(1, 10)]
    # irrelevant: other PGNs and other sources, 10x the normal frame count
    n_irrelevant = 10 * len([f for f in frames if 2.0 <= f[0] < 6.0])
    rng = np.random.default_rng(1)
    for k in range(n_irrelevant):
        can_id = make_can_id(3, 0xFE00 + int(rng.integers(0, 0x40)) * 2 + 0x80,
                             int(rng.integers(0x10, 0xF0)))
        flood.append((2.0 + 4.0 * k / n_irrelevant, can_id, rng.bytes(8)))
    ref = _run(runtime.pipeline(), frames, 7.0)
    pipe = runtime.pipeline()
    r = _run(pipe, frames + flood, 7.0)
    np.testing.assert_array_equal(r["valid"], ref["valid"])
    np.testing.assert_allclose(r["torque"], ref["torque"], equal_nan=True, rtol=1e-9)
    assert pipe.decoder.counters.frames_rejected == 0
    ref_in = sum(1 for f in frames if f[0] < 7.0)
    assert pipe.decoder.counters.frames_in == ref_in + len(flood)


# --- gear change, neutral, reverse, shift, a ratio that is no gear ------------------------------

def test_upshifts_give_invalid_windows_not_spikes_and_reinitialise_cleanly(runtime, upshift):
    trace, frames = upshift
    pipe = runtime.pipeline()
    end = float(trace.t_s[-1])
    r = _run(pipe, frames, end)
    t, valid, torque = r["t"], r["valid"], r["torque"]
    truth = _truth_at(trace, t)
    def state(name, lag_s):
        return np.interp(t - lag_s, trace.t_s, getattr(trace, name).astype(float)) > 0.5

    # ETC1 reports every 10 ms and the sample is a tick old: allow 30 ms to see a state
    shifting = state("shift_in_process", 0.0) & state("shift_in_process", 0.03)
    engaged = state("driveline_engaged", 0.0) | state("driveline_engaged", 0.03)
    assert shifting.any()
    # no torque claimed while disengaged; while the transmission shifts, only before the
    # driveline opens (the AMT's ramp-down, the old gear still carrying the torque), never
    # from the opening to the end of the shift (the ramp back up)
    assert not valid[~engaged].any()
    peak = np.max(np.abs(trace.shaft_torque_nm))
    edges = np.diff(shifting.astype(int), prepend=0, append=0)
    runs = list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))
    assert len(runs) == 5  # 1 → 6
    for a, b in runs:
        opened = a + int(np.argmax(~engaged[a:b]))
        assert not engaged[opened]
        assert not valid[opened:b].any()
        assert np.all(r["mode"][opened:b][~valid[opened:b]] >= Mode.DECOUPLED)
        ramp = np.flatnonzero(valid[a:opened]) + a
        assert len(ramp) > 0
        assert np.max(np.abs(torque[ramp] - truth[ramp])) < 0.10 * peak
    # every gear held longer than the observer's settling time (one period of its first
    # driveline mode: 1.3 s in gear 1, 1.1 s in gear 2) was estimated again after its shift:
    # re-initialised, and on the truth within a second of each re-engagement
    gears = set(r["gear"][valid].tolist())
    assert set(range(3, 7)) <= gears, gears
    settled = valid & (_valid_for_s(t, valid) > 1.0)
    err = np.abs(torque[settled] - truth[settled])
    assert settled.sum() > 150 and err.max() < 0.10 * peak


def _valid_for_s(t: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """How long each tick's estimate has been valid without a break."""
    since = np.zeros_like(t)
    start = None
    for i, ok in enumerate(valid):
        start = (t[i] if start is None else start) if ok else None
        since[i] = t[i] - start if ok else 0.0
    return since


def test_first_estimates_after_a_shift_are_not_false_torque(runtime, upshift):
    """A gear re-engages with the first driveline mode ringing, up to 70 % of peak away from
    the quasi-static torque the observer restarts from: the transient gains of the table lock
    on before it claims (no extra settling time: ``settle_periods`` 0 is the default)."""
    trace, frames = upshift
    pipe = EstimationPipeline(runtime.db, runtime.mapping, runtime.table, settle_periods=0)
    r = _run(pipe, frames, float(trace.t_s[-1]))
    valid = r["valid"]
    err = np.abs(r["torque"][valid] - _truth_at(trace, r["t"])[valid])
    assert valid.sum() > 400
    assert err.max() < 0.10 * np.max(np.abs(trace.shaft_torque_nm))


@pytest.mark.parametrize(("gear_raw", "ratio_raw", "why"), [
    (125, None, "neutral"), (124, None, "reverse"), (251, None, "park"),
    (None, 1000, "ratio 1.000 matches no gear 8"), (125 + 20, None, "gear 20 not in the table"),
])
def test_no_torque_claim_in_neutral_reverse_park_or_an_unknown_ratio(runtime, gear8, gear_raw,
                                                                    ratio_raw, why):
    _, frames = gear8
    db = runtime.db
    a, b = 3.0, 4.0
    raw = {}
    if gear_raw is not None:
        raw["TransCurrentGear"] = gear_raw
    if ratio_raw is not None:
        raw["TransActualGearRatio"] = ratio_raw
    bad = [(f[0], f[1], _set_raw(db, f[1], f[2], **raw)) if a <= f[0] < b and _pgn(f[1]) == ETC2
           else f for f in frames]
    r = _run(runtime.pipeline(), bad, 6.0)
    t = r["t"]
    first = min(f[0] for f in frames if a <= f[0] and _pgn(f[1]) == ETC2)
    inside = (t > first + PERIOD_S) & (t < b)
    assert not r["valid"][inside].any(), why
    assert np.all(np.isnan(r["torque"][inside]))
    assert r["valid"][t > b + 1.5].mean() > 0.9, "valid again once back in gear"


# --- torque converter ---------------------------------------------------------------------------

def test_no_torque_while_the_converter_is_unlocked(gear8):
    """An automatic (lockup required): ETC1 saying 'unlocked' or 'not available' decouples."""
    cfg = load_service_config(REAL_CONFIG)
    # the simulated truck's files with the real truck's converter rule
    from driveline_rt.can.mapping import compile_mapping

    rt = load_runtime(load_service_config(CONFIG))
    inputs = rt.config.config.inputs.model_copy(update={
        "torque_converter_lockup": cfg.config.inputs.torque_converter_lockup})
    rt.mapping = compile_mapping(inputs, rt.db, wheel_radius_m=rt.vehicle.vehicle.wheel_radius_m)
    _, frames = gear8
    db = rt.db
    out = []
    for f in frames:
        if _pgn(f[1]) == ETC1:
            lock = 0 if 3.0 <= f[0] < 4.0 else (3 if 4.0 <= f[0] < 4.5 else 1)
            out.append((f[0], f[1], _set_raw(db, f[1], f[2], TorqueConverterLockupEngaged=lock)))
        else:
            out.append(f)
    r = _run(rt.pipeline(), out, 7.0)
    t = r["t"]
    assert r["valid"][(t > 2.0) & (t < 3.0)].all()
    unlocked = (t > 3.02) & (t < 4.5)
    assert not r["valid"][unlocked].any() and np.all(np.isnan(r["torque"][unlocked]))
    assert r["valid"][t > 5.5].mean() > 0.9


# --- observer divergence and NaN ----------------------------------------------------------------

def test_divergence_resets_from_measured_speeds_is_counted_and_sent_in_status(runtime, gear8):
    trace, frames = gear8
    pipe = runtime.pipeline()
    obs = pipe.observer
    it = iter(frames)
    nxt = next(it)
    reset_tick = None
    for n in range(1, 701):
        t = n * PERIOD_S
        while nxt is not None and nxt[0] < t:
            pipe.feed(*nxt)
            nxt = next(it, None)
        if 3.0 <= t and reset_tick is None:
            # a model running away from the measurements (a corrupted state, a wrong table)
            obs.x[1] += 20.0
            obs.x[0] += 20.0 * runtime.table.gear(8).two_mass.i_total
        out = pipe.tick(t)
        if reset_tick is None and obs.resets:
            reset_tick = t
    assert obs.resets == 1 and reset_tick is not None and reset_tick < 4.0
    status = runtime.db.get_message_by_name("DRV_STATUS").decode(
        _encoder(runtime).encode_status(pipe.decoder.counters, observer_resets=obs.resets),
        decode_choices=False)
    assert status["ObserverResets"] == 1
    # re-initialised from the measured speeds: back on the truth
    assert out.valid
    assert out.shaft_torque_nm == pytest.approx(float(_truth_at(trace, np.array([7.0]))[0]),
                                                abs=0.1 * np.max(np.abs(trace.shaft_torque_nm)))


def test_absurd_but_available_values_never_give_a_non_finite_valid_estimate(runtime, gear8):
    """Extremes of every mapped signal's available range, in turn: the estimate may be wrong
    (the ECU says so), but it is never NaN or inf while claimed valid."""
    _, frames = gear8
    db = runtime.db
    extremes = {EEC1: [{"EngSpeed": 0xFAFF}, {"EngSpeed": 0}, {"ActualEngPercentTorque": 250},
                       {"ActualEngPercentTorque": 0}],
                HRW: [{"RearAxleLeftWheelSpeed": 0xFAFF, "RearAxleRightWheelSpeed": 0xFAFF},
                      {"RearAxleLeftWheelSpeed": 0, "RearAxleRightWheelSpeed": 0}],
                ETC2: [{"TransActualGearRatio": 0xFAFF}, {"TransActualGearRatio": 0}]}
    for pgn, variants in extremes.items():
        for raw in variants:
            bad = [(f[0], f[1], _set_raw(db, f[1], f[2], **raw))
                   if 3.0 <= f[0] < 3.6 and _pgn(f[1]) == pgn else f for f in frames]
            r = _run(runtime.pipeline(), bad, 5.0)
            v = r["valid"]
            assert np.all(np.isfinite(r["torque"][v])), (pgn, raw)
            assert np.all(np.isfinite(r["slope"][v])), (pgn, raw)
            assert v[r["t"] > 2.0].any()


# --- the service loop: error frames, ENOBUFS, interface down, counters in the log -------------

class _FaultyBus(can.BusABC):
    """A python-can bus in front of the virtual bus whose sends and receives fail on demand with
    the errors python-can's SocketCAN backend raises (CanOperationError with the errno)."""

    def __init__(self, channel: str) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel)
        self.send_errno: int | None = None
        self.recv_errno: int | None = None
        self.sends = 0
        self.send_timeouts: list[float | None] = []
        super().__init__(channel=channel)
        self.channel_info = f"faulty {channel}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sends += 1
        self.send_timeouts.append(timeout)
        if self.send_errno is not None:
            raise can.CanOperationError(f"Failed to transmit: {errno.errorcode[self.send_errno]}",
                                        self.send_errno)
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        if self.recv_errno is not None:
            if timeout:
                time.sleep(timeout)
            raise can.CanOperationError("Failed to receive", self.recv_errno)
        return self._inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()


def _start(service: Service) -> threading.Thread:
    th = threading.Thread(target=service.run, daemon=True)
    th.start()
    return th


def _play_in_thread(bus: can.BusABC, frames, stop: threading.Event) -> threading.Thread:
    from driveline_rt.offline.playback import play

    th = threading.Thread(target=play, args=(bus, frames),
                          kwargs={"stop": stop}, daemon=True)
    th.start()
    return th


def test_enobufs_drops_and_counts_the_frame_and_never_blocks_the_loop(runtime, caplog):
    ch = f"faults-{uuid.uuid4().hex[:8]}"
    bus = _FaultyBus(ch)
    bus.send_errno = errno.ENOBUFS
    service = Service(runtime, bus)
    with caplog.at_level(logging.WARNING, logger="driveline_rt.onboard.service"):
        service.run(max_ticks=200)  # the first 25 send nothing: the J1939 address claim wait
    bus.shutdown()
    c = service.counters
    assert c.ticks == 200
    assert c.frames_out == 0 and c.frames_out_dropped == bus.sends > 150
    assert set(bus.send_timeouts) == {0.0}, "sends never wait for the queue"
    assert any("ENOBUFS" in r.getMessage() for r in caplog.records)
    # logged once, not once per frame
    assert sum("CAN send failed" in r.getMessage() for r in caplog.records) == 1


def test_interface_down_then_up_no_crash_invalid_while_down_resumes(runtime, gear8, caplog):
    _, frames = gear8
    ch = f"faults-{uuid.uuid4().hex[:8]}"
    bus = _FaultyBus(ch)
    ecu = can.Bus(interface="virtual", channel=ch)
    mon = can.Bus(interface="virtual", channel=ch)
    service = Service(runtime, bus)
    stop = threading.Event()
    with caplog.at_level(logging.WARNING, logger="driveline_rt.onboard.service"):
        th = _start(service)
        player = _play_in_thread(ecu, [f for f in frames if f[0] < 6.0], stop)
        try:
            time.sleep(2.5)
            was_valid = service.pipeline.outputs.valid
            bus.recv_errno = bus.send_errno = errno.ENETDOWN
            time.sleep(1.0)
            down_valid = service.pipeline.outputs.valid
            down_invalid = service.pipeline.inputs.invalid_inputs
            bus.recv_errno = bus.send_errno = None
            time.sleep(1.5)
            up_valid = service.pipeline.outputs.valid
            assert th.is_alive(), "the loop survived the interface going down"
        finally:
            stop.set()
            service.stop()
            th.join(5)
            player.join(5)
            for b in (bus, ecu, mon):
                b.shutdown()
    assert was_valid and not down_valid and up_valid
    assert down_invalid & (InputFlag.ENGINE_SPEED | InputFlag.WHEEL_SPEED)
    c = service.counters
    assert c.receive_errors > 0 and c.frames_out_dropped > 0
    text = " ".join(r.getMessage() for r in caplog.records)
    assert "CAN receive failed" in text and "CAN send failed" in text


@pytest.mark.parametrize(("err_class", "bus_offs", "level"), [
    (CAN_ERR_BUSOFF, 1, logging.ERROR), (CAN_ERR_CRTL, 0, logging.WARNING)])
def test_bus_off_and_controller_error_frames_are_logged_counted_and_recovered(
        runtime, gear8, caplog, err_class, bus_offs, level):
    _, frames = gear8
    ch = f"faults-{uuid.uuid4().hex[:8]}"
    svc_bus = can.Bus(interface="virtual", channel=ch)
    ecu = can.Bus(interface="virtual", channel=ch)
    service = Service(runtime, svc_bus)
    stop = threading.Event()
    with caplog.at_level(logging.INFO, logger="driveline_rt.onboard.service"):
        th = _start(service)
        player = _play_in_thread(ecu, [f for f in frames if f[0] < 5.0], stop)
        try:
            time.sleep(2.0)
            ecu.send(can.Message(arbitration_id=err_class, is_error_frame=True,
                                 is_extended_id=False, data=bytes([0, 0x04, 0, 0, 0, 0, 0, 0])))
            if err_class == CAN_ERR_BUSOFF:
                time.sleep(0.2)
                ecu.send(can.Message(arbitration_id=CAN_ERR_RESTARTED, is_error_frame=True,
                                     is_extended_id=False, data=bytes(8)))
            time.sleep(1.5)
            recovered = service.pipeline.outputs.valid
        finally:
            stop.set()
            service.stop()
            th.join(5)
            player.join(5)
            svc_bus.shutdown()
            ecu.shutdown()
    c = service.counters
    assert c.bus_errors == 1 and c.bus_offs == bus_offs
    n_err = 1 + (err_class == CAN_ERR_BUSOFF)
    assert service.pipeline.decoder.counters.error_frames == n_err
    assert any(r.levelno == level and "CAN controller" in r.getMessage() for r in caplog.records)
    assert recovered, "estimates valid again after the error frames"
    assert any("bus_errors=1" in r.getMessage() for r in caplog.records if "counters:" in
               r.getMessage())


def test_counters_go_to_the_log_every_interval_and_to_drv_status(runtime, gear8, caplog):
    _, frames = gear8
    cfg = runtime.config.config
    fast_log = cfg.model_copy(update={"logging": cfg.logging.model_copy(
        update={"counters_interval_s": 0.5})})
    from driveline_rt.onboard.pipeline import LoadedRuntime
    from driveline_rt.service_config import LoadedServiceConfig

    loaded = LoadedServiceConfig(fast_log, runtime.config.source)
    rt = LoadedRuntime(loaded, runtime.db, runtime.vehicle, runtime.table, runtime.mapping)
    ch = f"faults-{uuid.uuid4().hex[:8]}"
    svc_bus = can.Bus(interface="virtual", channel=ch)
    ecu = can.Bus(interface="virtual", channel=ch)
    mon = can.Bus(interface="virtual", channel=ch)
    service = Service(rt, svc_bus)
    status_msg = runtime.db.get_message_by_name("DRV_STATUS")
    got = []
    stop = threading.Event()

    def listen():
        while not stop.is_set():
            m = mon.recv(0.05)
            if m is not None and m.arbitration_id == service.encoder.status_id:
                got.append(status_msg.decode(m.data, decode_choices=False))

    listener = threading.Thread(target=listen, daemon=True)
    with caplog.at_level(logging.INFO, logger="driveline_rt.onboard.service"):
        listener.start()
        played = [f for f in frames if f[0] < 3.0]
        stats_box = {}
        th = threading.Thread(target=service.run, kwargs={"duration_s": 3.5}, daemon=True)
        th.start()

        def player():
            from driveline_rt.offline.playback import play
            stats_box["s"] = play(ecu, played)

        p = threading.Thread(target=player, daemon=True)
        p.start()
        th.join(30)
        p.join(30)
        time.sleep(0.2)
        stop.set()
        listener.join(5)
    for b in (svc_bus, ecu, mon):
        b.shutdown()
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("counters:")]
    assert len(lines) >= 6, "every 0.5 s and once at the end"
    dec = service.pipeline.decoder.counters
    assert f"frames_in={dec.frames_in}" in lines[-1]
    assert f"frames_out={service.counters.frames_out}" in lines[-1]
    assert dec.frames_in == stats_box["s"].sent == len(played)
    assert len(got) >= 3
    assert got[-1]["FramesIn"] <= dec.frames_in % 65536
    assert all(s["FramesRejected"] == 0 for s in got)


# --- start-up: bad configs, DBC, gain tables -----------------------------------------------------

def _config_with(tmp_path: Path, base: Path, *replacements: tuple[str, str]) -> Path:
    text = base.read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    text = text.replace('dbc = "../dbc/', f'dbc = "{base.parent.parent}/dbc/')
    for key in ("vehicle", "gain_table"):
        text = text.replace(f'{key} = "', f'{key} = "{base.parent}/', 1)
    p = tmp_path / "service.toml"
    p.write_text(text)
    return p


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "driveline_rt", *args], capture_output=True,
                          text=True, timeout=120)


def _run_service(cfg: Path) -> subprocess.CompletedProcess:
    return _run_cli("run", "--interface", "virtual", "--channel", f"bad-{uuid.uuid4().hex[:6]}",
                    "--config", str(cfg), "--duration", "0.5")


@pytest.mark.parametrize(("replace", "expected"), [
    (("observer = \"hybrid\"", "observer = \"kalman\""), "loop.observer"),
    (("est1_period_s = 0.01", "est1_period_s = -1"), "outputs.est1_period_s"),
    (("[inputs.engine_speed]\nmessage = \"EEC1\"", "[inputs.engine_speed]\nmessage = \"EEC9\""),
     "inputs.engine_speed.message"),
    (("unit = \"rpm\"", "unit = \"km/h\""), "inputs.engine_speed.unit"),
    (("timeout_s = 0.5    # EBC2", "timeout_s = 0    # EBC2"), "inputs.wheel_speed.timeout_s"),
])
def test_bad_service_config_refuses_to_start_with_exit_2_naming_file_and_field(
        tmp_path, replace, expected):
    base = CONFIG if "EBC2" not in replace[0] else CONFIG_DIR / "service_ebc2.toml"
    proc = _run_service(_config_with(tmp_path, base, replace))
    assert proc.returncode == 2, proc.stderr
    assert "service.toml" in proc.stderr and expected in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_dbc_missing_a_mapped_signal_refuses_to_start_naming_dbc_message_and_signal(tmp_path):
    dbc = CONFIG_DIR.parent / "dbc" / "driveline_rt.dbc"
    text = dbc.read_text()
    line = next(x for x in text.splitlines() if x.startswith(" SG_ TransShiftInProcess "))
    bad_dbc = tmp_path / "missing.dbc"
    text = "\n".join(x for x in text.replace(line + "\n", "").splitlines()
                     if not (x.startswith("VAL_ ") and " TransShiftInProcess " in x))
    bad_dbc.write_text(text + "\n")
    cfg = _config_with(tmp_path, CONFIG, ('dbc = "../dbc/driveline_rt.dbc"',
                                          f'dbc = "{bad_dbc}"'))
    proc = _run_service(cfg)
    assert proc.returncode == 2, proc.stderr
    assert "missing.dbc" in proc.stderr and "TransShiftInProcess" in proc.stderr
    assert "ETC1" in proc.stderr and "inputs.shift_in_process" in proc.stderr


@pytest.mark.parametrize(("replace", "expected"), [
    # a table designed for another vehicle
    (('gain_table = "gains_truck_4x2.json"', 'gain_table = "gains_truck_real_automatic.json"'),
     "gains_truck_real_automatic.json"),
    # the right vehicle, another loop period
    (("period_s = 0.01 ", "period_s = 0.02 "), "period"),
])
def test_gain_table_for_another_vehicle_or_period_refuses_to_start(tmp_path, replace, expected):
    proc = _run_service(_config_with(tmp_path, CONFIG, replace))
    assert proc.returncode == 2, proc.stderr
    assert expected in proc.stderr and "Traceback" not in proc.stderr


def test_missing_config_file_refuses_to_start(tmp_path):
    proc = _run_service(tmp_path / "nope.toml")
    assert proc.returncode == 2 and "nope.toml" in proc.stderr


# --- corrupt and truncated log lines in replay --------------------------------------------------

def test_replay_of_a_corrupt_log_names_file_and_line_or_skips_and_counts(tmp_path, gear8):
    from driveline_rt.can.logs import write_candump_log

    _, frames = gear8
    good = tmp_path / "good.log"
    n = write_candump_log(good, (f._replace(t_s=1_700_000_000.0 + f.t_s) for f in frames[:3000]))
    lines = good.read_text().splitlines()
    lines[100] = lines[100][:25]                 # truncated mid-identifier
    lines[200] = lines[200].replace("#", "#ZZ")  # not hex
    lines[300] = "(1700000003.0) vcan0 "          # no frame at all
    bad = tmp_path / "bad.log"
    bad.write_text("\n".join(lines) + "\n" + lines[-1][:20])  # and a truncated last line
    proc = _run_cli("replay", str(bad), "--offline", "--config", str(CONFIG))
    assert proc.returncode == 2, proc.stderr
    assert "bad.log:101" in proc.stderr, proc.stderr
    proc = _run_cli("replay", str(bad), "--offline", "--config", str(CONFIG), "--skip-bad-lines")
    assert proc.returncode == 0, proc.stderr
    assert f"{n - 3} frames" in proc.stdout and "bad lines skipped 4" in proc.stdout, proc.stdout


# --- a hung loop: the systemd unit -------------------------------------------------------------

def test_unit_template_retries_75_never_2_and_verifies(tmp_path, repo_root):
    unit = repo_root / "systemd" / "driveline-rt@.service"
    text = unit.read_text()
    for line in ("WatchdogSec=2s", "Restart=on-failure", "Type=notify",
                 "RestartPreventExitStatus=2", "RestartForceExitStatus=75",
                 "BindsTo=sys-subsystem-net-devices-%i.device", "CPUSchedulingPolicy=fifo",
                 "LimitMEMLOCK=infinity", "StateDirectory=driveline-rt"):
        assert f"\n{line}" in text, line
    assert "--channel %i" in text
    assert not (repo_root / "systemd" / "driveline-rt.service").exists()  # one unit, not two
    # systemd-analyze parses every directive and checks that ExecStart exists: point it at
    # this checkout's entry point. A broken copy shows the check would notice. systemd < 254
    # does not know the back-off keys yet and says it ignores them: that is all it may say.
    exe = Path(sys.executable).resolve()
    text = text.replace("/usr/local/bin/driveline-rt", f"{exe} -m driveline_rt")
    newer_only = ("RestartSteps", "RestartMaxDelaySec")

    def verify(unit_text: str, where: Path) -> list[str]:
        where.mkdir()
        (where / "driveline-rt@.service").write_text(unit_text)
        instance = where / "driveline-rt@vcan0.service"
        proc = subprocess.run(["systemd-analyze", "verify", "--man=no", str(instance)],
                              capture_output=True, text=True, timeout=60)
        return [x for x in (proc.stdout + proc.stderr).splitlines()
                if (str(where) in x or proc.returncode)
                and not any(f"Unknown key '{k}'" in x for k in newer_only)]

    assert verify(text, tmp_path / "ok") == []
    broken = verify(text.replace("WatchdogSec=2s", "WatchdogSec=soon"), tmp_path / "broken")
    assert any("WatchdogSec" in x or "ignoring" in x for x in broken), broken


def test_readme_installs_the_unit_and_the_documentation_it_names(repo_root):
    readme = (repo_root / "README.md").read_text()
    unit = (repo_root / "systemd" / "driveline-rt@.service").read_text()
    doc = next(x for x in unit.splitlines() if x.startswith("Documentation="))
    target = doc.removeprefix("Documentation=file://")
    assert f"install -Dm644 README.md {target}" in readme
    assert "install -Dm644 systemd/driveline-rt@.service /etc/systemd/system/" in readme
    assert "driveline-rt@can0" in readme


# --- the real truck log -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def real_log(shared_dir):
    return shared_dir / "data" / "real-truck" / "normal-drive.log"


@pytest.fixture(scope="module")
def real_runtime():
    return load_runtime(load_service_config(REAL_CONFIG))


def _independent_na_count(frames, mapping) -> int:
    """Per frame and mapped input: is the input's value unusable? From the raw bytes, by the
    J1939-71 rule (1-byte-multiple parameters: raw >= 0xFB.. is reserved/error/NA; 2-bit
    states: >= 2), with cantools doing the bit extraction, and the mapping's combine rules."""
    def unusable(raw: int, length: int) -> bool:
        if length % 8 == 0:
            return raw >= 0xFB << (length - 8)
        return raw >= (1 << length) - 2

    count = 0
    by_key = {}
    for inp in mapping.inputs:
        if inp.message is None or inp.via_bam:
            continue
        by_key.setdefault((inp.pgn, inp.source_address), []).append(inp)
    for f in frames:
        key = (pgn_of(f.can_id), f.can_id & 0xFF)
        for inp in by_key.get(key, ()):
            raws = inp.message.decode(f.data, decode_choices=False, scaling=False,
                                      allow_truncated=True)
            sigs = [inp.message.get_signal_by_name(n) for n in (lay.name for lay in inp.layouts)]
            bad = [unusable(raws[s.name], s.length) for s in sigs]
            if inp.name == "current_gear" and raws[sigs[0].name] == 251:
                bad[0] = False  # park is a value
            if inp.combine in ("single", "sum"):
                count += bad[0]
            elif inp.combine == "mean":
                count += all(bad)
            else:  # first plus mean of the rest
                count += bad[0] or all(bad[1:])
    return count


def test_real_truck_log_replays_with_no_errors_and_every_na_flagged(real_log, real_runtime):
    reader = CanLogReader(real_log)
    frames = list(reader)
    pipe = real_runtime.pipeline()
    res = replay_frames(frames, pipe, PERIOD_S)
    c = pipe.decoder.counters
    assert reader.bad_lines == 0 and res.frames == 19957
    assert c.frames_rejected == 0 and c.bad_dlc == 0 and c.wrong_source == 0
    assert c.error_frames == 0 and c.out_of_range == 0
    # the signals the real truck's config maps are never 'not available' in this drive ...
    assert c.not_available == _independent_na_count(frames, real_runtime.mapping) == 0
    # ... but the vehicle speed of the 0x31 CCVS1 always is: mapped instead, every one flagged
    from driveline_rt.can.mapping import InputMapping, compile_mapping


    inputs = real_runtime.config.config.inputs.model_copy(update={"wheel_speed": InputMapping(
        message="CCVS1", signals=("WheelBasedVehicleSpeed",), unit="km/h", source_address=0x31,
        timeout_s=0.5)})
    mapping = compile_mapping(inputs, real_runtime.db,
                              wheel_radius_m=real_runtime.vehicle.vehicle.wheel_radius_m)
    ccvs = EstimationPipeline(real_runtime.db, mapping, real_runtime.table)
    res2 = replay_frames(frames, ccvs, PERIOD_S)
    expected = _independent_na_count(frames, mapping)
    assert expected == 300 and ccvs.decoder.counters.not_available == expected
    assert not any(r[4] for r in res2.rows), "no estimate without a wheel speed"
    rows = res.rows
    for r in rows:
        if r[4]:
            assert math.isfinite(r[1]) and math.isfinite(r[2])


def test_real_truck_gear_changes_and_the_unlocked_converter_give_invalid_windows(
        real_log, real_runtime):
    pipe = real_runtime.pipeline()
    res = replay_frames(CanLogReader(real_log), pipe, PERIOD_S)
    t = np.array([r[0] for r in res.rows])
    valid = np.array([r[4] for r in res.rows], dtype=bool)
    mode = np.array([r[3] for r in res.rows])
    # converter unlocked the first 1.2 s, shifts at about 4.8-6.0 s and 9.0-10.3 s
    for a, b in ((0.0, 1.2), (4.9, 5.9), (9.1, 10.2)):
        w = (t > a) & (t < b)
        assert w.any() and not valid[w].any(), f"a torque claimed during {a}-{b} s"
        assert np.all(mode[w] >= Mode.DECOUPLED)
    assert valid[(t > 12.0) & (t < 28.0)].mean() > 0.95, "valid in gear 4, converter locked"
    for r in res.rows:
        if r[4]:
            assert math.isfinite(r[1]) and math.isfinite(r[2])


def _real_truck_torques(real_log, real_runtime) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Tick times and the hybrid and static torque claims (NaN where not valid) of the log."""
    frames = list(CanLogReader(real_log))
    est = {}
    for kind in ("hybrid", "static"):
        res = replay_frames(frames, real_runtime.pipeline(kind), PERIOD_S)
        est[kind] = np.array([r[1] if r[4] else np.nan for r in res.rows])
    return np.array([r[0] for r in res.rows]), est


def test_real_truck_first_estimates_after_each_shift_stay_near_the_quasi_static_torque(
        real_log, real_runtime):
    """No truth on the real truck. In the first second the observer claims after each shift,
    the engine pushes (u*i of 1.7-3.3 kN m): no more than a brief -0.2 u*i, no more than twice
    u*i, and on average between 0.4 and 1.1 of u*i (the indicated torque of EEC1 includes about
    13 % friction of the reference torque). The estimate swings between 0 and 2 u*i at 4-5 Hz there:
    the first mode of this truck in gears 3-4 (3.9-5.0 Hz) is at the Nyquist rate of its
    100 ms EBC2 wheel speeds (README, real truck)."""
    t, est = _real_truck_torques(real_log, real_runtime)
    valid = np.isfinite(est["hybrid"])
    for end in (6.0, 10.3):  # the two shifts of the log end at about these times
        after = np.flatnonzero(valid & (t > end - 0.2))
        assert after.size and t[after[0]] < end + 1.5, f"no estimate again after {end} s"
        first = after[t[after] < t[after[0]] + 1.0]
        hybrid, quasi_static = est["hybrid"][first], est["static"][first]
        assert hybrid.min() >= -0.2 * quasi_static.mean(), end
        assert hybrid.max() <= 2.0 * quasi_static.max(), end
        assert 0.4 * quasi_static.mean() <= hybrid.mean() <= 1.1 * quasi_static.mean(), end


def test_real_truck_estimate_in_steady_traction_is_a_push_not_a_pull(real_log, real_runtime):
    """Gear 4, converter locked, the engine pushing 1.5-1.9 kN m at the wheels for 10 s: the
    estimate averages a push of the size u*i less friction and losses, not zero or a pull
    (with the engine losses of the earlier vehicle file it averaged -0.3 kN m)."""
    t, est = _real_truck_torques(real_log, real_runtime)
    w = (t > 11.0) & (t < 21.0)
    assert np.isfinite(est["hybrid"][w]).mean() > 0.95
    hybrid, quasi_static = np.nanmean(est["hybrid"][w]), np.nanmean(est["static"][w])
    assert 0.5 * quasi_static <= hybrid <= 1.0 * quasi_static, (hybrid, quasi_static)

"""Monte Carlo campaign: random trucks and manoeuvres, each simulated, replayed and evaluated.

``driveline-rt campaign`` draws ``n`` scenarios over :data:`RANGES` (the README lists them),
writes each as a scenario TOML into ``DIR/scenarios/`` (re-runnable with ``simulate``), and runs
every case on dask.distributed (:mod:`driveline_rt.analysis.executor`): simulate the truth,
encode the ECUs' frames, replay them through the hybrid, linear and static estimators with the
service config of the case's wheel-speed source, and evaluate each against the truth
(:mod:`driveline_rt.offline.evaluate`). Each case's rows also go to ``DIR/cases/NAME.json``
as it finishes. ``DIR/results.csv`` has a row per case and
estimator; :func:`summarise` makes the figures ``--json`` prints.

Case ``k`` of seed ``S`` is drawn from ``numpy.random.default_rng([S, k])`` alone, so the same
seed gives the same scenarios and figures whatever the order the workers finish in, and case
``k`` does not change when ``n`` does.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from driveline_rt.errors import ConfigError
from driveline_rt.params import KMH_PER_MS, RPM_PER_RAD_S, VehicleParams, default_config_dir

#: The ranges scenarios are drawn from (uniform unless said; documented in the README).
RANGES: dict[str, Any] = {
    "gear": (1, 12),
    "mass_kg": (15_000.0, 49_000.0),
    "backlash_factor": (0.5, 2.0),  # truth backlash / the vehicle file's
    "wheel_radius_scale": (0.98, 1.02),
    "stiffness_scale": (0.8, 1.2),
    # a flywheel variant, the fan's viscous clutch in or out, the ancillaries: drawn last, so
    # that every other draw of a case is as before this key existed
    "engine_inertia_scale": (0.9, 1.1),
    "tyre_slip_share": 0.5,  # share of cases with tyre slip
    "tyre_slip_stiffness_n": (5.0e5, 1.5e6),  # when on
    "torque_bias_pct": (-3.0, 3.0),  # of reference torque
    "torque_scale_pct": (-3.0, 3.0),
    "grade_pct": (-6.0, 6.0),  # the start and the end of each ramp
    "grade_ramps": (0, 2),  # ramps per case, each over 1-4 s
    "engine_speed_rpm": (1000.0, 1600.0),  # at the start, shifts excepted
    "wheel_speed_source": ("HRW", "EBC2"),
    "manoeuvre": ("tipin", "reversals", "dwell", "coast", "shifts", "braking"),
}
SERVICE_CONFIGS = {"HRW": "service.toml", "EBC2": "service_ebc2.toml"}
ESTIMATORS = ("hybrid", "linear", "static")
DEFAULT_DURATION_S = 10.0
VEHICLE = "config/truck_4x2.toml"  # resolved from the repository root (or the wheel's data/)
SETTLE_S = 2.0  # steady pull first: evaluate skips the first 2 s of every run

RESULT_COLUMNS = (
    "case", "scenario", "manoeuvre", "gear", "wheel_speed_source", "mass_kg", "backlash_factor",
    "wheel_radius_scale", "stiffness_scale", "engine_inertia_scale", "tyre_slip_stiffness_n",
    "torque_bias_pct", "torque_scale_pct", "braking", "estimator", "torque_rms_pct_of_peak",
    "coverage", "valid_fraction", "backlash_window_max_abs_err_nm", "slope_rms_pct_grade",
    "torque_peak_nm", "error")


# ---------------------------------------------------------------- drawing the scenarios
@dataclass(frozen=True)
class _Drive:
    """What a manoeuvre needs to pick plausible torques: the nominal truck, its load, the
    speed and the road (grade as a function of time)."""

    params: VehicleParams
    mass_kg: float
    speed_m_s: float
    grade: Callable[[float], float]

    def road_torque_nm(self, gear: int, t: float) -> float:
        """Engine torque that holds the speed in ``gear`` on the grade at ``t`` (rigid chain)."""
        p = self.params
        v = self.speed_m_s
        vp = p.vehicle
        delta = math.atan(self.grade(t) / 100.0)
        force = (0.5 * vp.air_density_kg_m3 * vp.drag_area_m2 * v * v
                 + self.mass_kg * vp.gravity_m_s2 * (vp.rolling_resistance * math.cos(delta)
                                                     * (1.0 + vp.rolling_speed_coeff_s_m * v)
                                                     + math.sin(delta)))
        n = p.total_ratio(gear)
        i_d = p.transmission.final_drive_ratio
        b = p.losses_nm_s_rad
        ww = v / vp.wheel_radius_m
        losses = (b.engine * n * n + b.transmission * i_d * i_d + b.final_drive) * ww
        return (force * vp.wheel_radius_m + losses) / n

    def zero_shaft_torque_nm(self, gear: int, t: float) -> float:
        """Engine torque that leaves the half shafts unloaded while the truck rolls freely on
        the road at ``t``: the losses upstream of them and the engine side's inertia."""
        p = self.params
        vp = p.vehicle
        j = p.inertias_kg_m2
        n = p.total_ratio(gear)
        i_d = p.transmission.final_drive_ratio
        b = p.losses_nm_s_rad
        r = vp.wheel_radius_m
        ww = self.speed_m_s / r
        road = self.road_torque_nm(gear, t) * n - (b.engine * n * n + b.transmission * i_d * i_d
                                                   + b.final_drive) * ww
        dww = -(road + b.final_drive * ww) / (j.wheels + j.tyres + self.mass_kg * r * r)
        j3, j4 = p.transmission_inertias(gear)
        j_up = ((j.engine + j.clutch + j3) * n * n
                + (j4 + j.propeller_shaft + j.final_drive) * i_d * i_d)
        return ((b.engine * n * n + b.transmission * i_d * i_d) * ww + j_up * dww) / n

    def accel_torque_nm(self, gear: int, accel_m_s2: float) -> float:
        """Extra engine torque for ``accel_m_s2`` (the vehicle's mass only)."""
        r = self.params.vehicle.wheel_radius_m
        return accel_m_s2 * self.mass_kg * r / self.params.total_ratio(gear)

    def clip(self, torque_nm: float) -> float:
        e = self.params.engine
        return min(max(torque_nm, 0.9 * e.min_torque_nm), 0.95 * e.max_torque_nm)

    def level(self, gear: int, t: float, accel_m_s2: float) -> float:
        """The engine torque for ``accel_m_s2`` in ``gear`` on the road at ``t``, clipped."""
        return self.clip(self.road_torque_nm(gear, t) + self.accel_torque_nm(gear, accel_m_s2))

    def free_decel_m_s2(self) -> float:
        """The largest |acceleration| of the truck rolling with no shaft torque on this road."""
        vp = self.params.vehicle
        worst = max(abs(self.grade(t)) for t in np.linspace(0.0, 60.0, 121))
        return vp.gravity_m_s2 * (worst / 100.0 + vp.rolling_resistance)


class _Timeline:
    """A piecewise-linear torque table built phase by phase: hold, then ramp to a new level."""

    def __init__(self, t0: float, level: float):
        self.points: list[tuple[float, float]] = [(0.0, level), (t0, level)]

    @property
    def t(self) -> float:
        return self.points[-1][0]

    def to(self, level: float, ramp_s: float, hold_s: float) -> None:
        t = self.t + ramp_s
        self.points += [(t, level), (t + hold_s, level)]


def _u(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(*lo_hi))


# Accelerations are bounded so that no phase changes the speed by more than 30 %: a low gear
# neither overspeeds the engine on a tip-in nor stops the truck on a back-out.
def _pull_accel(rng: np.random.Generator, d: _Drive, hold_s: float) -> float:
    """A tip-in's acceleration: up to 0.6 m/s²."""
    return float(rng.uniform(0.3, 1.0)) * min(0.6, 0.3 * d.speed_m_s / hold_s)


def _brake_accel(rng: np.random.Generator, d: _Drive, hold_s: float) -> float:
    """A back-out's deceleration (negative): up to 1.2 m/s², engine braking at most."""
    return -float(rng.uniform(0.3, 1.0)) * min(1.2, 0.3 * d.speed_m_s / hold_s)


def _pull(rng, d: _Drive, gear: int, tl: _Timeline, hold_s: float, ramp=(0.2, 0.5)) -> None:
    ramp_s = _u(rng, ramp)
    tl.to(d.level(gear, tl.t + ramp_s, _pull_accel(rng, d, hold_s)), ramp_s, hold_s)


def _back_out(rng, d: _Drive, gear: int, tl: _Timeline, hold_s: float, ramp=(0.2, 0.4)) -> None:
    ramp_s = _u(rng, ramp)
    tl.to(d.level(gear, tl.t + ramp_s, _brake_accel(rng, d, hold_s)), ramp_s, hold_s)


def _tipin(rng, d: _Drive, gear: int, tl: _Timeline) -> None:
    _back_out(rng, d, gear, tl, _u(rng, (1.0, 2.0)))
    _pull(rng, d, gear, tl, _u(rng, (1.5, 2.5)))
    _back_out(rng, d, gear, tl, _u(rng, (1.0, 2.0)))


def _reversals(rng, d: _Drive, gear: int, tl: _Timeline) -> None:
    for k in range(int(rng.integers(3, 7))):
        half = _u(rng, (0.5, 1.2))
        if k % 2 == 0:
            _back_out(rng, d, gear, tl, half, ramp=(0.15, 0.3))
        else:
            _pull(rng, d, gear, tl, half, ramp=(0.15, 0.3))


def _dwell(rng, d: _Drive, gear: int, tl: _Timeline) -> None:
    p = d.params
    near_zero = d.zero_shaft_torque_nm(gear, tl.t) + _u(rng, (-0.01, 0.01)) * (
        p.engine.reference_torque_nm)
    tl.to(near_zero, _u(rng, (0.3, 0.8)), _u(rng, (2.0, 3.0)))
    _pull(rng, d, gear, tl, _u(rng, (1.5, 2.5)))


def _coast(rng, d: _Drive, gear: int, tl: _Timeline, gears: list) -> None:
    if rng.uniform() < 0.4:  # coast in neutral, then the gear back in
        t_out = tl.t + _u(rng, (0.3, 0.8))
        t_in = t_out + _u(rng, (2.0, 3.0))
        gears += [(round(t_out, 3), 0), (round(t_in, 3), gear)]
        tl.to(0.0, 0.3, t_in - tl.t - 0.3 + d.params.transmission.shift_time_s)
    else:  # coast with the gear in: no fuel, then engine braking
        tl.to(0.0, _u(rng, (0.2, 0.4)), _u(rng, (2.0, 3.0)))
        _back_out(rng, d, gear, tl, _u(rng, (1.0, 2.0)))
    _pull(rng, d, gear, tl, _u(rng, (1.5, 2.5)))


def _shift_plan(rng: np.random.Generator, n_gears: int) -> tuple[int, int, int]:
    """(first gear, shifts, direction ±1) so that every gear of the sequence exists."""
    n = int(rng.integers(1, 4))
    up = rng.uniform() < 0.5
    if not up:
        n = min(n, 2)  # a downshift raises the engine speed by a ratio step each
    lo, hi = (1, n_gears - n) if up else (1 + n, n_gears)
    first = int(rng.integers(lo, hi + 1))
    return first, n, (1 if up else -1)


def _shifts(rng, d: _Drive, gear: int, tl: _Timeline, gears: list, n: int, step: int) -> None:
    g = gear
    for _ in range(n):
        t = tl.t + _u(rng, (0.3, 0.6))
        g += step
        gears.append((round(t, 3), g))
        dur = d.params.transmission.shift_time_s
        lvl = d.road_torque_nm(g, t) + (d.accel_torque_nm(g, 0.2) if step > 0 else 0.0)
        tl.to(d.clip(lvl), t - tl.t, dur + _u(rng, (1.2, 1.8)))


def _braking(rng, d: _Drive, gear: int, tl: _Timeline, brake: list) -> None:
    light = d.clip(max(0.0, d.level(gear, tl.t, 0.0)) * _u(rng, (-0.3, 0.3)))
    tl.to(light, _u(rng, (0.2, 0.4)), 0.2)
    hold = _u(rng, (1.5, 2.5))
    decel = _u(rng, (0.3, 1.0)) * min(2.5, 0.4 * d.speed_m_s / hold)
    torque = decel * d.mass_kg * d.params.vehicle.wheel_radius_m
    t0 = tl.t
    ramp = _u(rng, (0.3, 0.6))
    brake += [(round(t0, 3), 0.0), (round(t0 + ramp, 3), round(torque, 1)),
              (round(t0 + ramp + hold, 3), round(torque, 1)),
              (round(t0 + 2 * ramp + hold, 3), 0.0)]
    tl.to(tl.points[-1][1], 0.0, 2 * ramp + hold)
    _pull(rng, d, gear, tl, _u(rng, (1.0, 2.0)))


def _grade_profile(rng: np.random.Generator, duration_s: float) -> list[tuple[float, float]]:
    g = _u(rng, RANGES["grade_pct"])
    points = [(0.0, round(g, 2))]
    n = int(rng.integers(RANGES["grade_ramps"][0], RANGES["grade_ramps"][1] + 1))
    starts = np.sort(rng.uniform(1.0, max(duration_s - 1.0, 1.5), size=n))
    t_free = 0.0
    for t0 in starts:
        t0 = max(float(t0), t_free)
        t1 = t0 + _u(rng, (1.0, 4.0))
        g = _u(rng, RANGES["grade_pct"])
        points += [(round(t0, 3), points[-1][1]), (round(t1, 3), round(g, 2))]
        t_free = t1
    return points


def _piecewise(points: Sequence[tuple[float, float]]) -> Callable[[float], float]:
    ts = [p[0] for p in points]
    ys = [p[1] for p in points]
    return lambda t: float(np.interp(t, ts, ys))


def draw_scenario(seed: int, index: int, nominal: VehicleParams,
                  duration_s: float = DEFAULT_DURATION_S) -> dict[str, Any]:
    """Scenario ``index`` of campaign ``seed`` as a scenario-file dict (see the module doc)."""
    rng = np.random.default_rng([seed, index])
    kind = str(rng.choice(RANGES["manoeuvre"]))
    n_gears = nominal.n_gears
    grade = _grade_profile(rng, duration_s)
    mass = round(_u(rng, RANGES["mass_kg"]), 0)
    r = nominal.vehicle.wheel_radius_m

    def speed(gear: int, rpm: float) -> float:
        return rpm / RPM_PER_RAD_S * r / nominal.total_ratio(gear)

    if kind == "shifts":
        gear, n_shifts, step = _shift_plan(rng, n_gears)
        rpm = float(rng.uniform(1500.0, 1750.0) if step > 0 else rng.uniform(900.0, 1050.0))
    else:
        n_shifts, step = 0, 0
        rpm = _u(rng, RANGES["engine_speed_rpm"])
        lowest = RANGES["gear"][0]
        if kind in ("dwell", "coast", "braking"):
            # rolling 3 s without torque must not stop the truck or run away with it: a steep
            # road needs a gear fast enough that the speed changes by less than 30 %
            a_free = _Drive(nominal, mass, 0.0, _piecewise(grade)).free_decel_m_s2()
            fast = [g for g in range(1, n_gears + 1) if 0.3 * speed(g, rpm) >= 3.0 * a_free]
            lowest = fast[0] if fast else n_gears
        gear = int(rng.integers(lowest, min(RANGES["gear"][1], n_gears) + 1))
    drive = _Drive(nominal, mass, speed(gear, rpm), _piecewise(grade))
    first = drive.level(gear, 0.0, 0.05)
    tl = _Timeline(SETTLE_S + _u(rng, (0.3, 1.0)), first)
    gears: list[tuple[float, int]] = [(0.0, gear)]
    brake: list[tuple[float, float]] = [(0.0, 0.0)]
    if kind == "tipin":
        _tipin(rng, drive, gear, tl)
    elif kind == "reversals":
        _reversals(rng, drive, gear, tl)
    elif kind == "dwell":
        _dwell(rng, drive, gear, tl)
    elif kind == "coast":
        _coast(rng, drive, gear, tl, gears)
    elif kind == "shifts":
        _shifts(rng, drive, gear, tl, gears, n_shifts, step)
    else:
        _braking(rng, drive, gear, tl, brake)
    slip_on = rng.uniform() < RANGES["tyre_slip_share"]
    slip = round(_u(rng, RANGES["tyre_slip_stiffness_n"]), -3) if slip_on else 0.0
    backlash = nominal.backlash.half_rad * _u(rng, RANGES["backlash_factor"])
    source = str(rng.choice(RANGES["wheel_speed_source"]))
    doc = {
        "description": f"{kind}: campaign seed {seed} case {index}, gear {gear}, "
                       f"{mass / 1000:.0f} t, {source}",
        "vehicle": VEHICLE,
        "duration_s": float(duration_s),
        "seed": int(rng.integers(0, 2**31 - 1)),
        "mass_kg": mass,
        "backlash_half_rad": round(backlash, 5),
        "wheel_radius_scale": round(_u(rng, RANGES["wheel_radius_scale"]), 5),
        "stiffness_scale": round(_u(rng, RANGES["stiffness_scale"]), 4),
        "tyre_slip_stiffness_n": slip,
        "initial_speed_kmh": round(drive.speed_m_s * KMH_PER_MS, 3),
        "gears": [[t, g] for t, g in gears],
        "engine_torque_nm": [[round(t, 3), round(y, 1)] for t, y in tl.points],
        "grade_pct": [list(p) for p in grade],
        "brake_torque_nm": [list(p) for p in brake],
        "sensors": {"torque_bias_pct": round(_u(rng, RANGES["torque_bias_pct"]), 3),
                    "torque_scale_pct": round(_u(rng, RANGES["torque_scale_pct"]), 3),
                    "wheel_speed_source": source},
    }
    doc["engine_inertia_scale"] = round(_u(rng, RANGES["engine_inertia_scale"]), 4)
    return doc


def write_scenarios(out_dir: Path, n: int, seed: int, nominal: VehicleParams,
                    duration_s: float = DEFAULT_DURATION_S) -> list[Path]:
    """Draw ``n`` scenarios and write them as ``out_dir/scenarios/case_KKKK.toml``."""
    import tomli_w

    d = out_dir / "scenarios"
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(n):
        p = d / f"case_{k:04d}.toml"
        p.write_text(tomli_w.dumps(draw_scenario(seed, k, nominal, duration_s)),
                     encoding="utf-8")
        paths.append(p)
    return paths


# ---------------------------------------------------------------- running one case
@functools.lru_cache(maxsize=4)
def _runtime(config_name: str):
    """The service's runtime for one wheel-speed source, loaded once per worker process."""
    from driveline_rt.onboard.pipeline import load_runtime
    from driveline_rt.service_config import load_service_config

    cfg = load_service_config(default_config_dir() / config_name)
    return cfg.config.loop.period_s, load_runtime(cfg)


def _truth_columns(trace) -> dict[str, np.ndarray]:
    return {"t_s": np.asarray(trace.t_s), "shaft_torque_nm": trace.shaft_torque_nm,
            "road_slope_rad": trace.road_slope_rad,
            "in_backlash": trace.in_backlash.astype(float), "gear": trace.gear.astype(float),
            "driveline_engaged": trace.driveline_engaged.astype(float)}


def _estimate_columns(rows: list[tuple]) -> dict[str, np.ndarray]:
    # as replay --out writes them: time to 0.1 ms, so figures match the CSV path exactly
    cols = list(zip(*rows, strict=True)) if rows else [()] * 5
    return {"t_s": np.round(np.asarray(cols[0], dtype=float), 4),
            "shaft_torque_nm": np.asarray(cols[1], dtype=float),
            "road_slope_rad": np.asarray(cols[2], dtype=float),
            "mode": np.asarray(cols[3], dtype=float),
            "valid": np.asarray(cols[4], dtype=float)}


def _case_facts(path: Path) -> dict[str, Any]:
    from driveline_rt.offline.plant.scenario import load_scenario

    ls = load_scenario(path)
    s = ls.scenario
    nominal = ls.nominal or ls.params
    return {
        "case": path.stem, "scenario": str(path), "manoeuvre": s.description.split(":", 1)[0],
        "gear": s.gears[0][1], "wheel_speed_source": s.sensors.wheel_speed_source,
        "mass_kg": ls.params.vehicle.mass_kg,
        "backlash_factor": ls.params.backlash.half_rad / nominal.backlash.half_rad,
        "wheel_radius_scale": s.wheel_radius_scale, "stiffness_scale": s.stiffness_scale,
        "engine_inertia_scale": s.engine_inertia_scale,
        "tyre_slip_stiffness_n": s.tyre_slip_stiffness_n,
        "torque_bias_pct": s.sensors.torque_bias_pct,
        "torque_scale_pct": s.sensors.torque_scale_pct,
        "braking": int(max(b for _, b in s.brake_torque_nm) > 0.0),
    }


#: The ``evaluate`` figures a result row carries
FIGURE_KEYS = ("torque_rms_pct_of_peak", "coverage", "valid_fraction",
               "backlash_window_max_abs_err_nm", "slope_rms_pct_grade", "torque_peak_nm")


def simulated_case(path: Path):
    """One scenario simulated: its truth columns, its frames on the log's time base, and the
    loop period and runtime of the service config of its wheel-speed source."""
    from driveline_rt.offline.simulate import LOG_EPOCH_S, simulate_scenario

    sc, trace, frames = simulate_scenario(path)
    log = [f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames]
    period_s, rt = _runtime(SERVICE_CONFIGS[sc.scenario.sensors.wheel_speed_source])
    return _truth_columns(trace), log, period_s, rt


def case_figures(rows: list[tuple], truth: dict[str, np.ndarray]) -> dict[str, Any]:
    """The ``FIGURE_KEYS`` of one replay's rows against the truth."""
    from driveline_rt.offline.evaluate import evaluate

    fig = evaluate(_estimate_columns(rows), truth)
    return {k: fig[k] for k in FIGURE_KEYS}


def _evaluate_case(path: Path) -> list[dict[str, Any]]:
    from driveline_rt.offline.replay import replay_frames

    facts = _case_facts(path)
    truth, log, period_s, rt = simulated_case(path)
    rows = []
    for kind in ESTIMATORS:
        row = dict(facts, estimator=kind, error="")
        try:
            res = replay_frames(log, rt.pipeline(kind), period_s)
            row.update(case_figures(res.rows, truth))
        except Exception as exc:  # one estimator failing is its row, not the case
            row["error"] = f"{type(exc).__name__}: {exc}"
        rows.append(row)
    return rows


def run_case(path: str) -> dict[str, Any]:
    """Simulate, replay (every estimator) and evaluate one scenario file; its rows also go to
    ``DIR/cases/NAME.json`` beside ``DIR/scenarios/``, with the scenario's SHA-256. Runs on a
    dask worker: a path in, a small dict out."""
    p = Path(path)
    digest = hashlib.sha256(p.read_bytes()).hexdigest()
    rows = _evaluate_case(p)
    out = p.parent.parent / "cases" / f"{p.stem}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"scenario_sha256": digest, "rows": rows}, default=_json_value),
                   encoding="utf-8")
    tmp.replace(out)  # a reader never sees half a file
    return {"rows": rows}


def _json_value(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _error_rows(path: str, exc: BaseException) -> dict[str, Any]:
    try:
        facts = _case_facts(Path(path))
    except Exception:  # the scenario itself is what failed
        facts = {"case": Path(path).stem, "scenario": path}
    msg = f"{type(exc).__name__}: {exc}".replace("\n", " ")
    return {"rows": [dict(facts, estimator=kind, error=msg) for kind in ESTIMATORS]}


# ---------------------------------------------------------------- the figures
def _finite(values: Sequence[Any]) -> np.ndarray:
    a = np.array([v for v in values if v is not None and v != ""], dtype=float)
    return a[np.isfinite(a)]


def _pct(values: Sequence[Any], q: float) -> float | None:
    a = _finite(values)
    return round(float(np.percentile(a, q)), 4) if len(a) else None


def summarise(rows: Sequence[dict[str, Any]], n_worst: int = 5) -> dict[str, Any]:
    """The campaign's figures (exact keys of ``--json``) from the rows of every case."""
    by: dict[str, dict[str, dict]] = {k: {} for k in ESTIMATORS}
    cases: dict[str, str] = {}
    failed = set()
    for r in rows:
        cases[r["case"]] = r.get("scenario", "")
        if r.get("error"):
            failed.add(r["case"])
        by[r["estimator"]][r["case"]] = r
    hyb, lin, sta = by["hybrid"], by["linear"], by["static"]

    def col(table: dict[str, dict], key: str, only=None) -> list:
        return [r.get(key) for c, r in table.items()
                if not r.get("error") and (only is None or only(r))]

    ratios = []
    for c, h in hyb.items():
        li = lin.get(c)
        if h.get("error") or li is None or li.get("error"):
            continue
        a, b = h.get("backlash_window_max_abs_err_nm"), li.get("backlash_window_max_abs_err_nm")
        if a is not None and b is not None and math.isfinite(a) and math.isfinite(b) and b > 0:
            ratios.append(a / b)
    ranked = sorted(((r["torque_rms_pct_of_peak"], c) for c, r in hyb.items()
                     if not r.get("error") and r.get("torque_rms_pct_of_peak") is not None
                     and math.isfinite(r["torque_rms_pct_of_peak"])), reverse=True)
    rms = col(hyb, "torque_rms_pct_of_peak")
    return {
        "n": len(cases),
        "failed": len(failed),
        "hybrid_rms_pct_p50": _pct(rms, 50),
        "hybrid_rms_pct_p90": _pct(rms, 90),
        "hybrid_rms_pct_p95": _pct(rms, 95),
        "hybrid_rms_pct_max": _pct(rms, 100),
        "linear_rms_pct_p50": _pct(col(lin, "torque_rms_pct_of_peak"), 50),
        "linear_rms_pct_p95": _pct(col(lin, "torque_rms_pct_of_peak"), 95),
        "static_rms_pct_p50": _pct(col(sta, "torque_rms_pct_of_peak"), 50),
        "backlash_ratio_p90": _pct(ratios, 90),
        "coverage_p05": _pct(col(hyb, "coverage"), 5),
        "slope_rms_pct_grade_p95": _pct(col(hyb, "slope_rms_pct_grade",
                                            only=lambda r: not int(r.get("braking", 0))), 95),
        "worst_cases": [cases[c] for _, c in ranked[:n_worst]],
    }


def write_results(rows: Sequence[dict[str, Any]], path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=RESULT_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v)
                        for k, v in r.items()})


def run_campaign(n: int, seed: int, out_dir: Path, *, scheduler: str | None = None,
                 workers: int | None = None, duration_s: float = DEFAULT_DURATION_S,
                 on_done: Callable[[int, dict], None] | None = None) -> dict[str, Any]:
    """Draw, write and run ``n`` cases on dask; write ``results.csv``; return the summary."""
    from driveline_rt.analysis.executor import open_client, run_tasks
    from driveline_rt.offline.plant.scenario import repo_root
    from driveline_rt.params import load_vehicle

    if n < 1:
        raise ConfigError(f"--n: {n}: must be at least 1")
    if not (math.isfinite(duration_s) and duration_s >= 4.0):
        raise ConfigError(f"--duration: {duration_s}: must be at least 4 s")
    nominal = load_vehicle(repo_root() / VEHICLE)
    paths = write_scenarios(out_dir, n, seed, nominal, duration_s)
    items = [str(p.resolve()) for p in paths]
    with open_client(scheduler, workers) as client:
        done = run_tasks(client, run_case, items, on_done=on_done, error_row=_error_rows)
    rows = [r for case in done for r in case["rows"]]
    write_results(rows, out_dir / "results.csv")
    return summarise(rows)

"""Robustness benchmark: the cases of issue 10's table, where the truth is not the vehicle file.

Each case is a scenario (written to a temporary directory, so it can be re-run with
``driveline-rt simulate``); the truth keys ``wheel_radius_scale``, ``stiffness_scale`` and
``tyre_slip_stiffness_n`` make the truck itself differ. Where the keys cannot say it, a case adds
a speed-ratio error of the wheel-speed sensor (``ratio_error``: the ABS ECU converts with a
rolling radius that much larger than the vehicle file's, as when a tyre size is configured
wrong or a tyre is worn). Every case is simulated by the 8-mass truth, replayed through the
service pipeline with hybrid and linear, and evaluated; prints one row per case:

- torque RMS % of peak over valid ticks (hybrid, linear);
- the backlash-window max error of hybrid / linear;
- coverage: the share of the truth's engaged-and-in-contact ticks, from 0.3 s after each
  engagement on, on which the hybrid observer published a valid torque;
- the learned backlash half-size and speed-ratio error at the end of the run.

    python benchmarks/robustness.py            # every case, HRW
    python benchmarks/robustness.py --case gear8_radius_plus0p5
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from driveline_rt.can.dbc import load_database  # noqa: E402
from driveline_rt.can.logs import CanLogReader  # noqa: E402
from driveline_rt.offline.evaluate import evaluate  # noqa: E402
from driveline_rt.offline.plant.ecu import EcuFrameEncoder  # noqa: E402
from driveline_rt.offline.plant.scenario import load_scenario  # noqa: E402
from driveline_rt.offline.plant.sensors import measure  # noqa: E402
from driveline_rt.offline.replay import EST_HEADER, replay_frames  # noqa: E402
from driveline_rt.offline.simulate import LOG_EPOCH_S  # noqa: E402
from driveline_rt.onboard.pipeline import load_runtime  # noqa: E402
from driveline_rt.service_config import load_service_config  # noqa: E402

REAL_TRUCK_LOG = ROOT.parent / "shared" / "data" / "real-truck" / "normal-drive.log"
REAL_TRUCK_SERVICE = ROOT / "config" / "service_real_truck.toml"
SERVICE = {"HRW": ROOT / "config" / "service.toml", "EBC2": ROOT / "config" / "service_ebc2.toml"}


@dataclass(frozen=True)
class Case:
    name: str
    scenario: str  # TOML text
    ratio_error: float = 0.0


def _scn(desc: str, gears: str, torque: str, *, duration: float, speed: float,
         extra: str = "", grade: str = "[[0.0, 0.0]]", seed: int = 3) -> str:
    return (f'description = "{desc}"\nvehicle = "{ROOT / "config" / "truck_4x2.toml"}"\n'
            f"duration_s = {duration}\nseed = {seed}\ninitial_speed_kmh = {speed}\n{extra}"
            f"gears = {gears}\nengine_torque_nm = {torque}\ngrade_pct = {grade}\n")


_SLOW_ROLL = ("[[0.0, 250.0], [3.0, 250.0], [3.3, 25.0], [6.0, 25.0], [6.3, 1400.0], "
              "[9.0, 1400.0], [9.2, -120.0], [12.0, -120.0], [12.3, 900.0]]")
_REVERSALS = ("[[0.0, 500.0], [3.0, 500.0], [3.2, -150.0], [4.5, -150.0], [4.7, 900.0], "
              "[6.0, 900.0], [6.2, -150.0], [7.5, -150.0], [7.7, 900.0], [9.0, 900.0], "
              "[9.2, -150.0], [10.5, -150.0], [10.7, 900.0], [12.0, 900.0], [12.2, -150.0], "
              "[13.5, -150.0], [13.7, 700.0]]")
_TIPIN8 = ("[[0.0, 400.0], [4.0, 400.0], [4.3, 1800.0], [8.0, 1800.0], [8.2, -150.0], "
           "[13.0, -150.0], [13.3, 1200.0]]")
_TIPIN1 = ("[[0.0, 300.0], [4.0, 300.0], [4.3, 1200.0], [8.0, 1200.0], [8.2, -100.0], "
           "[11.0, -100.0], [11.3, 800.0]]")

CASES = (
    Case("gear2_25t_bl0.05_slow_roll", _scn(
        "gear 2, 25 t, truth backlash 0.05 rad, slow roll near zero torque, tip-in/back-out",
        "[[0.0, 2]]", _SLOW_ROLL, duration=16.0, speed=7.0,
        extra="mass_kg = 25000.0\nbacklash_half_rad = 0.05\n")),
    Case("gear2_file_slow_roll", _scn(
        "gear 2, the file's mass and backlash, slow roll near zero torque", "[[0.0, 2]]",
        _SLOW_ROLL, duration=16.0, speed=7.0)),
    Case("gear3_bl0.01_reversals", _scn(
        "gear 3, truth backlash 0.01 rad, six torque reversals", "[[0.0, 3]]", _REVERSALS,
        duration=16.0, speed=12.0, extra="backlash_half_rad = 0.01\n")),
    Case("gear8_ratio+0.5%", _scn("gear 8 tip-in, wheel-speed ratio +0.5 %", "[[0.0, 8]]",
                                  _TIPIN8, duration=20.0, speed=33.0), ratio_error=0.005),
    Case("gear8_ratio+1.9%", _scn("gear 8 tip-in, wheel-speed ratio +1.9 %", "[[0.0, 8]]",
                                  _TIPIN8, duration=20.0, speed=33.0), ratio_error=0.019),
    Case("gear8_radius_scale1.005", _scn(
        "gear 8 tip-in, truth rolling radius +0.5 % (scenario key)", "[[0.0, 8]]", _TIPIN8,
        duration=20.0, speed=33.0, extra="wheel_radius_scale = 1.005\n")),
    Case("gear8_stiffness0.8_slip", _scn(
        "gear 8 tip-in, truth stiffness x0.8, tyre slip on", "[[0.0, 8]]", _TIPIN8,
        duration=20.0, speed=33.0,
        extra="stiffness_scale = 0.8\ntyre_slip_stiffness_n = 400000.0\n")),
    Case("gear8_bl0.07", _scn("gear 8 tip-in, truth backlash 0.07 rad", "[[0.0, 8]]", _TIPIN8,
                              duration=20.0, speed=33.0, extra="backlash_half_rad = 0.07\n")),
    Case("gear1_bl0.07", _scn("gear 1 tip-in, truth backlash 0.07 rad", "[[0.0, 1]]", _TIPIN1,
                              duration=16.0, speed=4.0, extra="backlash_half_rad = 0.07\n")),
    Case("upshift_1_to_6", (ROOT / "config" / "scenarios" / "upshift_1_to_6.toml").read_text()
         .replace('vehicle = "config/truck_4x2.toml"',
                  f'vehicle = "{ROOT / "config" / "truck_4x2.toml"}"')),
    Case("grade_profile_gear8", (ROOT / "config" / "scenarios" / "grade_profile.toml").read_text()
         .replace('vehicle = "config/truck_4x2.toml"',
                  f'vehicle = "{ROOT / "config" / "truck_4x2.toml"}"')),
)


def run_case(case: Case, source: str = "HRW", workdir: Path | None = None) -> dict:
    workdir = workdir or Path(tempfile.mkdtemp(prefix="robustness-"))
    path = workdir / f"{case.name}.toml"
    sc_text = case.scenario + (f'\n[sensors]\nwheel_speed_source = "{source}"\n'
                               if "[sensors]" not in case.scenario else "")
    if "[sensors]" in case.scenario:
        sc_text = sc_text.replace('wheel_speed_source = "HRW"', f'wheel_speed_source = "{source}"')
    path.write_text(sc_text, encoding="utf-8")
    sc = load_scenario(path)
    trace = sc.simulate()
    truth = {"t_s": trace.t_s, "shaft_torque_nm": trace.shaft_torque_nm,
             "road_slope_rad": trace.road_slope_rad, "in_backlash": trace.in_backlash,
             "gear": trace.gear.astype(float), "driveline_engaged": trace.driveline_engaged}
    nominal = sc.nominal or sc.params
    events = measure(trace, sc.params, sc.scenario.sensors, seed=sc.scenario.seed,
                     duration_s=sc.scenario.duration_s,
                     abs_wheel_radius_m=nominal.vehicle.wheel_radius_m * (1.0 + case.ratio_error))
    encoder = EcuFrameEncoder(load_database())
    frames = [f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in encoder.encode_all(events)]
    cfg = load_service_config(SERVICE[source])
    rt = load_runtime(cfg)
    out = {"case": case.name}
    for kind in ("hybrid", "linear"):
        res = replay_frames(frames, rt.pipeline(kind), cfg.config.loop.period_s)
        cols = list(zip(*res.rows, strict=True))
        est = {h: np.asarray(c, dtype=float) for h, c in zip(EST_HEADER, cols, strict=True)}
        f = evaluate(est, truth)
        out[kind] = f
        out[f"{kind}_coverage"] = f["coverage"]  # offline/evaluate.py
        if kind == "hybrid":
            for k in ("backlash_half_rad_est", "ratio_error_est"):
                out[k] = float(est[k][-1]) if k in est else math.nan
    h, lin = out["hybrid"], out["linear"]
    out["window_ratio"] = (h["backlash_window_max_abs_err_nm"]
                           / lin["backlash_window_max_abs_err_nm"])
    return out


def real_truck(log_path: Path = REAL_TRUCK_LOG, window_s: float = 1.0,
               steady_torque_share: float = 0.02) -> dict:
    """The recorded truck (no truth): over the valid ticks (the service publishes only with the
    converter locked), the band the slope estimate spans (max − min, % grade) and the largest
    standard deviation of the torque estimate over ``window_s`` windows in which the engine
    torque is steady (its standard deviation below ``steady_torque_share`` of the reference).

    Beside it, for the same windows, the standard deviation of the shaft torque that the
    engine's own balance implies, i (u − b ω_e − J ω̇_e) with the vehicle file's engine-side
    inertia J and loss b: no stiffness and no wheel speed in it. The truck's engine speed rings
    at about 4 Hz at a steady engine torque, so this is what the shaft torque swings by if the
    file's inertia is right, whatever an observer makes of it."""
    cfg = load_service_config(REAL_TRUCK_SERVICE)
    rt = load_runtime(cfg)
    pipe = rt.pipeline()
    ticks: list[tuple[float, ...]] = []
    inp = pipe.inputs

    def on_tick(t_s: float, out) -> None:
        ticks.append((t_s, out.shaft_torque_nm, out.road_slope_rad, out.valid,
                      inp.engine_torque_nm, getattr(out, "ratio_error_est", math.nan),
                      inp.engine_speed_rad_s, inp.gear))

    replay_frames(CanLogReader(log_path), pipe, cfg.config.loop.period_s, keep_rows=False,
                  on_tick=on_tick)
    t, torque, slope, valid, u, eps, w_e, gear = (np.asarray(c, dtype=float)
                                                  for c in zip(*ticks, strict=True))
    ok = valid.astype(bool)
    grade = 100.0 * np.tan(slope[ok])
    ref = float(np.nanmax(np.abs(u)))  # a scale for "steady"; the reference torque is ~1.1 kN m
    implied = _engine_side_torque(rt.table, t, u, w_e, gear)
    stds, implied_stds = [], []
    for a in np.arange(t[0], t[-1] - window_s, window_s / 2):
        m = ok & (t >= a) & (t < a + window_s)
        if m.sum() >= 0.9 * window_s / cfg.config.loop.period_s and \
                np.std(u[m]) < steady_torque_share * ref:
            stds.append(float(np.std(torque[m])))
            implied_stds.append(float(np.nanstd(implied[m])))
    return {"valid_share": float(ok.mean()), "slope_band_pct_grade": float(np.ptp(grade)),
            "slope_min_pct_grade": float(grade.min()), "slope_max_pct_grade": float(grade.max()),
            "steady_windows": len(stds),
            "steady_torque_std_max_nm": max(stds) if stds else math.nan,
            "steady_engine_side_std_max_nm": max(implied_stds) if implied_stds else math.nan,
            "ratio_error_est_end": float(eps[-1])}


def _engine_side_torque(table, t: np.ndarray, u: np.ndarray, w_e: np.ndarray,
                        gear: np.ndarray) -> np.ndarray:
    """i (u − b ω_e − J ω̇_e) per tick, from the engine's held samples: ω̇_e over each new
    sample's spacing (EEC1 comes every 20 ms, so every other tick holds the last one)."""
    new = np.flatnonzero(np.diff(w_e, prepend=np.nan) != 0.0)
    dw = np.full_like(w_e, np.nan)
    dw[new[1:]] = np.diff(w_e[new]) / np.diff(t[new])
    dw = np.interp(t, t[new[1:]], dw[new[1:]])
    out = np.full_like(u, np.nan)
    for g in np.unique(gear[gear > 0]).astype(int):
        p = table.gear(g).two_mass
        m = gear == g
        out[m] = p.i_total * (u[m] - p.b_total * w_e[m] - p.j_engine_side * dw[m])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", action="append", help="case name (repeatable; default all)")
    ap.add_argument("--source", choices=tuple(SERVICE), default="HRW")
    ap.add_argument("--real-truck", action="store_true",
                    help=f"only the recorded truck ({REAL_TRUCK_LOG})")
    args = ap.parse_args(argv)
    if args.real_truck:
        for k, v in real_truck().items():
            print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
        return 0
    cases = [c for c in CASES if not args.case or c.name in args.case]
    t0 = time.perf_counter()
    print("| case | hybrid RMS % of peak | linear RMS % | window hybrid/linear | coverage "
          "| valid | backlash_half_rad_est | ratio_error_est | slope RMS % grade |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    with tempfile.TemporaryDirectory(prefix="robustness-") as tmp:
        for c in cases:
            r = run_case(c, args.source, Path(tmp))
            h = r["hybrid"]
            print(f"| {c.name} | {h['torque_rms_pct_of_peak']:.2f} "
                  f"| {r['linear']['torque_rms_pct_of_peak']:.2f} | {r['window_ratio']:.2f} "
                  f"| {r['hybrid_coverage']:.3f} | {h['valid_fraction']:.3f} "
                  f"| {r['backlash_half_rad_est']:.4f} | {r['ratio_error_est']:+.4f} "
                  f"| {h['slope_rms_pct_grade']:.3f} |", flush=True)
    print(f"\n{len(cases)} cases ({args.source}) in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

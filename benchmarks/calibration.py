"""Calibration benchmark: a simulated truck unlike its base file, calibrated from a calibration
drive, checked against the issue's tolerances; its observer replayed on other manoeuvres; and
the time ``calibrate`` takes on a 10-minute log.

The truck ("other truck"): the default truck_4x2 with an ABS ECU whose tyre radius is 0.5115 m
(the base file says 0.522), 33 t instead of 40 t, every stiffness x 0.8 (scenario key
``stiffness_scale``), backlash 0.05 rad instead of 0.035, and an EEC1 torque 1.5 % of the
reference torque high (``[sensors] torque_bias_pct``). Every run goes through the command line
as a user would run it (``simulate``, ``calibrate``, ``replay``); simulations are kept in
``--work`` and reused when present.

    python benchmarks/calibration.py [--work DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from driveline_rt.cli import main  # noqa: E402
from driveline_rt.offline.calibrate.mode1 import file_mode1_hz  # noqa: E402
from driveline_rt.offline.evaluate import evaluate, load_csv  # noqa: E402
from driveline_rt.offline.plant.scenario import load_scenario  # noqa: E402

BASE = ROOT / "config" / "truck_4x2.toml"
RADIUS_M = 0.5115
TRUTH_KEYS = {"mass_kg": 33000.0, "backlash_half_rad": 0.05, "stiffness_scale": 0.8}
BIAS_PCT = 1.5
VALIDATION = ("tipin_gear4", "tipin_gear8", "upshift_1_to_6", "grade_profile")
TOL = {"wheel_radius_m": 0.002, "mass_kg": 0.05, "mode1_hz": 0.05, "backlash_half_rad": 0.2,
       "engine_inertia_kg_m2": 0.02}


def _scenario(src: Path, vehicle: Path, out: Path) -> Path:
    text = src.read_text()
    text = re.sub(r"^vehicle = .*$", f'vehicle = "{vehicle}"', text, flags=re.M)
    text = re.sub(r"^(mass_kg|backlash_half_rad|stiffness_scale) = .*\n", "", text, flags=re.M)
    keys = "\n".join(f"{k} = {v}" for k, v in TRUTH_KEYS.items())
    text = re.sub(r"^seed = (.*)$", rf"seed = \1\n{keys}", text, flags=re.M)
    text = re.sub(r"torque_bias_pct = .*", f"torque_bias_pct = {BIAS_PCT}", text)
    out.write_text(text)
    return out


def _quiet(argv: list[str]) -> tuple[int, str]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
        code = main(argv)
    return code, buf.getvalue()


def _simulate(scenario: Path, work: Path) -> tuple[Path, Path]:
    log, truth = work / f"{scenario.stem}.log", work / f"{scenario.stem}.csv"
    if not (log.is_file() and truth.is_file()):
        code, _ = _quiet(["simulate", "--scenario", str(scenario), "--log", str(log),
                          "--truth", str(truth)])
        assert code == 0, scenario
    return log, truth


def _rms_pct(log: Path, truth: Path, vehicle: Path, gains: Path, work: Path) -> float:
    est = work / f"{log.stem}_{vehicle.stem}_est.csv"
    code, _ = _quiet(["replay", str(log), "--offline", "--out", str(est), "--vehicle",
                      str(vehicle), "--gain-table", str(gains)])
    assert code == 0
    fig = evaluate(load_csv(est, ("t_s", "shaft_torque_nm", "road_slope_rad", "valid")),
                   load_csv(truth, ("t_s", "shaft_torque_nm", "road_slope_rad", "in_backlash",
                                    "driveline_engaged")))
    return fig["torque_rms_pct_of_peak"]


def _ten_minute_log(log: Path, out: Path, minutes: float = 10.0) -> float:
    """``log`` (candump -L) repeated with shifted stamps until ``minutes`` are covered."""
    lines = log.read_text().splitlines()
    t0 = float(lines[0].split(")")[0][1:])
    span = float(lines[-1].split(")")[0][1:]) - t0 + 1.0
    n = int(minutes * 60.0 // span) + 1
    with out.open("w") as fh:
        for k in range(n):
            for line in lines:
                t, rest = line.split(")", 1)
                fh.write(f"({float(t[1:]) + k * span:.6f}){rest}\n")
    return n * span


def main_bench(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/driveline-rt-calibration-bench"))
    args = ap.parse_args(argv)
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    vehicle = work / "other_truck.toml"
    vehicle.write_text(re.sub(r"^wheel_radius_m = \S+", f"wheel_radius_m = {RADIUS_M}",
                              BASE.read_text(), flags=re.M))
    drive = _scenario(ROOT / "config/scenarios/calibration_drive.toml", vehicle,
                      work / "calibration_drive.toml")
    truth_params = load_scenario(drive).params
    log, _ = _simulate(drive, work)

    out = work / "my_truck.toml"
    gains = work / "gains_my_truck.json"
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF).ru_utime
    code, text = _quiet(["calibrate", str(log), "--vehicle", str(BASE), "--out", str(out),
                         "--gains", str(gains), "--json", "--report", str(work / "report.md")])
    assert code == 0
    wall, cpu = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_utime - c0
    est = json.loads(text)
    t_ref = truth_params.engine.reference_torque_nm
    truth = {"wheel_radius_m": RADIUS_M, "mass_kg": TRUTH_KEYS["mass_kg"],
             "backlash_half_rad": TRUTH_KEYS["backlash_half_rad"],
             "stiffness_scale": TRUTH_KEYS["stiffness_scale"],
             "torque_bias_nm": BIAS_PCT / 100.0 * t_ref,
             "engine_inertia_kg_m2": truth_params.inertias_kg_m2.engine}
    print(f"calibration drive {log.name}: calibrate incl. design {wall:.1f} s wall, "
          f"{cpu:.1f} s CPU")
    print(f"{'key':<20} {'truth':>10} {'identified':>12} {'± 1σ':>9} {'error':>9} "
          f"{'target':>8} {'segs':>4}")
    ok_all = True
    for key, ref in truth.items():
        e = est[key]
        v = e["value"]
        if key == "torque_bias_nm":
            err, tol, unit = (v - ref) / t_ref, 0.01, "% T_ref"
        else:
            err, tol, unit = v / ref - 1.0, TOL.get(key, 0.05), "%"
        ok = abs(err) <= tol
        ok_all &= ok
        print(f"{key:<20} {ref:>10.5g} {v:>12.5g} {e['stderr']:>9.2g} {100 * err:>+8.2f}% "
              f"{100 * tol:>6.1f}{unit[1:]:<2} {e['segments']:>4} {'ok' if ok else 'FAIL'}")
    for g, f in sorted(est["mode1_hz"]["value"].items(), key=lambda x: int(x[0])):
        ref = file_mode1_hz(truth_params, int(g))
        err = f / ref - 1.0
        ok = abs(err) <= TOL["mode1_hz"]
        ok_all &= ok
        print(f"{'mode1_hz gear ' + g:<20} {ref:>10.4g} {f:>12.4g} "
              f"{est['mode1_hz']['stderr'][g]:>9.2g} {100 * err:>+8.2f}% {5.0:>6.1f}%  "
              f"{'':>4} {'ok' if ok else 'FAIL'}")
    for key in ("rolling_resistance", "drag_area_m2", "gear_ratio_errors"):
        e = est[key]
        print(f"{key:<20} {'':>10} {json.dumps(e['value']) if e['value'] is not None else '-':>12}"
              f" {e.get('missing', '')}")

    print("\nobserver replayed on other manoeuvres of the same truck, torque RMS [% of peak]:")
    print(f"{'scenario':<16} {'base file':>10} {'calibrated':>11}")
    for name in VALIDATION:
        sc = _scenario(ROOT / "config/scenarios" / f"{name}.toml", vehicle, work / f"{name}.toml")
        vlog, vtruth = _simulate(sc, work)
        before = _rms_pct(vlog, vtruth, BASE, ROOT / "config" / "gains_truck_4x2.json", work)
        after = _rms_pct(vlog, vtruth, out, gains, work)
        ok_all &= after < 5.0
        print(f"{name:<16} {before:>10.2f} {after:>11.2f} {'ok' if after < 5.0 else 'FAIL'}")

    big = work / "ten_minutes.log"
    span = _ten_minute_log(log, big)
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF).ru_utime
    code, _ = _quiet(["calibrate", str(big), "--vehicle", str(BASE), "--out",
                      str(work / "ten.toml"), "--no-design"])
    wall, cpu = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_utime - c0
    assert code == 0
    print(f"\ncalibrate --no-design on a {span / 60:.1f}-minute log: {wall:.1f} s wall, "
          f"{cpu:.1f} s CPU = 1/{span / max(wall, 1e-9):.0f} of the log's duration (wall; "
          f"target 1/20), 1/{span / max(cpu, 1e-9):.0f} in CPU time")
    print("all targets met" if ok_all else "some targets NOT met")
    return 0 if ok_all else 1


if __name__ == "__main__":
    raise SystemExit(main_bench())

"""``driveline-rt calibrate``: a truck's own CAN logs → its vehicle file (and gain table)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from driveline_rt.offline.calibrate import KEYS, CalibrationError, calibrate, message_periods
from driveline_rt.offline.calibrate.signals import decode_log
from driveline_rt.offline.calibrate.vehicle_file import write_calibrated_vehicle
from driveline_rt.onboard.gain_table import ENGINE_INERTIA_REL_SD_MAX
from driveline_rt.onboard.observer import FREE_P_INERTIA_CALIBRATED
from driveline_rt.params import load_vehicle
from driveline_rt.service_config import load_service_config


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="identify radius, mass, mode 1, backlash, torque bias "
                       "from CAN logs and write a calibrated vehicle file", description=__doc__)
    p.add_argument("logs", type=Path, nargs="+", metavar="LOG",
                   help="CAN logs in any format replay reads (a calibration drive: README)")
    p.add_argument("--vehicle", type=Path, required=True, help="base vehicle file (TOML)")
    p.add_argument("--out", type=Path, required=True, help="calibrated vehicle file to write")
    p.add_argument("--config", type=Path, default=None,
                   help="service config whose signal mapping decodes the logs")
    p.add_argument("--report", type=Path, default=None, help="Markdown report to write")
    p.add_argument("--plot", type=Path, default=None, metavar="DIR",
                   help="directory for the report's plots (default: beside the report)")
    p.add_argument("--gains", type=Path, default=None,
                   help="gain table to design for the calibrated file "
                        "(default: gains_<out name>.json beside --out)")
    p.add_argument("--no-design", action="store_true",
                   help="only print the design command instead of designing the gain table")
    p.add_argument("--skip-bad-lines", action="store_true",
                   help="skip and count malformed log lines instead of stopping at the first")
    p.add_argument("--json", action="store_true", help="print the estimates as JSON")
    p.set_defaults(func=_do_calibrate)


def design_inertia_sd(stderr: float, value: float) -> float:
    """J's relative standard error as ``design --engine-inertia-sd`` takes it, in (0,
    ``ENGINE_INERTIA_REL_SD_MAX``]: the learner's prior on J is how well calibrate knows it
    (observer, ``FREE_P_INERTIA_*``), to the digits the printed design command carries, so
    that the command designs the same table.
    A standard error of 0 (a J fitted exactly) is no certainty: the observer never takes a
    prior below ``FREE_P_INERTIA_CALIBRATED``, so that is what the table gets."""
    rel = float(f"{stderr / value:.3g}")
    if not rel > 0.0:
        return FREE_P_INERTIA_CALIBRATED
    return min(rel, ENGINE_INERTIA_REL_SD_MAX)


def _do_calibrate(args: argparse.Namespace) -> int:
    if args.report:
        try:
            import matplotlib  # noqa: F401
        except ModuleNotFoundError as exc:
            raise CalibrationError("--report draws its plots with matplotlib: pip install "
                                   "'driveline-rt[plot]'") from exc
    cfg = load_service_config(args.config)
    base = load_vehicle(args.vehicle)
    signals = [decode_log(p, cfg, base.vehicle.wheel_radius_m, skip_bad_lines=args.skip_bad_lines)
               for p in args.logs]
    res = calibrate(signals, base)
    if not any(e.ok for e in res.estimates.values()):
        for key in KEYS:
            print(f"  {key}: {res.estimates[key].missing}", file=sys.stderr)
        names = ", ".join(p.name for p in args.logs)
        raise CalibrationError(f"{names}: nothing to identify from (missing: every estimate, "
                               "listed above); no vehicle file written")
    write_calibrated_vehicle(args.vehicle, res, args.out)
    engine_period, wheel_period = message_periods(signals)
    gains = args.gains or args.out.with_name(f"gains_{args.out.stem}.json")
    j = res.estimates["engine_inertia_kg_m2"]
    j_sd = design_inertia_sd(j.stderr, j.value) if j.ok else math.nan
    design_cmd = (f"driveline-rt design --vehicle {args.out} --out {gains} "
                  f"--engine-speed-period {engine_period:g} --wheel-speed-period {wheel_period:g}"
                  + (f" --engine-inertia-sd {j_sd:g}" if j.ok else ""))
    if args.report:
        from driveline_rt.offline.calibrate.report import write_report

        write_report(res, signals, args.report, args.plot or args.report.parent)
    out = sys.stdout
    if args.json:
        json.dump(res.to_json(), out, indent=2)
        out.write("\n")
        out = sys.stderr
    for key in KEYS:
        print(f"{key}: {_line(res.estimates[key])}", file=out)
    print(f"calibrated vehicle file written to {args.out}", file=out)
    if args.report:
        print(f"report written to {args.report}", file=out)
    if args.no_design:
        print(f"design its gain table with: {design_cmd}", file=out)
        return 0
    from driveline_rt.offline.design.table import design_table, write_table
    from driveline_rt.onboard.gain_table import DesignSettings

    cal = load_vehicle(args.out)
    settings = DesignSettings(period_s=cal.observer.period_s, engine_speed_period_s=engine_period,
                              wheel_speed_period_s=wheel_period)
    write_table(design_table(cal, settings, engine_inertia_rel_sd=j_sd), gains)
    print(f"gain table written to {gains} (as: {design_cmd})", file=out)
    return 0


def _line(e) -> str:
    if not e.ok:
        return f"not identified: {e.missing}"
    if isinstance(e.value, dict):
        vals = ", ".join(f"gear {g}: {v:.4g} ± {e.stderr[g]:.2g}"
                         for g, v in sorted(e.value.items()))
        return f"{vals} ({e.segments} segments)"
    return f"{e.value:.6g} ± {e.stderr:.2g} ({e.segments} segments)"

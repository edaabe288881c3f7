"""``driveline-rt design``: vehicle file → gain table (all gears, contact and backlash)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from driveline_rt.cli import paths
from driveline_rt.errors import ConfigError
from driveline_rt.offline.design.table import design_table, write_table
from driveline_rt.onboard.gain_table import ENGINE_INERTIA_REL_SD_MAX, DesignSettings
from driveline_rt.params import default_config_dir, default_vehicle_path, load_vehicle


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("design", help="design the observer gains and write a gain table",
                       description=__doc__)
    p.add_argument("--vehicle", type=Path, default=None, help="vehicle file (TOML)")
    p.add_argument("--out", type=Path, default=None,
                   help="gain table to write (default: config/gains_<vehicle>.json beside it)")
    p.add_argument("--period", type=float, default=None,
                   help="loop period in s (default: the vehicle file's observer.period_s)")
    p.add_argument("--engine-speed-period", type=float, default=0.01,
                   help="nominal period of the engine-speed message in s (EEC1; default 0.01)")
    p.add_argument("--wheel-speed-period", type=float, default=0.02,
                   help="nominal period of the wheel-speed message in s (HRW 0.02, EBC2 0.1)")
    p.add_argument("--engine-inertia-sd", type=float, default=None, metavar="REL",
                   help="how well the file's engine inertia is known, relative 1 sigma (calibrate "
                        "passes its own; default: not known)")
    p.add_argument("--json", action="store_true", help="print the design summary as JSON")
    p.set_defaults(func=_do_design)


def summary(table) -> dict:
    return {
        "period_s": table.period_s,
        "vehicle_hash": table.vehicle_hash,
        "design_hash": table.design_hash,
        "engine_speed_period_s": table.settings.engine_speed_period_s,
        "wheel_speed_period_s": table.settings.wheel_speed_period_s,
        "gears": [
            {"gear": g.gear,
             **{m: {"observable_states": g.mode(m).observable_states,
                    "spectral_radius": g.mode(m).spectral_radius,
                    "periodic_spectral_radius": g.mode(m).periodic_spectral_radius}
                for m in ("contact", "backlash")}}
            for g in table.gears
        ],
    }


def _default_out(vehicle: Path | None, name: str) -> Path:
    """Beside the vehicle file; for the built-in truck, config/ of a checkout, or the current
    directory when running from an installed wheel (never into site-packages)."""
    if vehicle is not None:
        return Path(vehicle).parent / f"gains_{name}.json"
    cfg = default_config_dir()
    packaged = Path(__file__).resolve().parents[1] / "data" / "config"
    return (Path.cwd() if cfg == packaged else cfg) / f"gains_{name}.json"


def _do_design(args: argparse.Namespace) -> int:
    vehicle_path = args.vehicle or default_vehicle_path()
    params = load_vehicle(vehicle_path)
    out = args.out or _default_out(args.vehicle, params.name)
    paths.output_file(out, "--out")  # before the design, which takes seconds
    settings = DesignSettings(period_s=args.period or params.observer.period_s,
                              engine_speed_period_s=args.engine_speed_period,
                              wheel_speed_period_s=args.wheel_speed_period)
    sd = args.engine_inertia_sd
    if sd is not None and not (math.isfinite(sd) and 0.0 < sd <= ENGINE_INERTIA_REL_SD_MAX):
        raise ConfigError(f"--engine-inertia-sd: {sd}: must be a relative standard deviation "
                          f"in (0, {ENGINE_INERTIA_REL_SD_MAX:g}]")
    table = design_table(params, settings,
                         engine_inertia_rel_sd=math.nan if sd is None else sd)
    write_table(table, out)
    s = summary(table)
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        print(f"gain table for {params.name!r} written to {out}")
        print(f"period {table.period_s} s, vehicle hash {table.vehicle_hash[:12]}")
        print(f"{'gear':>4}  {'contact: n_obs  rho':>20}  {'backlash: n_obs  rho':>21}")
        for g in s["gears"]:
            c, b = g["contact"], g["backlash"]
            print(f"{g['gear']:>4}  {c['observable_states']:>13}  {c['spectral_radius']:.5f}"
                  f"  {b['observable_states']:>14}  {b['spectral_radius']:.5f}")
    return 0

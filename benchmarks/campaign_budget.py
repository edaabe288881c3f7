"""Error budget of a campaign: the same cases again without some of the truth's differences.

Takes the scenarios ``driveline-rt campaign`` wrote and runs them twice more on a dask
LocalCluster: without the EEC1 torque errors (``[sensors] torque_bias_pct`` and
``torque_scale_pct`` set to 0), then also with the vehicle file's mass, then with a truth that
is the vehicle file in everything (its backlash, no rolling-radius or stiffness scale, no tyre
slip). What the figures lose in each step is what that difference costs the observer. What is
left in the last is the observer's own error on these manoeuvres with these sensors (their
noise, rates and jitter stay): the floor no adaptation can take it below. Prints the
``summarise`` figures of each as JSON (``--json``) or a table.

    driveline-rt campaign --n 200 --seed 2026 --out /tmp/c200 --duration 12
    python benchmarks/campaign_budget.py /tmp/c200            # writes /tmp/c200/budget/*
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import tomli_w

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from driveline_rt.analysis.campaign import (  # noqa: E402
    _error_rows,
    run_case,
    summarise,
    write_results,
)
from driveline_rt.analysis.executor import open_client, run_tasks  # noqa: E402
from driveline_rt.errors import ConfigError  # noqa: E402
from driveline_rt.params import VehicleParams, load_toml, load_vehicle  # noqa: E402

if TYPE_CHECKING:
    from driveline_rt.offline.plant.scenario import LoadedScenario

KEYS = ("hybrid_rms_pct_p50", "hybrid_rms_pct_p90", "hybrid_rms_pct_p95", "hybrid_rms_pct_max",
        "linear_rms_pct_p95", "backlash_ratio_p90", "coverage_p05", "slope_rms_pct_grade_p95")


VARIANTS = ("no_eec1_error", "no_eec1_error_file_mass", "truth_is_the_file")


def variant(doc: dict, name: str, file_mass_kg: float, file_backlash_half_rad: float) -> dict:
    doc = json.loads(json.dumps(doc))  # a deep copy of plain TOML data
    doc.setdefault("sensors", {}).update(torque_bias_pct=0.0, torque_scale_pct=0.0)
    if name in ("no_eec1_error_file_mass", "truth_is_the_file"):
        doc["mass_kg"] = file_mass_kg
    if name == "truth_is_the_file":
        doc.update(backlash_half_rad=file_backlash_half_rad, wheel_radius_scale=1.0,
                   stiffness_scale=1.0, engine_inertia_scale=1.0, tyre_slip_stiffness_n=0.0)
    return doc


def read_case(path: Path) -> tuple[dict, VehicleParams]:
    """A campaign scenario as TOML data, and the vehicle file it names (relative to the
    repository); a ConfigError names the file."""
    doc = load_toml(path)
    vehicle = doc.get("vehicle")
    if not isinstance(vehicle, str):
        raise ConfigError(f"{path}: vehicle: missing, expected the vehicle file's path")
    return doc, load_vehicle(ROOT / vehicle)


def eec1_error(ls: LoadedScenario) -> tuple[float, float]:
    """The truth's EEC1 torque error as ``offline/plant/sensors.py`` applies it, claimed =
    true (1 + scale) + bias: ``(bias in N m, scale)``."""
    s = ls.scenario.sensors
    bias_nm = s.torque_bias_pct / 100.0 * ls.params.engine.reference_torque_nm
    return bias_nm, s.torque_scale_pct / 100.0


def read_results(path: Path) -> list[dict]:
    """A campaign's ``results.csv`` as the rows ``summarise`` takes (numbers as numbers, an
    empty cell as none)."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [dict(r) for r in csv.DictReader(fh)]
    for r in rows:
        for k, v in r.items():
            if k not in ("case", "scenario", "manoeuvre", "wheel_speed_source", "estimator",
                         "error"):
                r[k] = float(v) if v != "" else None
    return rows


def campaign_args(argv: list[str] | None, description: str,
                  more: Callable[[argparse.ArgumentParser], None] | None = None):
    """``(args, cases, rows)`` of a campaign directory given on the command line: its
    scenarios as ``(path, TOML data, vehicle)`` (``read_case``) and its results' rows; or
    ``None`` after one line on stderr when it is not one or a scenario is unreadable (exit 2).
    ``more`` adds a benchmark's own options."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("campaign", type=Path, help="an --out directory of driveline-rt campaign")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", action="store_true")
    if more is not None:
        more(ap)
    args = ap.parse_args(argv)
    scenarios = sorted((args.campaign / "scenarios").glob("*.toml"))
    results = args.campaign / "results.csv"
    if not scenarios or not results.is_file():
        print(f"{args.campaign}: no scenarios/*.toml and results.csv (not a campaign directory "
              "that has run)", file=sys.stderr)
        return None
    try:
        cases = [(p, *read_case(p)) for p in scenarios]
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return None
    return args, cases, read_results(results)


def make_dirs(*dirs: Path) -> bool:
    """Create ``dirs`` before any cluster starts; False after one line on stderr naming the one
    that cannot be (a file in the way, no permission, a read-only file system: exit 2)."""
    for d in dirs:
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"{d}: cannot create: {exc.strerror or exc}", file=sys.stderr)
            return False
    return True


def print_figures(out: dict[str, dict], as_json: bool) -> None:
    """The ``summarise`` figures of each run, as JSON or as a Markdown table."""
    if as_json:
        print(json.dumps({k: {kk: v[kk] for kk in ("n", "failed", *KEYS)} for k, v in out.items()},
                         indent=1))
        return
    print("| figure | " + " | ".join(out) + " |")
    print("| --- |" + " ---: |" * len(out))
    for k in KEYS:
        print(f"| {k} | " + " | ".join("–" if v[k] is None else f"{v[k]:.3g}"
                                      for v in out.values()) + " |")


def main(argv: list[str] | None = None) -> int:
    parsed = campaign_args(argv, __doc__.split("\n\n")[0])
    if parsed is None:
        return 2
    args, cases, base = parsed
    out = {"as_drawn": summarise(base)}
    dirs = {name: args.campaign / "budget" / name / "scenarios" for name in VARIANTS}
    if not make_dirs(*dirs.values()):
        return 2
    with open_client(None, args.workers) as client:
        for name, d in dirs.items():
            items = []
            for p, doc, vehicle in cases:
                q = d / p.name
                q.write_text(tomli_w.dumps(variant(doc, name, vehicle.vehicle.mass_kg,
                                                   vehicle.backlash.half_rad)),
                             encoding="utf-8")
                items.append(str(q.resolve()))
            done = run_tasks(client, run_case, items, error_row=_error_rows)
            rows = [r for case in done for r in case["rows"]]
            write_results(rows, d.parent / "results.csv")
            out[name] = summarise(rows)
    print_figures(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Accuracy benchmark: every shipped scenario × {hybrid, linear, static} × {HRW, EBC2}.

Each scenario is simulated once (the truth does not depend on the wheel-speed source), measured
by the simulated ECUs once per wheel-speed source, encoded to J1939 frames, replayed offline
through the service pipeline with the matching service config (``config/service.toml`` for HRW,
``config/service_ebc2.toml`` for EBC2) and evaluated against the truth, all in-process with the
library functions ``simulate``/``replay``/``evaluate`` use. Prints one table per scenario and
writes ``benchmarks/accuracy.md`` (with ``--write-md``), ``--json`` figures and, with ``--plots``,
``benchmarks/plots/<scenario>_<source>_<estimator>.png``.

    python benchmarks/accuracy.py                # all scenarios, table on stdout
    python benchmarks/accuracy.py --quick        # tip-ins 1 and 12 and the grade, HRW only
    python benchmarks/accuracy.py --write-md --plots --jobs 2
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from driveline_rt.can.dbc import load_database  # noqa: E402
from driveline_rt.offline.evaluate import evaluate  # noqa: E402
from driveline_rt.offline.plant.ecu import EcuFrameEncoder  # noqa: E402
from driveline_rt.offline.plant.scenario import load_scenario  # noqa: E402
from driveline_rt.offline.plant.sensors import measure  # noqa: E402
from driveline_rt.offline.replay import EST_HEADER, replay_frames  # noqa: E402
from driveline_rt.offline.simulate import LOG_EPOCH_S  # noqa: E402
from driveline_rt.onboard.pipeline import load_runtime  # noqa: E402
from driveline_rt.service_config import load_service_config  # noqa: E402

SCENARIO_DIR = ROOT / "config" / "scenarios"
#: Robustness variants (e.g. a torque-map scale error): reported, not target scenarios.
EXTRA_DIR = Path(__file__).resolve().parent / "scenarios"
SERVICE = {"HRW": ROOT / "config" / "service.toml", "EBC2": ROOT / "config" / "service_ebc2.toml"}
ESTIMATORS = ("hybrid", "linear", "static")
SOURCES = ("HRW", "EBC2")
TIPINS = ("tipin_gear1", "tipin_gear4", "tipin_gear8", "tipin_gear12")
QUICK = ("tipin_gear1", "tipin_gear12", "grade_profile")

#: The issue's targets.
TORQUE_RMS_PCT_MAX = 5.0  # of peak, hybrid, every tip-in scenario
WINDOW_RATIO_MAX = 0.5  # hybrid backlash-window max error / linear's
SLOPE_RMS_PCT_GRADE_MAX = 0.3  # grade profile


@dataclass
class Run:
    scenario: str
    source: str
    estimator: str
    figures: dict
    est: dict | None = None


def _truth_dict(trace) -> dict[str, np.ndarray]:
    return {"t_s": trace.t_s, "shaft_torque_nm": trace.shaft_torque_nm,
            "road_slope_rad": trace.road_slope_rad,
            "in_backlash": trace.in_backlash.astype(float), "gear": trace.gear.astype(float),
            "engine_speed_rad_s": trace.engine_speed_rad_s,
            "wheel_speed_rad_s": trace.wheel_speed_rad_s,
            "driveline_engaged": trace.driveline_engaged.astype(float)}


def _est_dict(rows: list[tuple]) -> dict[str, np.ndarray]:
    cols = list(zip(*rows, strict=True)) if rows else [[] for _ in EST_HEADER]
    return {h: np.asarray(c, dtype=float) for h, c in zip(EST_HEADER, cols, strict=True)}


def run_scenario(path: Path, sources=SOURCES, estimators=ESTIMATORS, keep_est: bool = False,
                 scenario_path_override: Path | None = None) -> tuple[list[Run], dict]:
    """All runs of one scenario file: (runs, truth dict)."""
    sc = load_scenario(scenario_path_override or path)
    trace = sc.simulate()
    truth = _truth_dict(trace)
    db = load_database()
    encoder = EcuFrameEncoder(db)
    runs = []
    for source in sources:
        sensors = sc.scenario.sensors.model_copy(update={"wheel_speed_source": source})
        events = measure(trace, sc.params, sensors, seed=sc.scenario.seed,
                         duration_s=sc.scenario.duration_s)
        frames = [f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in encoder.encode_all(events)]
        cfg = load_service_config(SERVICE[source])
        rt = load_runtime(cfg)
        for kind in estimators:
            pipeline = rt.pipeline(kind)
            res = replay_frames(frames, pipeline, cfg.config.loop.period_s)
            est = _est_dict(res.rows)
            figs = evaluate(est, truth)
            runs.append(Run(path.stem, source, kind, figs, est if keep_est else None))
    return runs, truth


def _job(args) -> tuple[list[Run], dict | None]:
    path, sources, plots_dir = args
    runs, truth = run_scenario(path, sources, keep_est=plots_dir is not None)
    if plots_dir is not None:
        from driveline_rt.offline.plotting import plot_evaluation

        for r in runs:
            if r.estimator == "static" and r.source != "HRW":
                continue
            out = Path(plots_dir) / f"{r.scenario}_{r.source}_{r.estimator}.png"
            plot_evaluation(r.est, truth, out, title=f"{r.scenario}  {r.source}  {r.estimator}")
            r.est = None
    return runs, None


def _fmt(v: float, spec: str) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def table_rows(runs: list[Run]) -> list[str]:
    """Markdown table of one scenario's runs."""
    lines = ["| source | estimator | torque RMS [N m] | RMS % of peak | backlash-window max err "
             "[N m] | window vs linear | slope RMS [% grade] | valid | coverage |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in runs:
        f = r.figures
        lin = next((x.figures for x in runs if x.source == r.source and x.estimator == "linear"),
                   None)
        ratio = (f["backlash_window_max_abs_err_nm"] / lin["backlash_window_max_abs_err_nm"]
                 if lin and lin["backlash_window_max_abs_err_nm"] else math.nan)
        lines.append(
            f"| {r.source} | {r.estimator} | {_fmt(f['torque_rms_nm'], '.0f')} "
            f"| {_fmt(f['torque_rms_pct_of_peak'], '.2f')} "
            f"| {_fmt(f['backlash_window_max_abs_err_nm'], '.0f')} | {_fmt(ratio, '.2f')} "
            f"| {_fmt(f['slope_rms_pct_grade'], '.3f')} | {_fmt(f['valid_fraction'], '.3f')} "
            f"| {_fmt(f.get('coverage'), '.3f')} |")
    return lines


def target_check(by_scn: dict[str, list[Run]]) -> list[str]:
    """One line per target and source: met or missed, with the margin."""
    out = []
    for source in SOURCES:
        for scn in TIPINS:
            runs = by_scn.get(scn)
            if not runs:
                continue
            h = next((r.figures for r in runs if r.source == source and r.estimator == "hybrid"),
                     None)
            lin = next((r.figures for r in runs if r.source == source
                        and r.estimator == "linear"), None)
            if h is None:
                continue
            rms = h["torque_rms_pct_of_peak"]
            ok = rms <= TORQUE_RMS_PCT_MAX
            out.append(f"- {source} {scn}: hybrid torque RMS {rms:.2f} % of peak "
                       f"({'met' if ok else 'MISSED'}, target ≤ {TORQUE_RMS_PCT_MAX} %)")
            if lin is not None:
                ratio = h["backlash_window_max_abs_err_nm"] / lin["backlash_window_max_abs_err_nm"]
                ok = ratio <= WINDOW_RATIO_MAX
                out.append(f"- {source} {scn}: backlash-window max error {ratio:.2f}× linear "
                           f"({'met' if ok else 'MISSED'}, target ≤ {WINDOW_RATIO_MAX}×)")
        runs = by_scn.get("grade_profile")
        h = next((r.figures for r in runs or [] if r.source == source
                  and r.estimator == "hybrid"), None)
        if h is not None:
            s = h["slope_rms_pct_grade"]
            ok = s <= SLOPE_RMS_PCT_GRADE_MAX
            out.append(f"- {source} grade_profile: hybrid slope RMS {s:.3f} % grade "
                       f"({'met' if ok else 'MISSED'}, target ≤ {SLOPE_RMS_PCT_GRADE_MAX} %)")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}, HRW only")
    ap.add_argument("--scenario", action="append", default=None,
                    help="scenario name (stem) or file; repeatable (default: all shipped)")
    ap.add_argument("--source", choices=SOURCES, action="append", default=None)
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--write-md", action="store_true", help="write benchmarks/accuracy.md")
    ap.add_argument("--plots", action="store_true", help="write benchmarks/plots/*.png")
    args = ap.parse_args(argv)

    if args.scenario:
        paths = [Path(s) if s.endswith(".toml") else next(
            (d / f"{s}.toml" for d in (SCENARIO_DIR, EXTRA_DIR) if (d / f"{s}.toml").is_file()),
            SCENARIO_DIR / f"{s}.toml") for s in args.scenario]
    elif args.quick:
        paths = [SCENARIO_DIR / f"{s}.toml" for s in QUICK]
    else:
        paths = sorted(SCENARIO_DIR.glob("*.toml")) + sorted(EXTRA_DIR.glob("*.toml"))
    sources = tuple(args.source) if args.source else (("HRW",) if args.quick else SOURCES)
    plots_dir = None
    if args.plots:
        plots_dir = Path(__file__).resolve().parent / "plots"
        plots_dir.mkdir(exist_ok=True)

    t0 = time.perf_counter()
    jobs = [(p, sources, plots_dir) for p in paths]
    # longest first, so two workers finish together
    jobs.sort(key=lambda j: -load_scenario(j[0]).scenario.duration_s)
    if args.jobs > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as ex:
            results = list(ex.map(_job, jobs))
    else:
        results = [_job(j) for j in jobs]
    elapsed = time.perf_counter() - t0
    by_scn: dict[str, list[Run]] = {}
    for runs, _ in results:
        for r in runs:
            by_scn.setdefault(r.scenario, []).append(r)
    order = [p.stem for p in paths]

    if args.json:
        print(json.dumps({s: [{"source": r.source, "estimator": r.estimator,
                               **{k: (None if isinstance(v, float) and math.isnan(v) else v)
                                  for k, v in r.figures.items()}} for r in by_scn[s]]
                          for s in order}, indent=1))
    else:
        for s in order:
            print(f"\n## {s}\n")
            print("\n".join(table_rows(by_scn[s])))
        print("\n## targets\n")
        print("\n".join(target_check(by_scn)))
        print(f"\n{len(paths)} scenarios × {len(sources)} sources × {len(ESTIMATORS)} estimators "
              f"in {elapsed:.0f} s")
    if args.write_md:
        write_md(by_scn, order, elapsed, " ".join(["python benchmarks/accuracy.py", *(argv or
                                                  sys.argv[1:])]))
    return 0


def write_md(by_scn: dict[str, list[Run]], order: list[str], elapsed: float, cmd: str) -> None:
    """Replace the generated part of benchmarks/accuracy.md (between the markers)."""
    path = Path(__file__).resolve().parent / "accuracy.md"
    begin, end = "<!-- BEGIN GENERATED -->", "<!-- END GENERATED -->"
    body = [begin, "", f"Generated by `{cmd}` in {elapsed:.0f} s.", ""]
    for s in order:
        body += [f"### {s}", "", *table_rows(by_scn[s]), ""]
    body += ["### Targets", "", *target_check(by_scn), "", end]
    text = path.read_text(encoding="utf-8") if path.is_file() else f"# Accuracy\n\n{begin}\n{end}\n"
    head, _, rest = text.partition(begin)
    _, _, tail = rest.partition(end)
    path.write_text(head + "\n".join(body) + tail, encoding="utf-8")


if __name__ == "__main__":
    raise SystemExit(main())

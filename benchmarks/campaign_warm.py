"""A campaign's cases on a truck the observer has already driven: the learned values warm.

``driveline-rt campaign`` starts every case from the vehicle file, as a new truck's first
minute would. A truck in service starts from its state file: the EEC1 torque offset, the
backlash size and the speed-ratio errors it learned on earlier drives. This benchmark gives
each case's truck ``N_PREVIOUS`` earlier drives first: scenarios drawn like the campaign's
(seed ``WARM_SEED``, so other manoeuvres, gears, loads and roads) with the case's own truck
in them (its backlash, rolling radius, stiffness, tyre slip, EEC1 bias and scale, wheel-speed
source). The hybrid observer runs them in a row, each starting from what the one before
learned, exactly as ``learned()`` / ``restore()`` hand it through the state file; then the
case itself starts from that. Nothing the case's own drive shows is learned beforehand. The
linear and static estimators learn nothing, so their rows are the campaign's. Prints the
``summarise`` figures, cold (the campaign's) and warm, as JSON (``--json``) or a table.

``--rounds R`` drives the earlier drives R times over (each simulated once), and runs the case
after each round: a truck in service drives its routes again and again, and what it learns
must settle, not wander, the longer it drives. Round 1 is ``warm`` (``warm/results.csv``),
round r ``warm_after_{r·N_PREVIOUS}`` (``warm/results_after_{r·N_PREVIOUS}.csv``).

    driveline-rt campaign --n 200 --seed 2026 --out /tmp/c200 --duration 12
    python benchmarks/campaign_warm.py /tmp/c200            # writes /tmp/c200/warm/*
    python benchmarks/campaign_warm.py /tmp/c200 --rounds 4 # also after 6, 9, 12 drives
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import tomli_w

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from campaign_budget import campaign_args, make_dirs, print_figures  # noqa: E402

from driveline_rt.analysis.campaign import (  # noqa: E402
    _case_facts,
    case_figures,
    draw_scenario,
    simulated_case,
    summarise,
    write_results,
)
from driveline_rt.analysis.executor import open_client, run_tasks  # noqa: E402

#: The earlier drives' draws: a seed none of the documented campaigns used
WARM_SEED = 1_000_003
#: Earlier drives per case (36 s of driving before a 12 s case)
N_PREVIOUS = 3
#: What makes the truck the same truck (the load, road and manoeuvre are the earlier drive's)
TRUCK_KEYS = ("vehicle", "backlash_half_rad", "wheel_radius_scale", "stiffness_scale",
              "engine_inertia_scale", "tyre_slip_stiffness_n")


def earlier_drives(doc: dict, index: int, nominal) -> list[dict]:
    """The ``N_PREVIOUS`` drives of the case's truck before it, as scenario-file dicts."""
    out = []
    for j in range(N_PREVIOUS):
        prev = draw_scenario(WARM_SEED, index * N_PREVIOUS + j, nominal, doc["duration_s"])
        prev.update({k: doc[k] for k in TRUCK_KEYS if k in doc})
        prev["sensors"] = dict(doc.get("sensors", {}))
        prev["description"] += f" (earlier drive {j + 1} of campaign case {index})"
        out.append(prev)
    return out


def _hybrid_run(simulated: tuple, learned: dict | None) -> tuple[list, dict]:
    """The hybrid's replay rows of one ``simulated_case`` started from ``learned``, and what it
    learned by the end."""
    from driveline_rt.offline.replay import replay_frames

    _, log, period_s, rt = simulated
    pl = rt.pipeline("hybrid")
    if learned is not None:
        pl.observer.restore(learned)
    res = replay_frames(log, pl, period_s)
    return res.rows, pl.observer.learned()


def warm_case(item: tuple[str, list[str], int]) -> list[dict]:
    """The hybrid rows of one case after each of ``rounds`` rounds of its truck's earlier
    drives (a dask task)."""
    case, earlier, rounds = item
    drives = [simulated_case(Path(p)) for p in earlier]
    simulated = simulated_case(Path(case))
    facts = _case_facts(Path(case))
    learned, out = None, []
    for _ in range(rounds):
        for drive in drives:
            _, learned = _hybrid_run(drive, learned)
        rows, _ = _hybrid_run(simulated, learned)  # what the round taught, not the case
        out.append(dict(facts, estimator="hybrid", error="",
                        **case_figures(rows, simulated[0])))
    return out


def _rounds_option(ap: argparse.ArgumentParser) -> None:
    def at_least_one(text: str) -> int:
        if not text.isdigit() or int(text) < 1:
            raise argparse.ArgumentTypeError(f"must be a whole number ≥ 1, not {text!r}")
        return int(text)

    ap.add_argument("--rounds", type=at_least_one, default=1,
                    help="drive the earlier drives this many times over (default 1)")


def main(argv: list[str] | None = None) -> int:
    parsed = campaign_args(argv, __doc__.split("\n\n")[0], _rounds_option)
    if parsed is None:
        return 2
    args, cases, base = parsed
    d = args.campaign / "warm" / "earlier"
    if not make_dirs(d):
        return 2
    items = []
    for k, (p, doc, nominal) in enumerate(cases):
        paths = []
        for j, prev in enumerate(earlier_drives(doc, k, nominal)):
            q = d / f"{p.stem}_{j + 1}.toml"
            q.write_text(tomli_w.dumps(prev), encoding="utf-8")
            paths.append(str(q.resolve()))
        items.append((str(p.resolve()), paths, args.rounds))
    with open_client(None, args.workers) as client:
        per_case = run_tasks(client, warm_case, items)
    # the cases' rows are named by the scenario as the campaign ran it
    for by_round, (p, _, _) in zip(per_case, cases, strict=True):
        for r in by_round:
            r["scenario"] = str(p)
    others = [r for r in base if r["estimator"] != "hybrid"]
    out = {"cold": summarise(base)}
    for k in range(args.rounds):
        rows = others + [by_round[k] for by_round in per_case]
        after = f"after_{(k + 1) * N_PREVIOUS}"
        write_results(rows, args.campaign / "warm" / ("results.csv" if k == 0 else
                                                     f"results_{after}.csv"))
        out["warm" if k == 0 else f"warm_{after}"] = summarise(rows)
    print_figures(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

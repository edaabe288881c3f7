"""What a learned value is worth: a campaign's cases with the observer told the truth's.

The hybrid observer learns the EEC1 torque error (offset β and scale s) and the backlash size
while it drives. This benchmark replays each case of a campaign with the observer given the
truth's values instead, ``--at`` seconds into the case (0: from the start), exactly as a state
file or a calibration would set them, and lets it go on learning from there. What the figures
gain over the campaign's own is what learning that value perfectly, by that time, would give;
what they still miss is the rest of the observer's error. ``--know eec1`` gives β and s,
``--know backlash`` the truth's backlash half-size, ``--know eec1,backlash`` both. The linear
and static estimators are the campaign's rows. Prints the ``summarise`` figures of the
campaign and of the told observer, as JSON (``--json``) or a table.

The observer's convention (``HybridObserver``): the true engine torque is
``claimed (1 − s) − β``. The simulated EEC1 claims ``true (1 + scale) + bias · T_ref``
(``offline/plant/sensors.py``), so ``s = scale / (1 + scale)``, ``β = bias · T_ref / (1 + scale)``.

    driveline-rt campaign --n 200 --seed 2026 --out /tmp/c200 --duration 12
    python benchmarks/campaign_known.py /tmp/c200 --know eec1            # 2-4 min on 2 cores
    python benchmarks/campaign_known.py /tmp/c200 --know eec1 --at 3     # learned by 3 s
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from campaign_budget import campaign_args, eec1_error, make_dirs, print_figures  # noqa: E402

from driveline_rt.analysis.campaign import (  # noqa: E402
    _case_facts,
    case_figures,
    simulated_case,
    summarise,
    write_results,
)
from driveline_rt.analysis.executor import open_client, run_tasks  # noqa: E402

if TYPE_CHECKING:
    from driveline_rt.onboard.observer import HybridObserver
    from driveline_rt.signals import ObserverOutputs

#: What ``--know`` can name
KNOWABLE = ("eec1", "backlash")


def known_values(path: Path) -> dict[str, float]:
    """The truth's values of a scenario in the observer's terms (module docstring):
    ``torque_offset_nm``, ``torque_scale`` and ``backlash_half_rad``."""
    from driveline_rt.offline.plant.scenario import load_scenario

    ls = load_scenario(path)
    bias_nm, scale = eec1_error(ls)
    return {"torque_offset_nm": bias_nm / (1.0 + scale),
            "torque_scale": scale / (1.0 + scale),
            "backlash_half_rad": ls.params.backlash.half_rad}


def tell(observer: HybridObserver, values: dict[str, float], know: tuple[str, ...]) -> None:
    """Set the named values on a ``HybridObserver``, as ``restore`` would."""
    if "eec1" in know:
        observer.set_torque_offset(values["torque_offset_nm"])
        observer.set_torque_scale(values["torque_scale"])
    if "backlash" in know:
        observer.set_backlash_half(values["backlash_half_rad"])


def known_case(item: tuple[str, tuple[str, ...], float]) -> dict:
    """The hybrid row of one case told ``know`` at ``at_s`` (a dask task)."""
    from driveline_rt.offline.replay import replay_frames

    case, know, at_s = item
    path = Path(case)
    values = known_values(path)
    truth, log, period_s, rt = simulated_case(path)
    pl = rt.pipeline("hybrid")
    told = [False]

    def on_tick(t_s: float, _out: ObserverOutputs | None) -> None:
        if not told[0] and t_s >= at_s:
            tell(pl.observer, values, know)
            told[0] = True

    if at_s <= 0.0:
        on_tick(0.0, None)
    res = replay_frames(log, pl, period_s, on_tick=on_tick)
    return dict(_case_facts(path), estimator="hybrid", error="", **case_figures(res.rows, truth))


def _options(ap: argparse.ArgumentParser) -> None:
    def names(text: str) -> tuple[str, ...]:
        got = tuple(s.strip() for s in text.split(",") if s.strip())
        bad = [s for s in got if s not in KNOWABLE]
        if not got or bad:
            raise argparse.ArgumentTypeError(
                f"{text!r}: give one or more of {', '.join(KNOWABLE)}, comma-separated")
        return tuple(dict.fromkeys(got))

    def seconds(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v >= 0.0):
            raise argparse.ArgumentTypeError(
                f"must be a finite number of seconds ≥ 0, not {text!r}")
        return v

    ap.add_argument("--know", type=names, required=True,
                    help=f"what the observer is told: {', '.join(KNOWABLE)} (comma-separated)")
    ap.add_argument("--at", type=seconds, default=0.0,
                    help="seconds into each case at which it is told (default 0)")


def main(argv: list[str] | None = None) -> int:
    parsed = campaign_args(argv, __doc__.split("\n\n")[0], _options)
    if parsed is None:
        return 2
    args, cases, base = parsed
    name = "_".join(args.know) + (f"_at_{args.at:g}s" if args.at else "")
    d = args.campaign / "known" / name
    if not make_dirs(d):
        return 2
    items = [(str(p.resolve()), args.know, args.at) for p, _, _ in cases]
    with open_client(None, args.workers) as client:
        rows = run_tasks(client, known_case, items)
    for r, (p, _, _) in zip(rows, cases, strict=True):
        r["scenario"] = str(p)  # named by the scenario as the campaign ran it
    told = [r for r in base if r["estimator"] != "hybrid"] + rows
    write_results(told, d / "results.csv")
    print_figures({"campaign": summarise(base), name: summarise(told)}, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

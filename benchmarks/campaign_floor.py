"""The EEC1 floor of a campaign: what no estimator working from these signals can avoid.

In contact, an EEC1 torque error ε (claimed − true = bias + scale · true) and a road slope are
one unknown: the engine side's balance gives ``i (u − ε − b ω − J ω̇)`` for the shaft torque,
the wheel side explains any of it with a slope, and the twist is the integral of the speeds
from an unknown start. Only where the truth carries no torque through the driveline (in its
backlash, or declutched while an AMT shifts) does the engine's own balance show ε. Before the
first such moment a case's truck and its twin with ε → −ε (and the slope shifted to match)
send the same frames, while their shaft torques differ by 2 i ε.

So the floor estimator here knows everything but ε, guesses 0 for it (the mean of the
campaign's symmetric draw) until the truth first reveals it, and knows it exactly from then
on. Its error is ``i ε`` on the engaged ticks before the first reveal, 0 elsewhere; the RMS over
the engaged ticks from 2 s on, in % of the case's peak, is the case's floor. Generous to the
estimator: a real one learns ε only over a stay, and one stay at one torque does not split
bias from scale.

Two figures for the issue's p95 target: the floor's own p95 (what an estimator that guesses
no better than the prior's mean has, in expectation) and, as a strict bound, the floor's p90:
of a case and its twin, one has at least the case's floor, so at least half the cases whose
floor is beyond x have an RMS beyond x, and the RMS's p95 is at least the floor's p90 (as far
as the twin is as likely a draw). Prints them with the campaign's own hybrid figures and its
worst cases' floors, as JSON (``--json``) or a table.

    driveline-rt campaign --n 200 --seed 2026 --out /tmp/c200 --duration 12
    python benchmarks/campaign_floor.py /tmp/c200 --workers 2      # 7-11 min on 2 busy cores
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from campaign_budget import campaign_args, eec1_error  # noqa: E402

from driveline_rt.analysis.executor import open_client, run_tasks  # noqa: E402
from driveline_rt.offline.evaluate import SKIP_S  # noqa: E402

#: The worst cases of the campaign whose floors are printed beside their RMS
N_WORST = 10


def eec1_floor_error(t_s: np.ndarray, engine_torque_nm: np.ndarray, gear: np.ndarray,
                     in_backlash: np.ndarray, engaged: np.ndarray, total_ratios: list[float],
                     bias_nm: float, scale: float) -> tuple[np.ndarray, float]:
    """The floor estimator's shaft-torque error per truth sample (N m; NaN where the driveline
    is not engaged) and the time of the first reveal (inf if none)."""
    reveal = (in_backlash.astype(bool) | ~engaged.astype(bool)) & (t_s > 0.0)
    first = np.flatnonzero(reveal)
    t_reveal = float(t_s[first[0]]) if len(first) else math.inf
    g = gear.astype(int)
    ratio = np.array([math.nan, *total_ratios])[np.clip(g, 0, len(total_ratios))]
    err = np.where(t_s < t_reveal, ratio * (bias_nm + scale * engine_torque_nm), 0.0)
    err[~engaged.astype(bool) | (g < 1)] = math.nan
    return err, t_reveal


def floor_figures(t_s: np.ndarray, shaft_torque_nm: np.ndarray, err: np.ndarray) -> float:
    """The floor: RMS of ``err`` over the engaged samples from ``SKIP_S`` on, % of the peak."""
    late = t_s >= SKIP_S
    sel = late & np.isfinite(err)
    peak = float(np.max(np.abs(shaft_torque_nm[late]))) if late.any() else math.nan
    if not sel.any() or not peak > 0.0:
        return math.nan
    return 100.0 * float(np.sqrt(np.mean(err[sel] ** 2))) / peak


def case_floor(path: str) -> dict:
    """One campaign scenario simulated and its floor (a dask task)."""
    from driveline_rt.offline.plant.scenario import load_scenario

    ls = load_scenario(Path(path))
    trace = ls.simulate()
    p = ls.params
    ratios = [p.total_ratio(k) for k in range(1, p.n_gears + 1)]
    t = np.asarray(trace.t_s)
    err, t_reveal = eec1_floor_error(
        t, np.asarray(trace.engine_torque_nm), np.asarray(trace.gear),
        np.asarray(trace.in_backlash), np.asarray(trace.driveline_engaged), ratios,
        *eec1_error(ls))
    return {"case": Path(path).stem,
            "floor_rms_pct": floor_figures(t, np.asarray(trace.shaft_torque_nm), err),
            "first_reveal_s": t_reveal}


def _failed(path: str, exc: BaseException) -> dict:
    return {"case": Path(path).stem, "floor_rms_pct": math.nan, "first_reveal_s": math.nan,
            "error": f"{type(exc).__name__}: {exc}"}


def summary(floors: list[dict], rows: list[dict]) -> dict:
    """The floor's percentiles, the campaign's hybrid figures, and its worst cases' floors."""
    f = np.array([r["floor_rms_pct"] for r in floors], dtype=float)
    f = f[np.isfinite(f)]
    hyb = {r["case"]: r.get("torque_rms_pct_of_peak") for r in rows
           if r.get("estimator") == "hybrid" and not r.get("error")}
    h = np.array([v for v in hyb.values() if v is not None], dtype=float)
    by_case = {r["case"]: r for r in floors}
    worst = sorted((c for c, v in hyb.items() if v is not None), key=lambda c: -hyb[c])
    out = {"n": len(f), "failed": sum(1 for r in floors if r.get("error")),
           "floor_rms_pct_p50": float(np.percentile(f, 50)),
           "floor_rms_pct_p90": float(np.percentile(f, 90)),
           "floor_rms_pct_p95": float(np.percentile(f, 95)),
           "floor_rms_pct_max": float(np.max(f)),
           "no_reveal_share": float(np.mean([r["first_reveal_s"] == math.inf
                                             for r in floors])),
           "hybrid_rms_pct_p50": float(np.percentile(h, 50)) if len(h) else None,
           "hybrid_rms_pct_p95": float(np.percentile(h, 95)) if len(h) else None,
           "worst_cases": [{"case": c, "hybrid_rms_pct": hyb[c],
                            "floor_rms_pct": by_case[c]["floor_rms_pct"],
                            "first_reveal_s": by_case[c]["first_reveal_s"]}
                           for c in worst[:N_WORST] if c in by_case]}
    return out


def print_summary(out: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(out, indent=1))
        return
    print("| figure | value |\n| --- | ---: |")
    for k, v in out.items():
        if k != "worst_cases":
            print(f"| {k} | {'–' if v is None else f'{v:.3g}'} |")
    print("\n| worst case | hybrid | floor | first reveal (s) |\n| --- | ---: | ---: | ---: |")
    for w in out["worst_cases"]:
        print(f"| {w['case']} | {w['hybrid_rms_pct']:.2f} | {w['floor_rms_pct']:.2f} | "
              f"{w['first_reveal_s']:.2f} |")


def main(argv: list[str] | None = None) -> int:
    parsed = campaign_args(argv, __doc__.split("\n\n")[0])
    if parsed is None:
        return 2
    args, cases, rows = parsed
    with open_client(None, args.workers) as client:
        floors = run_tasks(client, case_floor, [str(p.resolve()) for p, _, _ in cases],
                           error_row=_failed)
    print_summary(summary(floors, rows), args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

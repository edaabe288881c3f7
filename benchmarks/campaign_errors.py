"""Where a campaign's hybrid error sits: each valid tick's squared error by what truth and
model were doing, and how much of it the EEC1 torque error the observer had left explains.

Classes of a case's valid ticks from ``SKIP_S`` on (truth: its ``in_backlash``; model: the
published mode):

- ``before_reveal``: both in contact, before the truth's first backlash or declutched tick
  (``campaign_floor.py``: no estimator can know the EEC1 error ε there);
- ``after_recontact``: both in contact, within ``RECONTACT_S`` of the truth regaining contact
  (or engaging) after the first reveal;
- ``after_steady``: both in contact, the rest after the first reveal;
- ``model_gap_truth_contact``, ``model_contact_truth_gap``, ``both_gap``.

In contact the EEC1 error the observer had left, ``ε_left = (claimed (1 − s) − β) − true`` with
the β and s it published on that tick, is a shaft torque error ``i ε_left``; its share of a
class is printed beside it. Per class: its share of all the squared error (each case's mean
square in % of its peak, summed over the cases) and the hybrid RMS percentiles without it;
and the percentiles with ``i ε_left`` taken out of every contact tick: what the observer would
reach knowing the EEC1 error. ``eec1_left_ratio`` is the regression of ε_left on ε over the
``after_steady`` ticks: the share of the error still there after the truth showed it.

    driveline-rt campaign --n 200 --seed 2026 --out /tmp/c200 --duration 12
    python benchmarks/campaign_errors.py /tmp/c200 --workers 2      # 4-8 min on 2 cores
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
from driveline_rt.offline.evaluate import SKIP_S, truth_at  # noqa: E402
from driveline_rt.offline.replay import EST_HEADER  # noqa: E402
from driveline_rt.signals import Mode  # noqa: E402

#: The truth's first ticks back in contact whose error is the re-contact's (s)
RECONTACT_S = 0.3
CLASSES = ("before_reveal", "after_recontact", "after_steady", "model_gap_truth_contact",
           "model_contact_truth_gap", "both_gap")


def tick_classes(te: np.ndarray, model_gap: np.ndarray, truth: dict[str, np.ndarray]
                 ) -> dict[str, np.ndarray]:
    """A boolean mask per class over the estimate's ticks (module docstring)."""
    tt = truth["t_s"]
    free = truth["in_backlash"].astype(bool) | ~truth["driveline_engaged"].astype(bool)
    shown = np.flatnonzero(free & (tt > 0.0))
    t_reveal = tt[shown[0]] if len(shown) else math.inf
    last_free = np.maximum.accumulate(np.where(free, tt, -math.inf))
    since = te - truth_at(te, tt, last_free)
    truth_gap = truth_at(te, tt, free)
    both = ~model_gap & ~truth_gap
    after = te >= t_reveal
    return {"before_reveal": both & ~after,
            "after_recontact": both & after & (since < RECONTACT_S),
            "after_steady": both & after & (since >= RECONTACT_S),
            "model_gap_truth_contact": model_gap & ~truth_gap,
            "model_contact_truth_gap": ~model_gap & truth_gap,
            "both_gap": model_gap & truth_gap}


def case_errors(te: np.ndarray, est: dict[str, np.ndarray], truth: dict[str, np.ndarray],
                claimed_nm: np.ndarray, ratios: np.ndarray, bias_nm: float, scale: float
                ) -> dict[str, float]:
    """Mean squared error per class (% of peak, squared, over the case's valid ticks) and its
    EEC1 part; ``ratios`` indexed by gear (0: NaN)."""
    tt = truth["t_s"]
    late = tt >= SKIP_S
    peak = float(np.max(np.abs(truth["shaft_torque_nm"][late]))) if late.any() else math.nan
    sel = est["valid"].astype(bool) & np.isfinite(est["shaft_torque_nm"]) & (te >= SKIP_S)
    n = int(sel.sum())
    if not n or not peak > 0.0:
        return {"n_ticks": 0}
    err = np.where(sel, est["shaft_torque_nm"] - np.interp(te, tt, truth["shaft_torque_nm"]), 0.0)
    true_nm = (claimed_nm - bias_nm) / (1.0 + scale)
    left = claimed_nm * (1.0 - est["torque_scale_est"]) - est["torque_offset_nm_est"] - true_nm
    gear = truth_at(te, tt, truth["gear"].astype(int)).clip(0, len(ratios) - 1)
    eec1 = np.nan_to_num(ratios[gear] * left)
    masks = tick_classes(te, est["mode"] == Mode.BACKLASH, truth)
    norm = 1e4 / (n * peak * peak)
    out: dict[str, float] = {"n_ticks": n, "total": float(np.sum(err ** 2)) * norm}
    contact = np.zeros_like(sel)
    for name, m in masks.items():
        m = m & sel
        out[name] = float(np.sum(err[m] ** 2)) * norm
        if name in ("before_reveal", "after_recontact", "after_steady"):
            out[name + "_eec1"] = float(np.sum(eec1[m] ** 2)) * norm
            contact |= m
    out["without_eec1"] = float(np.sum(np.where(contact, err - eec1, err) ** 2)) * norm
    st = masks["after_steady"] & sel
    eps = claimed_nm - true_nm
    out["eps_left_x_eps"] = float(np.sum(left[st] * eps[st]))
    out["eps_x_eps"] = float(np.sum(eps[st] ** 2))
    return out


def case_run(path: str) -> dict:
    """One campaign scenario simulated, replayed by the hybrid and its error split (a task)."""
    from driveline_rt.analysis.campaign import _estimate_columns, simulated_case
    from driveline_rt.offline.plant.scenario import load_scenario
    from driveline_rt.offline.replay import replay_frames

    truth, log, period_s, rt = simulated_case(Path(path))
    ls = load_scenario(Path(path))  # the truth's EEC1 error and ratios (no second simulation)
    p = ls.params
    pl = rt.pipeline("hybrid")
    claimed: list[float] = []
    res = replay_frames(log, pl, period_s,
                        on_tick=lambda _t, _out: claimed.append(pl.inputs.engine_torque_nm))
    est = _estimate_columns(res.rows)
    cols = list(zip(*res.rows, strict=True))
    for name in ("torque_offset_nm_est", "torque_scale_est"):
        est[name] = np.asarray(cols[EST_HEADER.index(name)], dtype=float)
    ratios = np.array([math.nan] + [p.total_ratio(k) for k in range(1, p.n_gears + 1)])
    out = case_errors(est["t_s"], est, truth, np.asarray(claimed), ratios, *eec1_error(ls))
    return {"case": Path(path).stem, **out}


def _failed(path: str, exc: BaseException) -> dict:
    return {"case": Path(path).stem, "n_ticks": 0, "error": f"{type(exc).__name__}: {exc}"}


def _pcts(ms: np.ndarray) -> dict[str, float]:
    r = np.sqrt(np.clip(ms, 0.0, None))
    return {f"p{q}": float(np.percentile(r, q)) for q in (50, 90, 95)}


def summary(cases: list[dict]) -> dict:
    """The shares and percentiles of the module docstring over the cases that ran."""
    ok = [c for c in cases if c.get("n_ticks")]
    tot = np.array([c["total"] for c in ok])
    out: dict = {"n": len(ok), "failed": sum(1 for c in cases if c.get("error")),
                 "hybrid_rms_pct": _pcts(tot)}
    s = float(tot.sum())
    for name in CLASSES:
        v = np.array([c[name] for c in ok])
        row = {"share": float(v.sum()) / s, "without": _pcts(tot - v)}
        if name + "_eec1" in ok[0]:
            e = float(sum(c[name + "_eec1"] for c in ok))
            row["eec1_share_of_class"] = e / float(v.sum()) if v.sum() else math.nan
        out[name] = row
    out["without_eec1"] = _pcts(np.array([c["without_eec1"] for c in ok]))
    den = sum(c["eps_x_eps"] for c in ok)
    out["eec1_left_ratio"] = sum(c["eps_left_x_eps"] for c in ok) / den if den else math.nan
    return out


def print_summary(out: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(out, indent=1))
        return
    h = out["hybrid_rms_pct"]
    print(f"{out['n']} cases ({out['failed']} failed), hybrid p50 / p90 / p95 "
          f"{h['p50']:.2f} / {h['p90']:.2f} / {h['p95']:.2f}\n")
    print("| class | share of squared error | EEC1 share of it | p50 / p90 / p95 without it |\n"
          "| --- | ---: | ---: | --- |")
    for name in CLASSES:
        r = out[name]
        w = r["without"]
        e = r.get("eec1_share_of_class")
        print(f"| {name} | {r['share']:.3f} | {'–' if e is None else f'{e:.2f}'} | "
              f"{w['p50']:.2f} / {w['p90']:.2f} / {w['p95']:.2f} |")
    w = out["without_eec1"]
    print(f"\nknowing the EEC1 error in contact: {w['p50']:.2f} / {w['p90']:.2f} / {w['p95']:.2f}"
          f"; eec1_left_ratio {out['eec1_left_ratio']:.2f}")


def main(argv: list[str] | None = None) -> int:
    parsed = campaign_args(argv, __doc__.split("\n\n")[0])
    if parsed is None:
        return 2
    args, cases, _ = parsed
    with open_client(None, args.workers) as client:
        rows = run_tasks(client, case_run, [str(p.resolve()) for p, _, _ in cases],
                         error_row=_failed)
    print_summary(summary(rows), args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

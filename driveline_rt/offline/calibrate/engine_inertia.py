"""The engine's inertia from an AMT's neutrals: the engine turning free while it synchronises.

While ETC1 says 'shift in process' and 'driveline disengaged' (the sampler's ``clutch_open``)
and a gear engages after, the engine is alone: ``J ω̇ = u − b ω − β``, with ``u`` the claimed
torque, ``b`` the file's engine loss and ``β`` the EEC1 offset found at idle. Over one such run
the engine speed is then a straight line in ``∫(u − b ω − β) dt`` of slope 1/J; the runs are
pooled with an intercept each. The observer's free-engine learner reads EEC1's error off the
same balance with this J, so a J that is the truck's (a flywheel variant, the fan clutch's
usual state) is what lets it learn there. EEC1's scale error is not separated: at an upshift's
−250 N m, 3 % of it is some 1 % of J ω̇.
"""

from __future__ import annotations

import numpy as np

from driveline_rt.offline.calibrate.estimate import Estimate
from driveline_rt.offline.calibrate.signals import LogSignals, runs
from driveline_rt.params import VehicleParams

#: A free run shorter than this (s) is left out: too few engine speeds to fit.
MIN_RUN_S = 0.1
#: The run's first ticks are left out: the clutch still slips while ETC1 already says
#: 'disengaged' (the truth's own balance is tens of N m off there), ...
SKIP_START_S = 0.03
#: ... and its last share: the clutch closing again, still flagged, adds its torque.
KEEP_SHARE = 0.7
#: Less than this change of engine speed over the kept part of every run says nothing (rad/s).
MIN_SPEED_CHANGE_RAD_S = 10.0
#: Only a run that a gear engages within this (s) after is one: a synchronisation. A shift into
#: neutral closes the clutch again on the free input shaft, whose inertia (5 % of the engine's
#: in the shipped file) then turns with the engine while ETC1 may still say 'shift in process'
#: (the shortened calibration drive: 5.57 kg m² there, 5.17 from its two upshifts, truth 5.15).
GEAR_AFTER_S = 0.5


def _run_points(sig: LogSignals, a: int, b: int, b_e: float, bias_nm: float
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """The kept engine speeds of the free run ``[a, b)`` and the balance's integral at them."""
    w = sig.engine_speed_rad_s[a:b]
    v = sig.engine_torque_nm[a:b] - b_e * w - bias_nm
    integral = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * sig.period_s)))
    k = np.arange(b - a)
    keep = ((k >= round(SKIP_START_S / sig.period_s)) & (k < KEEP_SHARE * (b - a))
            & sig.engine_speed_new[a:b])
    if keep.sum() < 3 or np.ptp(w[keep]) < MIN_SPEED_CHANGE_RAD_S:
        return None
    return integral[keep], w[keep]


def identify_engine_inertia(signals: list[LogSignals], base: VehicleParams,
                            bias_nm: float | None) -> Estimate:
    """J of the engine (kg m²) from every free-engine run of the logs; ``bias_nm`` the EEC1
    offset at idle (None: taken as 0, and said so)."""
    b_e = base.losses_nm_s_rad.engine
    xs, ys, per_run, segs = [], [], [], []
    for sig in signals:
        ok = (sig.clutch_open & np.isfinite(sig.engine_speed_rad_s)
              & np.isfinite(sig.engine_torque_nm))
        after = round(GEAR_AFTER_S / sig.period_s)
        for a, b in runs(ok, round(MIN_RUN_S / sig.period_s)):
            if not (sig.gear[b:b + after] > 0).any():
                continue
            pts = _run_points(sig, a, b, b_e, bias_nm or 0.0)
            if pts is None:
                continue
            x, y = pts[0] - pts[0].mean(), pts[1] - pts[1].mean()
            xs.append(x)
            ys.append(y)
            slope = float(x @ y / (x @ x))
            per_run.append(1.0 / slope if slope > 0.0 else float("nan"))
            segs.append((float(sig.t_s[a]), float(sig.t_s[b - 1]), per_run[-1]))
    if not xs:
        return Estimate.not_found(
            f"no AMT neutral with the engine free (ETC1 'shift in process' and 'driveline "
            f"disengaged') of {MIN_RUN_S:.1f} s or more whose engine speed moved by "
            f"{MIN_SPEED_CHANGE_RAD_S:.0f} rad/s")
    x, y = np.concatenate(xs), np.concatenate(ys)
    sxx = float(x @ x)
    slope = float(x @ y) / sxx
    if slope <= 0.0:
        return Estimate.not_found("the free engine's speed does not follow its torque balance "
                                  "(a converter, or the flags mean something else here)")
    dof = max(len(x) - len(xs) - 1, 1)
    resid = y - slope * x
    se_slope = float(np.sqrt(resid @ resid / dof / sxx))
    notes = [f"from {len(xs)} free-engine runs (AMT neutrals), against the file's engine loss "
             f"b_e = {b_e} N m s/rad"]
    notes.append(f"EEC1 offset {bias_nm:+.1f} N m from idle taken out" if bias_nm is not None
                 else "no EEC1 offset known (no idle): taken as 0")
    return Estimate(1.0 / slope, se_slope / slope ** 2, len(xs), notes=notes,
                    detail={"segments": segs})

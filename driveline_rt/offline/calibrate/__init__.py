"""Calibration of a vehicle file from a truck's own CAN logs (``driveline-rt calibrate``).

Pure functions over decoded signal arrays (:mod:`.signals` decodes a log with the service's own
decoder), one module per group of estimates: :mod:`.speed_ratio` (rolling radius, gear
ratios), :mod:`.torque_bias` (EEC1 offset at idle), :mod:`.engine_inertia` (the engine's
inertia from an AMT's neutrals), :mod:`.mass` (mass, road load, the bias from traction),
:mod:`.mode1` (first mode, stiffness factor), :mod:`.backlash`. They run in
that order, each using what the earlier ones found; what a log cannot support is reported as
missing with the reason, never filled in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from driveline_rt.errors import DrivelineError
from driveline_rt.offline.calibrate.backlash import identify_backlash
from driveline_rt.offline.calibrate.engine_inertia import identify_engine_inertia
from driveline_rt.offline.calibrate.estimate import Estimate
from driveline_rt.offline.calibrate.mass import identify_mass, identify_road_load
from driveline_rt.offline.calibrate.mode1 import identify_mode1
from driveline_rt.offline.calibrate.signals import LogSignals
from driveline_rt.offline.calibrate.speed_ratio import identify_radius, speed_ratios
from driveline_rt.offline.calibrate.torque_bias import identify_bias_at_idle
from driveline_rt.params import VehicleParams

#: The JSON keys of ``calibrate --json``, in report order.
KEYS = ("wheel_radius_m", "gear_ratio_errors", "mass_kg", "rolling_resistance", "drag_area_m2",
        "mode1_hz", "stiffness_scale", "backlash_half_rad", "torque_bias_nm",
        "engine_inertia_kg_m2")


@dataclass
class CalibrationResult:
    estimates: dict[str, Estimate]
    base: VehicleParams
    calibrated: VehicleParams
    sources: list[str] = field(default_factory=list)
    duration_s: float = 0.0

    @property
    def missing(self) -> dict[str, str]:
        return {k: e.missing or "" for k, e in self.estimates.items() if not e.ok}

    def to_json(self) -> dict:
        out = {k: self.estimates[k].to_json() for k in KEYS}
        out["logs"] = list(self.sources)
        out["log_duration_s"] = self.duration_s
        return out


def apply_estimates(base: VehicleParams, est: dict[str, Estimate]) -> VehicleParams:
    """``base`` with every identified value of the vehicle file replaced."""
    data = base.model_dump()
    if est["wheel_radius_m"].ok:
        data["vehicle"]["wheel_radius_m"] = est["wheel_radius_m"].value
    if est["mass_kg"].ok:
        data["vehicle"]["mass_kg"] = est["mass_kg"].value
    if est["rolling_resistance"].ok and est["rolling_resistance"].value > 0.0:
        data["vehicle"]["rolling_resistance"] = est["rolling_resistance"].value
    if est["drag_area_m2"].ok:
        data["vehicle"]["drag_area_m2"] = est["drag_area_m2"].value
    if est["stiffness_scale"].ok:
        s = est["stiffness_scale"].value
        data["stiffness_nm_rad"] = {k: v * s for k, v in data["stiffness_nm_rad"].items()}
        data["clutch_damper"]["torque_nm"] = [v * s for v in data["clutch_damper"]["torque_nm"]]
    if est["engine_inertia_kg_m2"].ok:
        data["inertias_kg_m2"]["engine"] = est["engine_inertia_kg_m2"].value
    if est["backlash_half_rad"].ok and est["backlash_half_rad"].value > 0.0:
        data["backlash"]["half_rad"] = est["backlash_half_rad"].value
    errs = est["gear_ratio_errors"]
    if errs.ok:
        outliers = set(errs.detail.get("outlier_gears", ()))
        ratios = list(data["transmission"]["gear_ratios"])
        for g in outliers:  # only a gear that disagrees with the others is corrected
            ratios[g - 1] = ratios[g - 1] * (1.0 + errs.value[g])
        data["transmission"]["gear_ratios"] = ratios
    return VehicleParams.model_validate(data)


def _partial(base: VehicleParams, est: dict[str, Estimate]) -> VehicleParams:
    full = {k: est.get(k, Estimate.not_found("not yet")) for k in KEYS}
    return apply_estimates(base, full)


def calibrate(signals: list[LogSignals], base: VehicleParams) -> CalibrationResult:
    """Every estimate from the decoded logs, and ``base`` with them applied."""
    est: dict[str, Estimate] = {}
    est["wheel_radius_m"], est["gear_ratio_errors"] = identify_radius(signals, base)
    r = est["wheel_radius_m"].value if est["wheel_radius_m"].ok else base.vehicle.wheel_radius_m
    ratios = _bus_ratios(signals, base, r)
    bias = identify_bias_at_idle(signals, base)
    est["engine_inertia_kg_m2"] = identify_engine_inertia(signals, base,
                                                          bias.value if bias.ok else None)
    est["mass_kg"], bias_motion = identify_mass(signals, base.model_copy(), r, ratios,
                                                bias.value if bias.ok else None)
    est["torque_bias_nm"] = bias if bias.ok or bias_motion is None else bias_motion
    if not est["torque_bias_nm"].ok and bias_motion is not None:
        est["torque_bias_nm"] = Estimate.not_found(f"{bias.missing}; {bias_motion.missing}")
    m = est["mass_kg"].value if est["mass_kg"].ok else base.vehicle.mass_kg
    est["rolling_resistance"], est["drag_area_m2"] = identify_road_load(signals, base, r, m)
    p1 = _partial(base, est)
    est["mode1_hz"], est["stiffness_scale"] = identify_mode1(signals, p1)
    p2 = _partial(base, est)
    b = est["torque_bias_nm"].value if est["torque_bias_nm"].ok else 0.0
    est["backlash_half_rad"] = identify_backlash(signals, p2, r, ratios, b)
    est = {k: est[k] for k in KEYS}
    return CalibrationResult(est, base, apply_estimates(base, est),
                             [s.source for s in signals],
                             float(sum(s.duration_s for s in signals)))


def _bus_ratios(signals: list[LogSignals], base: VehicleParams, r: float) -> dict[int, float]:
    """``ω_e/ω_w,bus`` per gear: measured where the logs had steady driving in it, else what
    the file's ratio and the radius ``r`` predict (the twist fits absorb a small error)."""
    pooled: dict[int, list[float]] = {}
    for sig in signals:
        for g, d in speed_ratios(sig, base.engine.reference_torque_nm).items():
            pooled.setdefault(g, []).append(d["ratio"])
    out = {g: base.total_ratio(g) * base.vehicle.wheel_radius_m / r
           for g in range(1, base.n_gears + 1)}
    out.update({g: float(sum(v) / len(v)) for g, v in pooled.items() if g in out})
    return out


def supported_estimates(signals: list[LogSignals], base: VehicleParams
                        ) -> dict[str, str | None]:
    """For ``check --log``: each estimate's key → None if the logs support it, else what they
    lack. Runs the identification itself, so "supported" means it gave a value."""
    res = calibrate(signals, base)
    return {k: (None if e.ok else e.missing) for k, e in res.estimates.items()}


class CalibrationError(DrivelineError):
    """The logs support no estimate at all: nothing is written, nothing is made up."""


def message_periods(signals: list[LogSignals]) -> tuple[float, float]:
    """Nominal periods (s) of the engine-speed and wheel-speed messages in the logs, for the
    gain-table design: the median spacing of fresh samples, to the J1939 rates 10/20/100 ms."""
    import numpy as np

    def period(flags: str) -> float:
        gaps = [np.diff(s.t_s[getattr(s, flags)]) for s in signals]
        gaps = np.concatenate([g for g in gaps if len(g)]) if any(len(g) for g in gaps) else []
        if len(gaps) == 0:
            return 0.01
        med = float(np.median(gaps))
        return min((0.01, 0.02, 0.05, 0.1), key=lambda p: abs(np.log(med / p)))

    return period("engine_speed_new"), period("wheel_speed_new")


def support_lines(log_path, cfg, base: VehicleParams) -> list[str]:
    """``check --log``'s report of which calibration estimates the log can support."""
    from driveline_rt.offline.calibrate.signals import decode_log

    sig = decode_log(log_path, cfg, base.vehicle.wheel_radius_m, skip_bad_lines=True)
    support = supported_estimates([sig], base)
    ok = [k for k, why in support.items() if why is None]
    lines = [f"calibration: this log supports {len(ok)} of {len(support)} estimates of "
             f"`driveline-rt calibrate`" + (f": {', '.join(ok)}" if ok else "")]
    lines += [f"  missing {k}: {why}" for k, why in support.items() if why is not None]
    return lines

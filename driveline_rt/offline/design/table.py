"""Gain tables: the offline design of every gear × mode, written to one JSON file with provenance.

The runtime reads only this file (plus the CAN mapping): matrices are precomputed here so a loop
tick does no design work. A table carries the hash of the vehicle parameters and the design
settings it was made from; loading it for another vehicle or loop period is refused.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np
import scipy.linalg

from driveline_rt import __version__
from driveline_rt.offline.design.gains import (
    SUBSETS,
    measurement_pattern,
    pad_gain,
    periodic_kalman,
    transient_gains,
    van_loan_q,
    zoh,
)
from driveline_rt.offline.design.observability import minimal_realisation, observable_states
from driveline_rt.offline.model import two_mass as tm
from driveline_rt.onboard.gain_table import (
    FORMAT,
    DesignSettings,
    GainTable,
    GearTable,
    ModeTable,
)
from driveline_rt.params import VehicleParams

_SIG_DIGITS = 15  # rounding on write makes the file reproducible across BLAS builds


def design_hash(params: VehicleParams, settings: DesignSettings) -> str:
    payload = json.dumps({"vehicle": params.content_hash(), "settings": settings.as_dict()},
                         sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()


def default_settings(params: VehicleParams) -> DesignSettings:
    return DesignSettings(period_s=params.observer.period_s)


def delayed_output(A: np.ndarray, B: np.ndarray, C: np.ndarray,
                   delays_s: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Output matrices of measurements taken ``delays_s[j]`` (per output) before the tick,
    in terms of the tick's state.

    With the input ``u`` held over the interval,
    ``x(t_k) = e^{A a} x(t_k − a) + Γ(a) u``, ``Γ(a) = ∫₀ᵃ e^{Aσ} dσ B``, so row ``j`` is

    .. math:: y_j = C_j x(t_k − a_j) = C_j e^{−A a_j} x(t_k) − C_j e^{−A a_j} Γ(a_j) u
    """
    Cd = C.astype(float).copy()
    Dd = np.zeros((C.shape[0], B.shape[1]))
    for j, a in enumerate(delays_s):
        if a > 0.0:
            back = np.linalg.inv(scipy.linalg.expm(A * a))
            _, gamma = zoh(A, B, a)
            Cd[j] = C[j] @ back
            Dd[j] = -C[j] @ back @ gamma
    return Cd, Dd


def _design_mode(p: tm.TwoMassParams, mode: str, params: VehicleParams,
                 settings: DesignSettings) -> ModeTable:
    A = tm.a_contact(p) if mode == "contact" else tm.a_backlash(p)
    B = tm.b_matrix(p)
    C, D = delayed_output(A, B, tm.c_measured(p, mode), settings.delays_s)
    tuning = getattr(params.observer, mode)
    red = minimal_realisation(mode, A, B, C)
    Ad_r, _ = zoh(red.A, red.B, settings.period_s)
    Qc = np.diag([tuning.q_diag[i] for i in red.kept])
    Qd = van_loan_q(red.A, Qc, settings.period_s)
    R = np.diag(tuning.r_diag)
    pattern = measurement_pattern(settings.period_s, settings.engine_speed_period_s,
                                  settings.wheel_speed_period_s)
    kd = periodic_kalman(Ad_r, red.C, Qd, R, pattern)
    Ad, Bd = zoh(A, B, settings.period_s)
    gains = {name: pad_gain(kd.gains[name], red.kept, tm.N_STATES) for name in SUBSETS}
    transient: tuple = ()
    if mode == "contact":
        P0 = kd.P_prior + np.diag([initial_variance(p, params)[i] for i in red.kept])
        n_ticks = round(settings.transient_s / settings.period_s)
        transient = tuple(
            {name: pad_gain(k, red.kept, tm.N_STATES) for name, k in step.items()}
            for step in transient_gains(Ad_r, red.C, Qd, R, pattern, P0, n_ticks))
    return ModeTable(Ad=Ad, Bd=Bd, C=C, D=D, gains=gains, observable_states=observable_states(A, C),
                     spectral_radius=kd.spectral_radius,
                     periodic_spectral_radius=kd.periodic_spectral_radius, transient=transient)


def initial_variance(p: tm.TwoMassParams, params: VehicleParams) -> np.ndarray:
    """How far the state the observer starts from after a gear engages may be off (variance,
    per state), added to the steady-state covariance to start the transient gains.

    The start is the measured speeds and the quasi-static twist of ``u·i``; a gear engages with
    the first driveline mode ringing, up to ~70 % of the reference torque × i away from ``u·i``
    (measured on the 1→6 upshift), so the twist is given half the reference torque's twist as
    its standard deviation; the speeds a few measurement noises; the slope is kept and known.
    """
    twist = 0.5 * params.engine.reference_torque_nm * p.i_total / p.k_drivel
    return np.array([0.5**2, 0.1**2, twist**2, 0.0, 0.0, 0.0])


def design_table(params: VehicleParams, settings: DesignSettings | None = None,
                 created: str | None = None,
                 engine_inertia_rel_sd: float = math.nan) -> GainTable:
    """Design contact and backlash gains for every gear of ``params``; ``engine_inertia_rel_sd``
    how well its engine inertia is known (NaN: not known, e.g. not calibrated)."""
    settings = settings or default_settings(params)
    gears = []
    for g in range(1, params.n_gears + 1):
        p = tm.derive_two_mass(params, g)
        gears.append(GearTable(gear=g, ratio=params.gear_ratio(g), two_mass=p,
                               contact=_design_mode(p, "contact", params, settings),
                               backlash=_design_mode(p, "backlash", params, settings)))
    veh = params.vehicle
    r = veh.wheel_radius_m
    if created is None:
        epoch = os.environ.get("SOURCE_DATE_EPOCH")
        now = (_dt.datetime.fromtimestamp(int(epoch), _dt.timezone.utc) if epoch
               else _dt.datetime.now(_dt.timezone.utc))
        created = now.strftime("%Y-%m-%dT%H:%M:%SZ")
    return GainTable(
        vehicle_name=params.name,
        vehicle_hash=params.content_hash(),
        design_hash=design_hash(params, settings),
        settings=settings,
        final_drive_ratio=params.transmission.final_drive_ratio,
        wheel_radius_m=r,
        resistance_roll_nm=veh.mass_kg * veh.gravity_m_s2 * veh.rolling_resistance * r,
        resistance_drag_nm_s2=0.5 * veh.air_density_kg_m3 * veh.drag_area_m2 * r**3,
        gears=tuple(gears),
        tuning=params.observer.model_dump(mode="json"),
        provenance={"package_version": __version__, "created_utc": created,
                    "tool": "driveline-rt design"},
        engine_inertia_kg_m2=params.inertias_kg_m2.engine,
        engine_loss_nm_s_rad=params.losses_nm_s_rad.engine,
        engine_inertia_rel_sd=engine_inertia_rel_sd,
    )


# -- serialisation ----------------------------------------------------------------------------

def _r(x: float) -> float:
    return float(f"{float(x):.{_SIG_DIGITS}g}")


def _mat(a: np.ndarray) -> list:
    return [[_r(v) for v in row] for row in np.atleast_2d(a)]


def _mode_to_json(m: ModeTable) -> dict:
    return {"Ad": _mat(m.Ad), "Bd": _mat(m.Bd), "C": _mat(m.C), "D": _mat(m.D),
            "gains": {k: _mat(v) for k, v in m.gains.items()},
            "observable_states": m.observable_states,
            "spectral_radius": _r(m.spectral_radius),
            "periodic_spectral_radius": _r(m.periodic_spectral_radius),
            "transient": [{k: _mat(v) for k, v in step.items()} for step in m.transient]}


def table_to_json(t: GainTable) -> dict:
    return {
        "format": FORMAT,
        "vehicle_name": t.vehicle_name,
        "vehicle_hash": t.vehicle_hash,
        "design_hash": t.design_hash,
        "settings": t.settings.as_dict(),
        "final_drive_ratio": t.final_drive_ratio,
        "wheel_radius_m": t.wheel_radius_m,
        "resistance_roll_nm": _r(t.resistance_roll_nm),
        "resistance_drag_nm_s2": _r(t.resistance_drag_nm_s2),
        "engine_inertia_kg_m2": _r(t.engine_inertia_kg_m2),
        "engine_loss_nm_s_rad": _r(t.engine_loss_nm_s_rad),
        # only when known: a table without it is one whose J nobody measured
        **({"engine_inertia_rel_sd": _r(t.engine_inertia_rel_sd)}
           if math.isfinite(t.engine_inertia_rel_sd) else {}),
        "tuning": t.tuning,
        "provenance": t.provenance,
        "gears": [
            {"gear": g.gear, "ratio": g.ratio,
             "two_mass": {k: (_r(v) if isinstance(v, float) else v)
                          for k, v in g.two_mass.__dict__.items()},
             "contact": _mode_to_json(g.contact), "backlash": _mode_to_json(g.backlash)}
            for g in t.gears
        ],
    }


def dumps_table(t: GainTable) -> str:
    return json.dumps(table_to_json(t), indent=1, sort_keys=False) + "\n"


def write_table(t: GainTable, path: str | Path) -> None:
    Path(path).write_text(dumps_table(t), encoding="utf-8")

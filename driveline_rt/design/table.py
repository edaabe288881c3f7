"""Gain tables: the offline design of every gear × mode, written to one JSON file with provenance.

The runtime reads only this file (plus the CAN mapping): matrices are precomputed here so a loop
tick does no design work. A table carries the hash of the vehicle parameters and the design
settings it was made from; loading it for another vehicle or loop period is refused.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg

from .. import __version__
from ..errors import ConfigError, GainTableMismatch
from ..model import two_mass as tm
from ..params import VehicleParams
from .gains import SUBSETS, measurement_pattern, pad_gain, periodic_kalman, van_loan_q, zoh
from .observability import minimal_realisation, observable_states

FORMAT = "driveline-rt-gain-table/2"
MODES = ("contact", "backlash")
_SIG_DIGITS = 15  # rounding on write makes the file reproducible across BLAS builds


@dataclass(frozen=True)
class DesignSettings:
    """What the design assumes about the loop and the bus.

    ``*_delay_s`` is the age of a measurement when the observer uses it. A measurement is used
    on the first tick after it arrived, so its age is uniform over one loop period whatever its
    message period: mean ``period_s/2``, the default for the engine speed. The wheel speed's
    default is 0: back-dating it through the wheel-side model made the slope estimate follow
    the rim's own vibration (the tyre/rim mode the two-mass model lacks) and doubled the slope
    error on the grade profile (benchmarks/accuracy.md).
    """

    period_s: float
    engine_speed_period_s: float = 0.01
    wheel_speed_period_s: float = 0.02
    engine_speed_delay_s: float | None = None
    wheel_speed_delay_s: float = 0.0

    def __post_init__(self) -> None:
        if self.engine_speed_delay_s is None:
            object.__setattr__(self, "engine_speed_delay_s", 0.5 * self.period_s)

    @property
    def delays_s(self) -> tuple[float, float]:
        return (float(self.engine_speed_delay_s), float(self.wheel_speed_delay_s))

    def as_dict(self) -> dict:
        return {"period_s": self.period_s, "engine_speed_period_s": self.engine_speed_period_s,
                "wheel_speed_period_s": self.wheel_speed_period_s,
                "engine_speed_delay_s": self.engine_speed_delay_s,
                "wheel_speed_delay_s": self.wheel_speed_delay_s}


@dataclass(frozen=True)
class ModeTable:
    Ad: np.ndarray  # (6, 6)
    Bd: np.ndarray  # (6, 2)
    C: np.ndarray  # (2, 6) y = C x_k + D u: rim speed, measurements ``delays_s`` old
    D: np.ndarray  # (2, 2)
    gains: dict[str, np.ndarray]  # "both" | "engine" | "wheel" → (6, 2) filter-form gains
    observable_states: int
    spectral_radius: float
    periodic_spectral_radius: float


@dataclass(frozen=True)
class GearTable:
    gear: int
    ratio: float  # i_tr
    two_mass: tm.TwoMassParams
    contact: ModeTable
    backlash: ModeTable

    def mode(self, name: str) -> ModeTable:
        return self.contact if name == "contact" else self.backlash


@dataclass(frozen=True)
class GainTable:
    vehicle_name: str
    vehicle_hash: str
    design_hash: str
    settings: DesignSettings
    final_drive_ratio: float
    wheel_radius_m: float
    resistance_roll_nm: float  # constant rolling-resistance torque at the wheel axle
    resistance_drag_nm_s2: float  # air-drag torque per (rad/s)² of wheel speed
    gears: tuple[GearTable, ...]
    tuning: dict
    provenance: dict

    @property
    def period_s(self) -> float:
        return self.settings.period_s

    @property
    def n_gears(self) -> int:
        return len(self.gears)

    def gear(self, gear: int) -> GearTable:
        return self.gears[gear - 1]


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
    return ModeTable(Ad=Ad, Bd=Bd, C=C, D=D, gains=gains, observable_states=observable_states(A, C),
                     spectral_radius=kd.spectral_radius,
                     periodic_spectral_radius=kd.periodic_spectral_radius)


def design_table(params: VehicleParams, settings: DesignSettings | None = None,
                 created: str | None = None) -> GainTable:
    """Design contact and backlash gains for every gear of ``params``."""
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
            "periodic_spectral_radius": _r(m.periodic_spectral_radius)}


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


def _mode_from_json(d: dict) -> ModeTable:
    return ModeTable(Ad=np.array(d["Ad"]), Bd=np.array(d["Bd"]), C=np.array(d["C"]),
                     D=np.array(d["D"]),
                     gains={k: np.array(v) for k, v in d["gains"].items()},
                     observable_states=int(d["observable_states"]),
                     spectral_radius=float(d["spectral_radius"]),
                     periodic_spectral_radius=float(d["periodic_spectral_radius"]))


def table_from_json(d: dict, source: str = "<string>") -> GainTable:
    if d.get("format") != FORMAT:
        raise ConfigError(f"{source}: format: expected {FORMAT!r}, found {d.get('format')!r}")
    try:
        gears = tuple(
            GearTable(gear=int(g["gear"]), ratio=float(g["ratio"]),
                      two_mass=tm.TwoMassParams(**g["two_mass"]),
                      contact=_mode_from_json(g["contact"]),
                      backlash=_mode_from_json(g["backlash"]))
            for g in d["gears"]
        )
        s = d["settings"]
        return GainTable(
            vehicle_name=d["vehicle_name"], vehicle_hash=d["vehicle_hash"],
            design_hash=d["design_hash"],
            settings=DesignSettings(**s),
            final_drive_ratio=float(d["final_drive_ratio"]),
            wheel_radius_m=float(d["wheel_radius_m"]),
            resistance_roll_nm=float(d["resistance_roll_nm"]),
            resistance_drag_nm_s2=float(d["resistance_drag_nm_s2"]),
            gears=gears, tuning=d["tuning"], provenance=d["provenance"],
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: malformed gain table: {exc!r}") from exc


def load_table(path: str | Path) -> GainTable:
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read gain table: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{p}: not valid JSON: {exc}") from exc
    return table_from_json(data, str(p))


def check_table(t: GainTable, params: VehicleParams, period_s: float | None = None,
                table_source: str = "gain table", vehicle_source: str = "vehicle file") -> None:
    """Refuse a table that was designed for other parameters, another period or gear count."""
    problems = table_problems(t, params, period_s, table_source, vehicle_source)
    if problems:
        raise GainTableMismatch("\n".join(problems))


def table_problems(t: GainTable, params: VehicleParams, period_s: float | None = None,
                   table_source: str = "gain table",
                   vehicle_source: str = "vehicle file") -> list[str]:
    problems = []
    if t.vehicle_hash != params.content_hash():
        problems.append(
            f"{table_source}: vehicle_hash: designed for vehicle {t.vehicle_name!r} "
            f"({t.vehicle_hash[:12]}…), but {vehicle_source} hashes to "
            f"{params.content_hash()[:12]}…; run `driveline-rt design` for this vehicle")
    if t.n_gears != params.n_gears:
        problems.append(f"{table_source}: gears: table has {t.n_gears} gears, "
                        f"{vehicle_source} has {params.n_gears}")
    if period_s is not None and abs(t.period_s - period_s) > 1e-12:
        problems.append(f"{table_source}: settings.period_s: table designed for "
                        f"{t.period_s} s, the service runs at {period_s} s")
    return problems

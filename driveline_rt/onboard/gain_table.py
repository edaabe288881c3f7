"""The gain table as the runtime reads it: the contract between ``design`` and the loop.

A table is one JSON file with, per gear, the discrete contact and backlash models and their
precomputed Kalman gains (``offline/design/table.py`` writes it). It carries the hash of the
vehicle parameters and design settings it was made from; loading it for another vehicle,
loop period or gear count is refused. Only numpy here: the truck never loads the design tools.
"""

from __future__ import annotations

import gc
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from driveline_rt.errors import ConfigError, GainTableMismatch
from driveline_rt.params import VehicleParams

FORMAT = "driveline-rt-gain-table/3"
MODES = ("contact", "backlash")
#: ``engine_inertia_rel_sd``, when known, is a relative standard deviation in (0, this]
ENGINE_INERTIA_REL_SD_MAX = 1.0


@dataclass(frozen=True)
class TwoMassParams:
    """Lumped parameters of the two-mass model of one gear (SI)."""

    gear: int
    i_total: float  # i_tr · i_D
    j_engine_side: float  # J_EngTrDiff, about the engine shaft
    j_wheel_side: float  # J_w + J_tire + m r_w², about the wheel axle
    k_drivel: float  # N m/rad, wheel side
    c_drivel: float  # N m s/rad, wheel side
    b_total: float  # viscous losses reflected to the engine shaft
    b_wheel: float  # linear rolling-resistance term about the wheel axle (c_v part)
    slope_gain: float  # m g r_w: torque per rad of road slope
    alpha: float  # backlash half-size, wheel side: lumped backlash + clutch pre-damper zone
    rim_share: float = 0.0  # β = k_drivel / k_tyres: share of the twist between rim and vehicle
    backlash_half_rad: float = 0.0  # the lumped backlash part of ``alpha`` (the file's)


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
    #: length of the transient gain sequence after a (re-)initialisation; the torque is
    #: claimed once it has run (issue 10: valid within 0.3 s of an engagement)
    transient_s: float = 0.2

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
                "wheel_speed_delay_s": self.wheel_speed_delay_s,
                "transient_s": self.transient_s}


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
    #: contact mode: per tick after a (re-)initialisation, the time-varying gains (same keys as
    #: ``gains``) from a large initial covariance; empty for backlash
    transient: tuple[dict[str, np.ndarray], ...] = ()


@dataclass(frozen=True)
class GearTable:
    gear: int
    ratio: float  # i_tr
    two_mass: TwoMassParams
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
    # the engine alone (mass 1 and its loss): what turns while an AMT synchronises with the
    # clutch open; NaN in a table without them (the observer then does not learn there)
    engine_inertia_kg_m2: float = math.nan
    engine_loss_nm_s_rad: float = math.nan
    # how well that inertia is known (relative 1 sigma): calibrate's, when it identified it;
    # NaN: not known (the observer then assumes the vehicle file's J is a truck's in general)
    engine_inertia_rel_sd: float = math.nan

    @property
    def period_s(self) -> float:
        return self.settings.period_s

    @property
    def engine_speed_noise_var(self) -> float:
        """The engine-speed noise variance (rad²/s²) the contact gains were designed for
        (``tuning.contact.r_diag[0]``): the observer scales its engine side's share by it."""
        return float(self.tuning["contact"]["r_diag"][0])

    @property
    def n_gears(self) -> int:
        return len(self.gears)

    def gear(self, gear: int) -> GearTable:
        return self.gears[gear - 1]




def two_mass_frequency_hz(j1: float, j2: float, k: float) -> float:
    """Closed form of a free two-mass oscillator: ``√(k (J1 + J2) / (J1 J2)) / 2π`` (Hz)."""
    return math.sqrt(k * (j1 + j2) / (j1 * j2)) / (2.0 * math.pi)


def _mode_from_json(d: dict) -> ModeTable:
    def arr(v) -> np.ndarray:
        return np.array(v, dtype=float)

    return ModeTable(Ad=arr(d["Ad"]), Bd=arr(d["Bd"]), C=arr(d["C"]), D=arr(d["D"]),
                     gains={k: arr(v) for k, v in d["gains"].items()},
                     observable_states=int(d["observable_states"]),
                     spectral_radius=float(d["spectral_radius"]),
                     periodic_spectral_radius=float(d["periodic_spectral_radius"]),
                     transient=tuple({k: np.array(v) for k, v in step.items()}
                                     for step in d.get("transient", ())))


def table_from_json(d: dict, source: str = "<string>") -> GainTable:
    if d.get("format") != FORMAT:
        raise ConfigError(f"{source}: format: expected {FORMAT!r}, found {d.get('format')!r}")
    try:
        gears = tuple(
            GearTable(gear=int(g["gear"]), ratio=float(g["ratio"]),
                      two_mass=TwoMassParams(**g["two_mass"]),
                      contact=_mode_from_json(g["contact"]),
                      backlash=_mode_from_json(g["backlash"]))
            for g in d["gears"]
        )
        s = d["settings"]
        table = GainTable(
            vehicle_name=d["vehicle_name"], vehicle_hash=d["vehicle_hash"],
            design_hash=d["design_hash"],
            settings=DesignSettings(**s),
            final_drive_ratio=float(d["final_drive_ratio"]),
            wheel_radius_m=float(d["wheel_radius_m"]),
            resistance_roll_nm=float(d["resistance_roll_nm"]),
            resistance_drag_nm_s2=float(d["resistance_drag_nm_s2"]),
            gears=gears, tuning=d["tuning"], provenance=d["provenance"],
            engine_inertia_kg_m2=float(d.get("engine_inertia_kg_m2", math.nan)),
            engine_loss_nm_s_rad=float(d.get("engine_loss_nm_s_rad", math.nan)),
            engine_inertia_rel_sd=float(d.get("engine_inertia_rel_sd", math.nan)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: malformed gain table: {exc!r}") from exc
    bad = next(non_finite_fields(table), None)
    if bad is not None:
        raise ConfigError(f"{source}: {bad}: not a finite number (NaN or inf); run "
                          "`driveline-rt design` again")
    try:
        r_e = table.engine_speed_noise_var
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: tuning.contact.r_diag: missing or malformed ({exc!r}); "
                          "run `driveline-rt design` again") from exc
    if not (math.isfinite(r_e) and r_e > 0.0):
        raise ConfigError(f"{source}: tuning.contact.r_diag.0: {r_e}: not a positive finite "
                          "variance; run `driveline-rt design` again")
    return table


def non_finite_fields(t: GainTable) -> Iterator[str]:
    """Paths (``gears.4.contact.gains.both``) of every number in the table that is NaN or
    infinite: one would make the observer publish NaN, or 0 % valid, with no error."""
    scalars = {"final_drive_ratio": t.final_drive_ratio, "wheel_radius_m": t.wheel_radius_m,
               "resistance_roll_nm": t.resistance_roll_nm,
               "resistance_drag_nm_s2": t.resistance_drag_nm_s2,
               **{f"settings.{k}": v for k, v in t.settings.as_dict().items()}}
    for i, g in enumerate(t.gears):
        where = f"gears.{i}"
        scalars[f"{where}.ratio"] = g.ratio
        scalars.update((f"{where}.two_mass.{k}", v) for k, v in vars(g.two_mass).items())
        for mode in MODES:
            m = g.mode(mode)
            arrays = {"Ad": m.Ad, "Bd": m.Bd, "C": m.C, "D": m.D,
                      **{f"gains.{k}": v for k, v in m.gains.items()}}
            for name, a in arrays.items():
                if not np.all(np.isfinite(a)):
                    yield f"{where}.{mode}.{name}"
            for name in ("spectral_radius", "periodic_spectral_radius"):
                scalars[f"{where}.{mode}.{name}"] = getattr(m, name)
    for name, v in scalars.items():
        if not math.isfinite(v):
            yield name


def load_table(path: str | Path) -> GainTable:
    p = Path(path)
    # The parse makes some 40,000 lists and floats (the transient gains of every gear); with
    # the collector on, they set off full collections over every object the imported
    # libraries made: 90 ms of the service's start-up, against 6 ms without.
    collecting = gc.isenabled()
    gc.disable()
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read gain table: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{p}: not valid JSON: {exc}") from exc
    finally:
        if collecting:
            gc.enable()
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

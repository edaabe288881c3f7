"""Scenario files: the pydantic model of a manoeuvre for the truth simulator, and its loader.

A scenario names a vehicle file (relative to the scenario file, else to the repository root),
optional overrides of it, the initial speed, time tables of gear requests, the driver's engine
torque demand, road grade and service-brake torque, and the sensor settings (``[sensors]``, see
:mod:`.sensors`).

The overrides make the truth differ from the vehicle file the observer is designed on:
``mass_kg``, ``backlash_half_rad``, ``wheel_radius_scale`` (truth rolling radius = the file's ×
this), ``stiffness_scale`` (every driveline and tyre stiffness, the clutch damper's
characteristic included, × this), ``engine_inertia_scale`` (the engine's inertia × this: a
flywheel variant, a cooling fan whose viscous clutch is in, the ancillaries) and
``tyre_slip_stiffness_n`` (the driven axle's longitudinal slip stiffness, N per unit slip;
0 = no slip). :attr:`LoadedScenario.params` is that truth;
:attr:`LoadedScenario.nominal` the vehicle file as written, which is what the ECUs are
configured with (the ABS ECU turns wheel rotation into km/h with the file's radius).

Loading is layered ``load_scenario → load_scenario_string → scenario_from_dict``; every failure
is a :class:`ConfigError` naming the file, field and reason.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from driveline_rt.errors import ConfigError
from driveline_rt.offline.plant.truck import DriveProfile, PlantTrace, TruckPlant
from driveline_rt.params import (
    KMH_PER_MS,
    VehicleParams,
    default_config_dir,
    format_validation_error,
    load_toml,
    load_vehicle,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

Positive = Annotated[float, Field(gt=0.0)]
NonNegative = Annotated[float, Field(ge=0.0)]
TimePoint = tuple[NonNegative, float]


def _check_times(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    times = [p[0] for p in points]
    if any(b < a for a, b in pairwise(times)):
        raise ValueError("times must be non-decreasing")
    return points


class SensorSettings(BaseModel):
    """What reaches the CAN bus (:mod:`.sensors`). Noise values are standard deviations."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    torque_bias_pct: float = 0.0  # of reference torque, added to the EEC1 torque
    torque_scale_pct: float = 0.0  # relative scale error of the EEC1 torque (%)
    wheel_speed_source: Literal["HRW", "EBC2"] = "HRW"  # HRW is sent only when it is the source
    engine_speed_noise_rad_s: NonNegative = 0.02
    wheel_speed_noise_rad_s: NonNegative = 0.02  # about the wheel axle
    output_speed_noise_rad_s: NonNegative = 0.02  # transmission output shaft
    torque_noise_pct: NonNegative = 0.0  # of reference torque
    jitter_frac: Annotated[float, Field(ge=0.0, lt=0.5)] = 0.1  # ± fraction of each period


class Scenario(BaseModel):
    """One scenario file. Times in s, torques in N m, grade in % (``100 tan δ``)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    description: str = ""
    vehicle: str = "config/truck_4x2.toml"
    duration_s: Positive
    seed: int = 0
    mass_kg: Positive | None = None
    backlash_half_rad: Positive | None = None
    # the truth unlike the vehicle file (default: no difference); the observer never reads them
    wheel_radius_scale: Annotated[float, Field(ge=0.8, le=1.2, allow_inf_nan=False)] = 1.0
    stiffness_scale: Annotated[float, Field(ge=0.2, le=5.0, allow_inf_nan=False)] = 1.0
    engine_inertia_scale: Annotated[float, Field(ge=0.5, le=2.0, allow_inf_nan=False)] = 1.0
    tyre_slip_stiffness_n: Annotated[float, Field(ge=0.0, le=1e8, allow_inf_nan=False)] = 0.0
    initial_speed_kmh: NonNegative = 0.0
    gears: list[tuple[NonNegative, Annotated[int, Field(ge=0)]]] = Field(min_length=1)
    engine_torque_nm: list[TimePoint] = Field(min_length=1)
    grade_pct: list[TimePoint] = Field(default=[(0.0, 0.0)], min_length=1)
    brake_torque_nm: list[tuple[NonNegative, NonNegative]] = Field(default=[(0.0, 0.0)],
                                                                   min_length=1)
    brake_rear_share: Annotated[float, Field(ge=0.0, le=1.0)] = 0.6
    step_s: Annotated[float, Field(gt=0.0, le=1e-3)] = 2e-4
    output_step_s: Positive = 1e-3
    sensors: SensorSettings = SensorSettings()

    _times = field_validator("gears", "engine_torque_nm", "grade_pct", "brake_torque_nm")(
        _check_times)

    def profile(self) -> DriveProfile:
        return DriveProfile(engine_torque_nm=self.engine_torque_nm, gears=self.gears,
                            grade_pct=self.grade_pct, brake_torque_nm=self.brake_torque_nm)


@dataclass(frozen=True)
class LoadedScenario:
    """A validated scenario with its vehicle resolved and the overrides applied."""

    scenario: Scenario
    params: VehicleParams  # the truth: the vehicle file with the scenario's overrides
    vehicle_path: Path
    source: str
    nominal: VehicleParams | None = None  # the vehicle file as written (None: = params)

    def simulate(self, *, record_energy: bool = False) -> PlantTrace:
        """Run the truth simulator over the whole scenario."""
        s = self.scenario
        plant = TruckPlant(self.params, step_s=s.step_s, brake_rear_share=s.brake_rear_share,
                           tyre_slip_stiffness_n=s.tyre_slip_stiffness_n)
        return plant.simulate(s.profile(), s.duration_s,
                              initial_speed_m_s=s.initial_speed_kmh / KMH_PER_MS,
                              output_step_s=s.output_step_s, record_energy=record_energy)


    def measure(self, trace: PlantTrace) -> list:
        """The CAN-bus measurement events of ``trace`` with this scenario's sensors and seed."""
        from driveline_rt.offline.plant.sensors import measure  # sensors imports this module

        nominal = self.nominal or self.params
        return measure(trace, self.params, self.scenario.sensors, self.scenario.seed,
                       duration_s=self.scenario.duration_s,
                       abs_wheel_radius_m=nominal.vehicle.wheel_radius_m)


def truth_params(nominal: VehicleParams, scenario: Scenario) -> VehicleParams:
    """The vehicle the truth simulator runs: ``nominal`` with the scenario's overrides."""
    params = nominal
    overrides = {k: v for k, v in (("mass_kg", scenario.mass_kg),
                                   ("backlash_half_rad", scenario.backlash_half_rad))
                 if v is not None}
    if overrides:
        params = params.with_overrides(**overrides)
    if (scenario.wheel_radius_scale == 1.0 and scenario.stiffness_scale == 1.0
            and scenario.engine_inertia_scale == 1.0):
        return params
    data = params.model_dump()
    data["vehicle"]["wheel_radius_m"] *= scenario.wheel_radius_scale
    data["inertias_kg_m2"]["engine"] *= scenario.engine_inertia_scale
    ks = scenario.stiffness_scale
    data["stiffness_nm_rad"] = {k: v * ks for k, v in data["stiffness_nm_rad"].items()}
    data["clutch_damper"]["torque_nm"] = [v * ks for v in data["clutch_damper"]["torque_nm"]]
    return VehicleParams.model_validate(data)


def repo_root() -> Path:
    """The directory holding ``config/`` (a source checkout's root)."""
    return default_config_dir().parent


def resolve_vehicle_path(vehicle: str, base_dir: Path | None) -> Path:
    """``vehicle`` as given if absolute, else relative to ``base_dir`` (the scenario file's
    directory) if that file exists, else relative to the repository root."""
    p = Path(vehicle)
    if p.is_absolute():
        return p
    if base_dir is not None and (base_dir / p).is_file():
        return base_dir / p
    return repo_root() / p


def scenario_from_dict(data: dict, source: str = "<string>",
                       base_dir: Path | None = None) -> LoadedScenario:
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(source, exc)) from exc
    vpath = resolve_vehicle_path(scenario.vehicle, base_dir)
    if not vpath.is_file():
        raise ConfigError(f"{source}: vehicle: file not found: {scenario.vehicle} "
                          f"(looked in {base_dir or '.'} and {repo_root()})")
    try:
        nominal = load_vehicle(vpath)
    except ConfigError as exc:
        raise ConfigError(f"{source}: vehicle: {exc}") from exc
    try:
        params = truth_params(nominal, scenario)
    except ValidationError as exc:  # in range for a scenario, not for this vehicle
        raise ConfigError(format_validation_error(f"{source}: overrides of {vpath.name}",
                                                  exc)) from exc
    for i, (_, g) in enumerate(scenario.gears):
        if g > params.n_gears:
            raise ConfigError(f"{source}: gears.{i}: gear {g} outside 0..{params.n_gears} of "
                              f"{vpath.name}")
    m = round(scenario.output_step_s / scenario.step_s)
    if m < 1 or not math.isclose(m * scenario.step_s, scenario.output_step_s, rel_tol=1e-9):
        raise ConfigError(f"{source}: output_step_s: must be a multiple of step_s "
                          f"({scenario.step_s})")
    return LoadedScenario(scenario=scenario, params=params, vehicle_path=vpath, source=source,
                          nominal=nominal)


def load_scenario_string(text: str, source: str = "<string>",
                         base_dir: Path | None = None) -> LoadedScenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
    return scenario_from_dict(data, source, base_dir)


def load_scenario(path: str | Path) -> LoadedScenario:
    """Load a scenario file; its ``vehicle`` is looked up next to it, then in the repo root."""
    p = Path(path)
    return scenario_from_dict(load_toml(p), str(p), p.resolve().parent)

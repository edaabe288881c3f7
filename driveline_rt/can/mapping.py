"""The ``[inputs.*]`` section of the service config and its compilation against a DBC.

The models are plain pydantic (no file I/O), so the service-config model can embed
``SignalMapping`` and tests can validate TOML strings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from cantools.database.can import Database, Message
from pydantic import BaseModel, ConfigDict, Field, model_validator

from driveline_rt.can.dbc import SignalLayout
from driveline_rt.can.j1939 import (
    PGN_TP_CM,
    PGN_TP_DT,
    is_pdu1,
    pgn_filters,
    pgn_of,
    source_address_of,
)
from driveline_rt.errors import SignalMappingError
from driveline_rt.signals import INPUT_NAMES, InputFlag

Combine = Literal["single", "sum", "mean", "first_plus_mean_rest"]
Unit = Literal["rpm", "rad/s", "km/h", "m/s", "%", "Nm", ""]


class InputMapping(BaseModel):
    """Where one observer input comes from: signals of one message from one source address.

    ``combine``: ``single`` one signal; ``sum`` the first signal plus refinements (a refinement
    that is not available counts as 0, e.g. engines without the SPN 4154 high-resolution
    nibble); ``mean`` the mean of the available signals; ``first_plus_mean_rest`` the first
    plus the mean of the available others (EBC2: front axle speed plus relative wheel speeds).
    ``fixed_value`` (SI units) replaces the bus entirely; the input is then always available.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    message: str | None = None
    signals: tuple[str, ...] = ()
    combine: Combine = "single"
    unit: Unit = ""
    source_address: int | None = Field(default=None, ge=0, le=253)  # None: SA of the DBC id
    timeout_s: float = Field(default=0.1, gt=0.0)
    required: bool = True
    fixed_value: float | None = None

    @model_validator(mode="after")
    def _consistent(self) -> InputMapping:
        if self.fixed_value is not None:
            if not math.isfinite(self.fixed_value):
                raise ValueError("fixed_value must be finite")
            return self
        if not self.message:
            raise ValueError("give a message (and signals) or a fixed_value")
        if not self.signals:
            raise ValueError(f"message {self.message} needs at least one signal")
        if self.combine == "single" and len(self.signals) != 1:
            raise ValueError(f"combine = 'single' takes one signal, got {len(self.signals)}")
        if self.combine != "single" and len(self.signals) < 2:
            raise ValueError(f"combine = '{self.combine}' needs at least two signals")
        return self


def _m(message: str, *signals: str, **kw: object) -> InputMapping:
    return InputMapping(message=message, signals=signals, **kw)


class SignalMapping(BaseModel):
    """One entry per name in ``signals.INPUT_NAMES``. The defaults are the simulated truck
    (J1939-71 layouts, HRW wheel speeds, ECU addresses 0x00 engine, 0x03 transmission, 0x0B
    brakes)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    engine_torque: InputMapping = _m(
        "EEC1", "ActualEngPercentTorque", "ActualEngPercentTorqueHighRes",
        combine="sum", unit="%", source_address=0x00, timeout_s=0.1,
    )
    engine_speed: InputMapping = _m(
        "EEC1", "EngSpeed", unit="rpm", source_address=0x00, timeout_s=0.1
    )
    wheel_speed: InputMapping = _m(
        "HRW", "RearAxleLeftWheelSpeed", "RearAxleRightWheelSpeed",
        combine="mean", unit="km/h", source_address=0x0B, timeout_s=0.1,
    )
    current_gear: InputMapping = _m("ETC2", "TransCurrentGear", source_address=0x03, timeout_s=0.5)
    gear_ratio: InputMapping = _m(
        "ETC2", "TransActualGearRatio", source_address=0x03, timeout_s=0.5, required=False
    )
    shift_in_process: InputMapping = _m(
        "ETC1", "TransShiftInProcess", source_address=0x03, timeout_s=0.1
    )
    driveline_engaged: InputMapping = _m(
        "ETC1", "TransDrivelineEngaged", source_address=0x03, timeout_s=0.1
    )
    torque_converter_lockup: InputMapping = _m(
        "ETC1", "TorqueConverterLockupEngaged", source_address=0x03, timeout_s=0.1, required=False
    )
    reference_torque: InputMapping = _m(
        "EC1", "EngReferenceTorque", unit="Nm", source_address=0x00, timeout_s=math.inf
    )


# --- compilation -------------------------------------------------------------------------------

_UNIT_ALIASES = {
    "rpm": "rpm", "r/min": "rpm", "1/min": "rpm", "rev/min": "rpm", "min-1": "rpm",
    "rad/s": "rad/s", "km/h": "km/h", "kph": "km/h", "m/s": "m/s", "%": "%",
    "nm": "Nm", "n m": "Nm", "n.m": "Nm", "n·m": "Nm", "": "",
}
_DIMENSION = {
    "rpm": "angular speed", "rad/s": "angular speed", "km/h": "speed", "m/s": "speed",
    "%": "percent", "Nm": "torque", "": "dimensionless",
}
_TO_SI = {"rpm": math.pi / 30.0, "rad/s": 1.0, "km/h": 1.0 / 3.6, "m/s": 1.0, "%": 0.01,
          "Nm": 1.0, "": 1.0}
_ALLOWED_DIMENSIONS = {
    "engine_torque": {"percent", "torque"},
    "engine_speed": {"angular speed"},
    "wheel_speed": {"angular speed", "speed"},
    "reference_torque": {"torque"},
}
_FLAGS = {
    "engine_torque": InputFlag.ENGINE_TORQUE,
    "engine_speed": InputFlag.ENGINE_SPEED,
    "wheel_speed": InputFlag.WHEEL_SPEED,
    "current_gear": InputFlag.GEAR,
    "gear_ratio": InputFlag.GEAR_RATIO,
    "shift_in_process": InputFlag.TRANSMISSION_STATE,
    "driveline_engaged": InputFlag.TRANSMISSION_STATE,
    "torque_converter_lockup": InputFlag.TRANSMISSION_STATE,
    "reference_torque": InputFlag.REFERENCE_TORQUE,
}
#: Parameter-specific indicator values that are data, not "not available" (raw -> physical).
#: SPN 523/524: raw 251 is park; the observer treats it like neutral (no torque path).
_RAW_INDICATORS = {"current_gear": {251: 0.0}}


def normalise_unit(unit: str | None) -> str | None:
    """Canonical spelling of a DBC unit, or None if driveline-rt does not know it."""
    return _UNIT_ALIASES.get((unit or "").strip().lower() if unit else "")


@dataclass(frozen=True, slots=True)
class CompiledInput:
    """One input resolved against the DBC: what the codec extracts and how it converts."""

    name: str
    index: int  # position in INPUT_NAMES
    flag: int  # InputFlag bit
    message: Message | None
    pgn: int
    source_address: int
    layouts: tuple[SignalLayout, ...]
    si_factors: tuple[float, ...]  # DBC unit -> SI, per signal (km/h: m/s, see per_wheel_radius)
    combine: str
    unit: str  # declared unit
    per_wheel_radius: bool  # linear wheel speed: divide by the wheel radius for rad/s
    percent: bool  # engine torque in percent of the reference torque
    timeout_s: float
    required: bool
    fixed_value: float | None
    raw_indicators: dict[int, float]

    @property
    def via_bam(self) -> bool:
        return self.message is not None and self.message.length > 8


@dataclass(frozen=True, slots=True)
class CompiledMapping:
    inputs: tuple[CompiledInput, ...]  # in INPUT_NAMES order
    wheel_radius_m: float | None
    config_path: str
    dbc_path: str

    def __getitem__(self, name: str) -> CompiledInput:
        return self.inputs[INPUT_NAMES.index(name)]

    def filter_pgns(self) -> list[tuple[int, int | None]]:
        """(PGN, SA) pairs the service must receive, including TP.CM/TP.DT for BAM inputs."""
        pairs: list[tuple[int, int | None]] = []
        for inp in self.inputs:
            if inp.message is None:
                continue
            if inp.via_bam:
                pairs += [(PGN_TP_CM, inp.source_address), (PGN_TP_DT, inp.source_address)]
            else:
                pairs.append((inp.pgn, inp.source_address))
        return list(dict.fromkeys(pairs))

    def can_filters(self) -> list[dict]:
        """Kernel receive filters for python-can's ``set_filters``."""
        return pgn_filters(self.filter_pgns())


def _compile_input(
    name: str,
    entry: InputMapping,
    db: Database,
    *,
    wheel_radius_m: float | None,
    where: str,
    dbc: str,
    problems: list[str],
    required_override: bool | None = None,
) -> CompiledInput | None:
    index = INPUT_NAMES.index(name)
    required = entry.required if required_override is None else required_override
    common = dict(
        name=name, index=index, flag=int(_FLAGS[name]), combine=entry.combine, unit=entry.unit,
        timeout_s=entry.timeout_s, required=required,
        raw_indicators=_RAW_INDICATORS.get(name, {}),
    )
    allowed = _ALLOWED_DIMENSIONS.get(name, {"dimensionless"})
    declared_dim = _DIMENSION[entry.unit]
    if declared_dim not in allowed:
        units = ", ".join(sorted(repr(u) for u, d in _DIMENSION.items() if d in allowed))
        problems.append(
            f"{where}.unit: '{entry.unit}' ({declared_dim}) is not a unit for {name}; "
            f"use one of: {units}"
        )
        return None
    if entry.fixed_value is not None:
        return CompiledInput(
            message=None, pgn=-1, source_address=-1, layouts=(), si_factors=(),
            per_wheel_radius=False, percent=False, fixed_value=entry.fixed_value, **common,
        )
    try:
        message = db.get_message_by_name(entry.message)
    except KeyError:
        names = ", ".join(sorted(m.name for m in db.messages))
        problems.append(
            f"{where}.message: DBC {dbc} has no message '{entry.message}' (has: {names})"
        )
        return None
    if not message.is_extended_frame:
        problems.append(f"{where}.message: {message.name} in DBC {dbc} is not a 29-bit J1939 frame")
        return None
    pgn = pgn_of(message.frame_id)
    if is_pdu1(pgn):
        problems.append(
            f"{where}.message: {message.name} (PGN {pgn:#06x}) is destination-specific (PDU1); "
            "only broadcast PGNs are supported as inputs"
        )
        return None
    layouts, factors = [], []
    ok = True
    for signal_name in entry.signals:
        try:
            signal = message.get_signal_by_name(signal_name)
        except KeyError:
            names = ", ".join(s.name for s in message.signals)
            problems.append(
                f"{where}.signals: DBC {dbc} has no signal '{signal_name}' in message "
                f"{message.name} (has: {names})"
            )
            ok = False
            continue
        dbc_unit = normalise_unit(signal.unit)
        if dbc_unit is None:
            problems.append(
                f"{where}.unit: DBC {dbc} gives unit '{signal.unit}' for "
                f"{message.name}.{signal_name}, which driveline-rt does not convert"
            )
            ok = False
            continue
        if _DIMENSION[dbc_unit] != declared_dim:
            problems.append(
                f"{where}.unit: declared '{entry.unit}' but DBC {dbc} gives '{signal.unit}' for "
                f"{message.name}.{signal_name}; they do not convert"
            )
            ok = False
            continue
        try:
            layouts.append(SignalLayout.of(signal, message))
        except ValueError as exc:
            problems.append(f"{where}.signals: {message.name}.{signal_name}: {exc}")
            ok = False
            continue
        factors.append(_TO_SI[dbc_unit])
    per_wheel_radius = declared_dim == "speed"
    if per_wheel_radius and (wheel_radius_m is None or not wheel_radius_m > 0.0):
        problems.append(
            f"{where}.unit: '{entry.unit}' converts to wheel rad/s only with a positive wheel "
            f"radius (got {wheel_radius_m!r})"
        )
        ok = False
    if not ok:
        return None
    sa = entry.source_address
    if sa is None:
        sa = source_address_of(message.frame_id)
    return CompiledInput(
        message=message, pgn=pgn, source_address=sa, layouts=tuple(layouts),
        si_factors=tuple(factors), per_wheel_radius=per_wheel_radius,
        percent=declared_dim == "percent", fixed_value=None, **common,
    )


def _compile(
    mapping: SignalMapping,
    db: Database,
    wheel_radius_m: float | None,
    config_path: str | Path,
    dbc_path: str | Path | None,
) -> tuple[CompiledMapping | None, list[str]]:
    problems: list[str] = []
    dbc = str(dbc_path) if dbc_path is not None else "(in memory)"
    torque = mapping.engine_torque
    torque_in_percent = torque.fixed_value is None and torque.unit == "%"
    compiled = []
    for name in INPUT_NAMES:
        # Without percent torque the reference torque is not needed: never let it invalidate.
        override = False if name == "reference_torque" and not torque_in_percent else None
        compiled.append(
            _compile_input(
                name, getattr(mapping, name), db, wheel_radius_m=wheel_radius_m,
                where=f"{Path(config_path).name}: inputs.{name}", dbc=dbc, problems=problems,
                required_override=override,
            )
        )
    if problems:
        return None, problems
    result = CompiledMapping(
        inputs=tuple(c for c in compiled if c is not None), wheel_radius_m=wheel_radius_m,
        config_path=str(config_path), dbc_path=dbc,
    )
    return result, []


def check_mapping(
    mapping: SignalMapping,
    db: Database,
    *,
    wheel_radius_m: float | None = None,
    config_path: str | Path = "service.toml",
    dbc_path: str | Path | None = None,
) -> list[str]:
    """Every problem of the mapping against the DBC, one message each (empty: all good)."""
    return _compile(mapping, db, wheel_radius_m, config_path, dbc_path)[1]


def compile_mapping(
    mapping: SignalMapping,
    db: Database,
    *,
    wheel_radius_m: float | None = None,
    config_path: str | Path = "service.toml",
    dbc_path: str | Path | None = None,
) -> CompiledMapping:
    """Resolve the mapping against the DBC; raise SignalMappingError listing every problem."""
    compiled, problems = _compile(mapping, db, wheel_radius_m, config_path, dbc_path)
    if compiled is None:
        raise SignalMappingError("\n".join(problems))
    return compiled


# --- presets -----------------------------------------------------------------------------------

#: (a) The simulated truck: HRW wheel speeds, AMT without torque converter.
SIMULATED_TRUCK_TOML = """\
[inputs.engine_torque]
message = "EEC1"
signals = ["ActualEngPercentTorque", "ActualEngPercentTorqueHighRes"]
combine = "sum"
unit = "%"
source_address = 0x00
timeout_s = 0.1

[inputs.engine_speed]
message = "EEC1"
signals = ["EngSpeed"]
unit = "rpm"
source_address = 0x00
timeout_s = 0.1

[inputs.wheel_speed]
message = "HRW"
signals = ["RearAxleLeftWheelSpeed", "RearAxleRightWheelSpeed"]
combine = "mean"
unit = "km/h"
source_address = 0x0B
timeout_s = 0.1

[inputs.current_gear]
message = "ETC2"
signals = ["TransCurrentGear"]
source_address = 0x03
timeout_s = 0.5

[inputs.gear_ratio]
message = "ETC2"
signals = ["TransActualGearRatio"]
source_address = 0x03
timeout_s = 0.5
required = false

[inputs.shift_in_process]
message = "ETC1"
signals = ["TransShiftInProcess"]
source_address = 0x03
timeout_s = 0.1

[inputs.driveline_engaged]
message = "ETC1"
signals = ["TransDrivelineEngaged"]
source_address = 0x03
timeout_s = 0.1

[inputs.torque_converter_lockup]
message = "ETC1"
signals = ["TorqueConverterLockupEngaged"]
source_address = 0x03
timeout_s = 0.1
required = false   # AMT: no converter; not available counts as locked

[inputs.reference_torque]
message = "EC1"    # BAM transfer from the engine
signals = ["EngReferenceTorque"]
unit = "Nm"
source_address = 0x00
timeout_s = inf    # a configuration value: once received it holds
"""

_EBC2_WHEEL_SPEED = """\
[inputs.wheel_speed]
message = "EBC2"
signals = ["FrontAxleSpeed", "RelativeSpeedRearAxle1Left", "RelativeSpeedRearAxle1Right"]
combine = "first_plus_mean_rest"
unit = "km/h"
source_address = 0x0B
timeout_s = 0.5    # EBC2 comes every 100 ms
"""


def _replace_block(toml: str, header: str, block: str) -> str:
    start = toml.index(header)
    end = toml.find("\n[", start + 1)
    return toml[:start] + block + (toml[end:] if end >= 0 else "")


#: (b) As (a) but wheel speeds from EBC2 (front axle speed plus relative rear-axle speeds).
EBC2_TRUCK_TOML = _replace_block(SIMULATED_TRUCK_TOML, "[inputs.wheel_speed]", _EBC2_WHEEL_SPEED)

#: (c) The real truck of ../shared/data/real-truck: automatic with torque converter, EBC2 wheel
#: speeds, EC1 reference torque by BAM from the engine.
REAL_TRUCK_TOML = _replace_block(
    EBC2_TRUCK_TOML,
    "[inputs.torque_converter_lockup]",
    """\
[inputs.torque_converter_lockup]
message = "ETC1"
signals = ["TorqueConverterLockupEngaged"]
source_address = 0x03
timeout_s = 0.1
required = true    # automatic with a converter: unlocked means no rigid driveline
""",
)

"""The service config (``config/service.toml``): its pydantic model and loader.

Paths inside it are relative to the config file, so a config and its DBC, vehicle file and gain
table can be moved together. ``packaged:`` paths name the copies shipped inside the wheel.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    field_validator,
)

from driveline_rt.can.address_claim import J1939Name
from driveline_rt.can.mapping import SignalMapping
from driveline_rt.errors import ConfigError
from driveline_rt.onboard.observer import CONSISTENCY_ENGINE_RAD_S, DEFAULT_SETTLE_PERIODS
from driveline_rt.params import default_config_dir, format_validation_error, load_toml


class _Strict(BaseModel):
    # TOML has inf and nan literals: no number here may be either (an infinite mass gave a
    # LinAlgError in design, an infinite backlash 0 % valid after a clean check)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class CanSection(_Strict):
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = Field(default=250_000, gt=0)  # informational for socketcan (set by networkd)
    receive_own_messages: bool = False
    receive_error_frames: bool = True  # counted, never decoded as data
    kernel_filters: bool = True  # only the mapped PGNs reach the process


class FilesSection(_Strict):
    dbc: str = "../dbc/driveline_rt.dbc"
    vehicle: str = "truck_4x2.toml"
    gain_table: str = "gains_truck_4x2.json"
    # learned values across restarts (onboard/learned_state.py); "" = $STATE_DIRECTORY/learned.json
    state: str = ""


class LoopSection(_Strict):
    period_s: float = Field(default=0.01, gt=0.0, le=1.0)
    observer: Literal["hybrid", "linear", "static"] = "hybrid"
    # after a gear engages the observer runs its transient gains (0.2 s, from the gain table)
    # and at least this many periods of the first driveline mode before it claims a torque
    # (observer.HybridObserver)
    settle_periods: float = Field(default=DEFAULT_SETTLE_PERIODS, ge=0.0, le=20.0)
    # keep the torque claimed while ETC1 says "shift in process" until the driveline opens
    # (an AMT's ramp-down); unset: yes unless inputs.torque_converter_lockup is required
    # (an automatic's power shift, or a dual-clutch's, hands the torque between clutches)
    claim_through_shift: bool | None = None
    # a tick whose engine speed misses the model's prediction by more than this (rad/s) and by
    # 4x the running RMS of the innovations is not published (hybrid only; 0: off)
    consistency_engine_rad_s: float = Field(default=CONSISTENCY_ENGINE_RAD_S, ge=0.0, le=100.0)


class J1939NameFields(_Strict):
    """The fields of our 64-bit J1939-81 NAME (``can.address_claim.J1939Name`` documents
    each); the lower the NAME, the higher its priority in an address-claim contest."""

    identity_number: int = Field(default=42, ge=0, lt=1 << 21)
    manufacturer_code: int = Field(default=0, ge=0, lt=1 << 11)
    ecu_instance: int = Field(default=0, ge=0, lt=1 << 3)
    function_instance: int = Field(default=0, ge=0, lt=1 << 5)
    function: int = Field(default=130, ge=0, lt=1 << 8)
    vehicle_system: int = Field(default=0, ge=0, lt=1 << 7)
    vehicle_system_instance: int = Field(default=0, ge=0, lt=1 << 4)
    industry_group: int = Field(default=1, ge=0, lt=1 << 3)
    arbitrary_address_capable: bool = False


def _name_kind(v: object) -> str:
    return "number" if isinstance(v, int) and not isinstance(v, bool) else "fields"


_NameOrFields = Annotated[
    Annotated[J1939NameFields, Tag("fields")] | Annotated[int, Tag("number")],
    Discriminator(_name_kind),
]


class J1939Section(_Strict):
    source_address: int = Field(default=0x2A, ge=0, le=253)
    priority: int = Field(default=6, ge=0, le=7)
    # our NAME, as one 64-bit number or as its fields ([j1939.name])
    name: _NameOrFields = J1939NameFields()
    # where to go when a higher-priority NAME takes source_address (arbitrary-address-capable
    # NAMEs only), tried in order
    fallback_addresses: list[int] = Field(default_factory=list)

    @field_validator("name")
    @classmethod
    def _name_fits(cls, v: J1939NameFields | int) -> J1939NameFields | int:
        if isinstance(v, int) and not 0 <= v < 1 << 64:
            raise ValueError("a J1939 NAME is a 64-bit number (0 .. 0xFFFFFFFFFFFFFFFF)")
        return v

    @field_validator("fallback_addresses")
    @classmethod
    def _claimable(cls, v: list[int]) -> list[int]:
        for a in v:
            if not 0 <= a <= 253:
                raise ValueError(f"address {a} is not claimable (0 .. 253)")
        if len(set(v)) != len(v):
            raise ValueError("an address is listed twice")
        return v

    @property
    def name_value(self) -> int:
        """The NAME as the 64-bit number sent in Address Claimed."""
        if isinstance(self.name, int):
            return self.name
        return J1939Name(**self.name.model_dump()).value


class OutputsSection(_Strict):
    est1_period_s: float = Field(default=0.01, gt=0.0)  # torque, slope, mode, validity
    est2_period_s: float = Field(default=0.1, gt=0.0)  # speeds and θ_b
    status_period_s: float = Field(default=1.0, gt=0.0)  # counters


class RealtimeSection(_Strict):
    sched_fifo_priority: int = Field(default=0, ge=0, le=99)  # 0: normal scheduling
    lock_memory: bool = False
    cpu_affinity: list[int] = Field(default_factory=list)
    freeze_gc: bool = True
    timer_slack_ns: int = Field(default=1000, ge=0)  # 0: leave the kernel default


class LoggingSection(_Strict):
    level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    counters_interval_s: float = Field(default=10.0, gt=0.0)
    overrun_log_interval_s: float = Field(default=5.0, gt=0.0)  # rate limit of overrun messages


class FleetSection(_Strict):
    """``driveline-rt fleet``: Wöhler exponents of the damage-equivalent torque, spectrum bins."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    woehler_exponents: list[float] = Field(default_factory=lambda: [3.0, 5.0, 8.0],
                                           min_length=1)
    range_bin_nm: float = Field(default=100.0, gt=0.0)  # rainflow range bins
    mean_bin_nm: float = Field(default=250.0, gt=0.0)  # rainflow mean bins
    level_bin_nm: float = Field(default=250.0, gt=0.0)  # time-at-level bins

    @field_validator("woehler_exponents")
    @classmethod
    def _positive_exponents(cls, v: list[float]) -> list[float]:
        if any(not 0.0 < m <= 50.0 for m in v):
            raise ValueError("each Wöhler exponent must be in (0, 50]")
        if len(set(v)) != len(v):
            raise ValueError("Wöhler exponents must differ")
        return v


class ServiceConfig(_Strict):
    can: CanSection = CanSection()
    files: FilesSection = FilesSection()
    loop: LoopSection = LoopSection()
    j1939: J1939Section = J1939Section()
    outputs: OutputsSection = OutputsSection()
    realtime: RealtimeSection = RealtimeSection()
    logging: LoggingSection = LoggingSection()
    inputs: SignalMapping = SignalMapping()
    fleet: FleetSection = FleetSection()


class LoadedServiceConfig:
    """A validated config and the absolute paths it names."""

    def __init__(self, config: ServiceConfig, source: Path) -> None:
        self.config = config
        self.source = source
        self.dbc_path = resolve(source, config.files.dbc)
        self.vehicle_path = resolve(source, config.files.vehicle)
        self.gain_table_path = resolve(source, config.files.gain_table)


def resolve(config_path: Path, value: str) -> Path:
    if value.startswith("packaged:"):
        return _packaged_root() / value.removeprefix("packaged:")
    p = Path(value)
    return p if p.is_absolute() else (config_path.parent / p).resolve()


def _packaged_root() -> Path:
    return Path(__file__).resolve().parent / "data"


def default_service_config_path() -> Path:
    return default_config_dir() / "service.toml"


def service_config_from_dict(data: dict, source: str = "<string>") -> ServiceConfig:
    try:
        return ServiceConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(source, exc)) from exc


def load_service_config(path: str | Path | None = None) -> LoadedServiceConfig:
    """Load and validate; a bad file names the file, the field and the reason."""
    p = Path(path) if path is not None else default_service_config_path()
    return LoadedServiceConfig(service_config_from_dict(load_toml(p), str(p)), p.resolve())

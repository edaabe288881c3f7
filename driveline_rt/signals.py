"""The runtime data contract between the CAN edge and the observer: inputs, outputs, mode codes.

Both structures are allocated once and mutated in place on every tick, so the hot path does not
allocate. All values are SI (rad/s, N m, rad); conversions happen only in the CAN codec.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class Mode(enum.IntEnum):
    """Observer mode as published on the bus (2-bit field in the DBC)."""

    CONTACT = 0
    BACKLASH = 1
    DECOUPLED = 2  # neutral, shift in progress, clutch open, converter unlocked: no torque claim
    INVALID = 3  # an input is stale, missing or not available


class InputFlag(enum.IntFlag):
    """Which input made the outputs invalid; published in the status message."""

    NONE = 0
    ENGINE_TORQUE = 1
    ENGINE_SPEED = 2
    WHEEL_SPEED = 4
    GEAR = 8
    TRANSMISSION_STATE = 16  # ETC1: shift in process / driveline engaged / converter lockup
    REFERENCE_TORQUE = 32
    GEAR_RATIO = 64


#: Names of the observer's inputs, as used in the signal mapping of the service config.
INPUT_NAMES: tuple[str, ...] = (
    "engine_torque",
    "engine_speed",
    "wheel_speed",
    "current_gear",
    "gear_ratio",
    "shift_in_process",
    "driveline_engaged",
    "torque_converter_lockup",
    "reference_torque",
)


@dataclass(slots=True)
class ObserverInputs:
    """One tick's sampled inputs, written by the sampler, read by the observer.

    ``*_new`` is True only on the tick a fresh measurement arrived, so the observer corrects with
    a measurement once, not every tick it is held.
    """

    engine_torque_nm: float = 0.0
    engine_speed_rad_s: float = math.nan
    wheel_speed_rad_s: float = math.nan
    engine_speed_new: bool = False
    wheel_speed_new: bool = False
    gear: int = 0  # 0 neutral, negative reverse, 1..n forward
    gear_ratio: float = math.nan  # actual ratio reported by the transmission, nan if unknown
    coupled: bool = False  # driveline engaged, no shift in process, converter locked (if any)
    # driveline engaged and converter locked, shift in process or not: the observer already
    # runs (unpublished) while an AMT ramps the torque back up after the clutch closed
    engaged: bool = False
    # a shift in process with the driveline disengaged and no converter: the engine turns free
    # of the driveline while it synchronises (an AMT's neutral), or the clutch is closing
    clutch_open: bool = False
    valid: bool = False  # every required input fresh and available
    invalid_inputs: int = 0  # InputFlag bits of the inputs that made ``valid`` False


@dataclass(slots=True)
class ObserverOutputs:
    """One tick's estimates, written by the observer, encoded by the CAN codec."""

    shaft_torque_nm: float = 0.0  # Eq. (3), wheel side
    road_slope_rad: float = 0.0
    mode: int = Mode.INVALID
    valid: bool = False
    engine_speed_rad_s: float = 0.0
    wheel_speed_rad_s: float = 0.0
    backlash_pos_rad: float = 0.0  # theta_b
    gear: int = 0
    resets: int = 0  # divergence resets since start
    backlash_half_rad_est: float = math.nan  # learned lumped backlash half-size (wear), rad
    ratio_error_est: float = math.nan  # learned speed-ratio error: ω_w / (ω_e / i) − 1
    torque_offset_nm_est: float = math.nan  # learned EEC1 torque offset (claimed − true), N m
    torque_scale_est: float = math.nan  # learned EEC1 scale: claimed − true = offset + s claimed

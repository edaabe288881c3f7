"""Sample-and-hold of the decoded CAN inputs into the observer's per-tick ObserverInputs.

No I/O and no clock: the codec calls ``update``/``mark_unavailable`` with the frame time, the
service loop calls ``sample`` with the tick time. Nothing is allocated per call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from driveline_rt.signals import INPUT_NAMES, ObserverInputs

if TYPE_CHECKING:
    from driveline_rt.can.mapping import CompiledMapping

(
    ENGINE_TORQUE,
    ENGINE_SPEED,
    WHEEL_SPEED,
    CURRENT_GEAR,
    GEAR_RATIO,
    SHIFT_IN_PROCESS,
    DRIVELINE_ENGAGED,
    TORQUE_CONVERTER_LOCKUP,
    REFERENCE_TORQUE,
) = range(9)
assert INPUT_NAMES[REFERENCE_TORQUE] == "reference_torque" and len(INPUT_NAMES) == 9

_NAN = math.nan
_INDICES = tuple(range(len(INPUT_NAMES)))


class Sampler:
    """Latest value, time and availability of every input, indexed as ``INPUT_NAMES``.

    Values are SI, except engine torque in percent mode, which is held as a fraction of the
    reference torque and multiplied by the reference torque at sampling time (EC1 may arrive
    after EEC1). An input is *fresh* when available and ``t_s - t_update <= timeout_s``.
    Float fields of ObserverInputs are NaN while an input is not available; a stale input keeps
    its last value but clears ``valid``. An input whose source address is *contested* (two
    nodes send from it, ``can.source_guard``) is not fresh either, whatever its age, and its
    flag is in ``contested_inputs`` as well.
    """

    __slots__ = (
        "_available", "_contested", "_fixed", "_flags", "_new", "_ok", "_required", "_t",
        "_timeouts", "_value", "contested_inputs", "stale_inputs", "torque_in_percent",
    )

    def __init__(
        self,
        timeouts_s: Sequence[float],
        required: Sequence[bool],
        flags: Sequence[int],
        *,
        fixed_values: Sequence[float | None] | None = None,
        torque_in_percent: bool = True,
    ) -> None:
        n = len(INPUT_NAMES)
        if not len(timeouts_s) == len(required) == len(flags) == n:
            raise ValueError(f"need {n} timeouts, required flags and input flags")
        self._timeouts = [float(t) for t in timeouts_s]
        self._required = [bool(r) for r in required]
        self._flags = [int(f) for f in flags]
        self._value = [_NAN] * n
        self._t = [-math.inf] * n
        self._available = [False] * n
        self._new = [False] * n
        self._ok = [False] * n
        self._fixed = [False] * n
        self._contested = [False] * n
        self.contested_inputs = 0  # InputFlag bits of the inputs from a contested address
        self.torque_in_percent = torque_in_percent
        self.stale_inputs = 0  # InputFlag bits of every input (required or not) not fresh
        for i, fixed in enumerate(fixed_values or ()):
            if fixed is not None:
                self._fixed[i] = True
                self._value[i] = float(fixed)
                self._available[i] = True
                self._t[i] = math.inf  # never ages

    @classmethod
    def from_mapping(cls, mapping: CompiledMapping) -> Sampler:
        by_index = sorted(mapping.inputs, key=lambda c: c.index)
        return cls(
            [c.timeout_s for c in by_index],
            [c.required for c in by_index],
            [c.flag for c in by_index],
            fixed_values=[c.fixed_value for c in by_index],
            torque_in_percent=by_index[ENGINE_TORQUE].percent,
        )

    @property
    def has_converter(self) -> bool:
        """The mapping requires the converter lock-up: an automatic, not an AMT."""
        return self._required[TORQUE_CONVERTER_LOCKUP]

    # --- written by the codec -------------------------------------------------------------------
    def update(self, index: int, t_s: float, value: float) -> None:
        if self._fixed[index]:
            return
        self._value[index] = value
        self._t[index] = t_s
        self._available[index] = True
        self._new[index] = True

    def set_contested(self, indices: Sequence[int]) -> None:
        """The inputs (by index) whose source address is contested now; all others are not."""
        mask = 0
        for i in _INDICES:
            contested = i in indices and not self._fixed[i]
            self._contested[i] = contested
            if contested:
                mask |= self._flags[i]
        self.contested_inputs = mask

    def mark_unavailable(self, index: int, t_s: float) -> None:
        """The sender says 'not available' or 'error' (or the value is out of range)."""
        if self._fixed[index]:
            return
        self._available[index] = False
        self._new[index] = False
        self._value[index] = _NAN

    def describe_invalid(self, t_s: float, invalid: int) -> str:
        """The required inputs in ``invalid`` (InputFlag bits), each with why: for the log."""
        parts = []
        for i in _INDICES:
            if self._required[i] and self._flags[i] & invalid:
                if self._contested[i]:
                    why = "contested"
                elif not self._available[i]:
                    why = "not available"
                else:
                    why = f"{t_s - self._t[i]:.3f} s old"
                parts.append(f"{INPUT_NAMES[i]} ({why})")
        return ", ".join(parts)

    # --- read by the service loop -----------------------------------------------------------
    def sample(self, t_s: float, inputs: ObserverInputs) -> None:
        """Fill ``inputs`` in place for the tick at ``t_s``."""
        value = self._value
        ok = self._ok
        available = self._available
        t_update = self._t
        timeouts = self._timeouts
        required = self._required
        flags = self._flags
        contested = self._contested
        invalid = 0
        stale = 0
        for i in _INDICES:
            fresh = available[i] and t_s - t_update[i] <= timeouts[i] and not contested[i]
            ok[i] = fresh
            if not fresh:
                stale |= flags[i]
                if required[i]:
                    invalid |= flags[i]
        self.stale_inputs = stale

        torque = value[ENGINE_TORQUE]
        if self.torque_in_percent:
            torque = torque * value[REFERENCE_TORQUE]  # NaN until EC1 has arrived
        inputs.engine_torque_nm = torque
        inputs.engine_speed_rad_s = value[ENGINE_SPEED]
        inputs.wheel_speed_rad_s = value[WHEEL_SPEED]
        new = self._new
        inputs.engine_speed_new = new[ENGINE_SPEED]
        inputs.wheel_speed_new = new[WHEEL_SPEED]
        new[ENGINE_SPEED] = False
        new[WHEEL_SPEED] = False
        gear = value[CURRENT_GEAR]
        inputs.gear = round(gear) if available[CURRENT_GEAR] else 0
        inputs.gear_ratio = value[GEAR_RATIO] if ok[GEAR_RATIO] else _NAN
        if ok[TORQUE_CONVERTER_LOCKUP]:
            locked = value[TORQUE_CONVERTER_LOCKUP] == 1.0
        else:
            # AMTs have no converter and send 'not available': treat as locked unless required.
            locked = not required[TORQUE_CONVERTER_LOCKUP]
        engaged = ok[DRIVELINE_ENGAGED] and value[DRIVELINE_ENGAGED] == 1.0 and locked
        inputs.engaged = engaged
        shifting = ok[SHIFT_IN_PROCESS] and value[SHIFT_IN_PROCESS] == 1.0
        inputs.coupled = engaged and ok[SHIFT_IN_PROCESS] and value[SHIFT_IN_PROCESS] == 0.0
        # a converter's pump loads the engine whatever the clutches do: never free there
        inputs.clutch_open = (shifting and ok[DRIVELINE_ENGAGED] and value[DRIVELINE_ENGAGED] == 0.0
                              and not required[TORQUE_CONVERTER_LOCKUP])
        inputs.valid = invalid == 0
        inputs.invalid_inputs = invalid

    # --- status display (allocates; not for the hot path) -----------------------------------
    def age_s(self, index: int, t_s: float) -> float:
        """Seconds since the input last had an available value (inf: never; 0: fixed)."""
        if self._fixed[index]:
            return 0.0
        return t_s - self._t[index]

    def ages(self, t_s: float) -> dict[str, float]:
        return {name: self.age_s(i, t_s) for i, name in enumerate(INPUT_NAMES)}

    def is_available(self, index: int) -> bool:
        return self._available[index]

    def value(self, index: int) -> float:
        """Held value in SI (engine torque in percent mode: fraction of reference torque)."""
        return self._value[index]

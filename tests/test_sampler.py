"""Sample-and-hold: freshness, availability, coupling and torque scaling."""

from __future__ import annotations

import math
import tracemalloc

import pytest

from driveline_rt.onboard.sampler import (
    CURRENT_GEAR,
    DRIVELINE_ENGAGED,
    ENGINE_SPEED,
    ENGINE_TORQUE,
    GEAR_RATIO,
    REFERENCE_TORQUE,
    SHIFT_IN_PROCESS,
    TORQUE_CONVERTER_LOCKUP,
    WHEEL_SPEED,
    Sampler,
)
from driveline_rt.signals import INPUT_NAMES, InputFlag, ObserverInputs

FLAGS = [InputFlag.ENGINE_TORQUE, InputFlag.ENGINE_SPEED, InputFlag.WHEEL_SPEED, InputFlag.GEAR,
         InputFlag.GEAR_RATIO, InputFlag.TRANSMISSION_STATE, InputFlag.TRANSMISSION_STATE,
         InputFlag.TRANSMISSION_STATE, InputFlag.REFERENCE_TORQUE]
TIMEOUTS = [0.1, 0.1, 0.1, 0.5, 0.5, 0.1, 0.1, 0.1, math.inf]
REQUIRED = [True, True, True, True, False, True, True, False, True]


def _sampler(**kw) -> Sampler:
    kw.setdefault("required", REQUIRED)
    return Sampler(TIMEOUTS, kw.pop("required"), FLAGS, **kw)


def _fill(s: Sampler, t: float, lockup: float | None = None) -> None:
    s.update(ENGINE_TORQUE, t, 0.305)
    s.update(ENGINE_SPEED, t, 150.0)
    s.update(WHEEL_SPEED, t, 20.0)
    s.update(CURRENT_GEAR, t, 4.0)
    s.update(GEAR_RATIO, t, 1.0)
    s.update(SHIFT_IN_PROCESS, t, 0.0)
    s.update(DRIVELINE_ENGAGED, t, 1.0)
    s.update(REFERENCE_TORQUE, t, 2000.0)
    if lockup is not None:
        s.update(TORQUE_CONVERTER_LOCKUP, t, lockup)


def test_all_fresh_inputs_are_valid_and_coupled_with_si_values():
    s = _sampler()
    _fill(s, 1.0)
    inputs = ObserverInputs()
    s.sample(1.05, inputs)
    assert inputs.valid and inputs.invalid_inputs == 0 and inputs.coupled
    assert inputs.engine_torque_nm == pytest.approx(0.305 * 2000.0)
    assert (inputs.engine_speed_rad_s, inputs.wheel_speed_rad_s) == (150.0, 20.0)
    assert (inputs.gear, inputs.gear_ratio) == (4, 1.0)


def test_stale_input_is_invalid_with_its_flag_only_after_the_timeout():
    s = _sampler()
    _fill(s, 0.0)
    inputs = ObserverInputs()
    s.update(ENGINE_TORQUE, 0.2, 0.3)
    s.update(WHEEL_SPEED, 0.2, 20.0)
    for name in ("shift_in_process", "driveline_engaged", "current_gear"):
        s.update(INPUT_NAMES.index(name), 0.2, s.value(INPUT_NAMES.index(name)))
    s.sample(0.1, inputs)  # engine speed age 0.1 s == timeout: still fresh
    assert inputs.valid
    s.sample(0.2, inputs)  # age 0.2 s
    assert not inputs.valid and inputs.invalid_inputs == InputFlag.ENGINE_SPEED
    assert inputs.engine_speed_rad_s == 150.0  # held, but flagged
    assert s.stale_inputs & InputFlag.ENGINE_SPEED
    assert s.age_s(ENGINE_SPEED, 0.2) == pytest.approx(0.2)


def test_never_received_inputs_are_invalid_and_nan():
    inputs = ObserverInputs()
    _sampler().sample(0.0, inputs)
    assert not inputs.valid and not inputs.coupled
    assert math.isnan(inputs.engine_speed_rad_s) and math.isnan(inputs.engine_torque_nm)
    required_flags = 0
    for flag, req in zip(FLAGS, REQUIRED, strict=True):
        required_flags |= flag if req else 0
    assert inputs.invalid_inputs == required_flags


def test_new_flags_are_true_only_on_the_first_sample_after_an_update():
    s = _sampler()
    _fill(s, 1.0)
    inputs = ObserverInputs()
    s.sample(1.0, inputs)
    assert inputs.engine_speed_new and inputs.wheel_speed_new
    s.sample(1.01, inputs)
    assert not inputs.engine_speed_new and not inputs.wheel_speed_new
    s.update(ENGINE_SPEED, 1.02, 151.0)
    s.sample(1.02, inputs)
    assert inputs.engine_speed_new and not inputs.wheel_speed_new


def test_not_available_input_gives_nan_and_flag():
    s = _sampler()
    _fill(s, 1.0)
    s.mark_unavailable(WHEEL_SPEED, 1.0)
    inputs = ObserverInputs()
    s.sample(1.0, inputs)
    assert math.isnan(inputs.wheel_speed_rad_s) and not inputs.wheel_speed_new
    assert inputs.invalid_inputs == InputFlag.WHEEL_SPEED


@pytest.mark.parametrize(
    ("lockup", "lockup_required", "shift", "engaged", "coupled", "valid"),
    [
        (None, False, 0.0, 1.0, True, True),  # AMT: no lockup signal -> locked
        (0.0, False, 0.0, 1.0, False, True),  # reported unlocked converter
        (1.0, True, 0.0, 1.0, True, True),
        (None, True, 0.0, 1.0, False, False),  # required but missing
        (1.0, True, 1.0, 1.0, False, True),  # shift in process
        (1.0, True, 0.0, 0.0, False, True),  # driveline disengaged
    ],
)
def test_coupled_needs_engaged_no_shift_and_locked_converter(lockup, lockup_required, shift,
                                                             engaged, coupled, valid):
    required = list(REQUIRED)
    required[TORQUE_CONVERTER_LOCKUP] = lockup_required
    s = _sampler(required=required)
    _fill(s, 0.0, lockup)
    s.update(SHIFT_IN_PROCESS, 0.0, shift)
    s.update(DRIVELINE_ENGAGED, 0.0, engaged)
    inputs = ObserverInputs()
    s.sample(0.0, inputs)
    assert (inputs.coupled, inputs.valid) == (coupled, valid)


@pytest.mark.parametrize(
    ("lockup_required", "shift", "engaged", "clutch_open"),
    [
        (False, 1.0, 0.0, True),  # an AMT synchronising: shift in process, disengaged
        (False, 1.0, 1.0, False),  # the ramp-down or ramp-up: the clutch carries the engine
        (False, 0.0, 0.0, False),  # neutral without a shift: the clutch may be closed
        (True, 1.0, 0.0, False),  # a converter: its pump loads the engine in every shift
    ],
)
def test_the_engine_is_free_only_while_an_amt_shifts_with_the_driveline_disengaged(
        lockup_required, shift, engaged, clutch_open):
    required = list(REQUIRED)
    required[TORQUE_CONVERTER_LOCKUP] = lockup_required
    s = _sampler(required=required)
    _fill(s, 0.0, 1.0 if lockup_required else None)
    s.update(SHIFT_IN_PROCESS, 0.0, shift)
    s.update(DRIVELINE_ENGAGED, 0.0, engaged)
    inputs = ObserverInputs()
    s.sample(0.0, inputs)
    assert inputs.clutch_open == clutch_open


def test_fixed_reference_torque_is_always_available_and_never_ages():
    s = _sampler(fixed_values=[None] * 8 + [2300.0])
    _fill(s, 100.0)  # the update of a fixed input is ignored
    inputs = ObserverInputs()
    s.sample(100.0, inputs)
    assert inputs.engine_torque_nm == pytest.approx(0.305 * 2300.0)
    assert s.age_s(REFERENCE_TORQUE, 1e6) == 0.0
    assert s.ages(100.0)["reference_torque"] == 0.0


def test_missing_gear_ratio_is_nan_but_optional():
    s = _sampler()
    _fill(s, 0.0)
    inputs = ObserverInputs()
    s.sample(0.6, inputs)  # ratio older than its 0.5 s timeout; everything else stale too
    assert math.isnan(inputs.gear_ratio)
    assert not inputs.invalid_inputs & InputFlag.GEAR_RATIO


def test_sample_allocates_nothing():
    s = _sampler()
    _fill(s, 0.0)
    inputs = ObserverInputs()
    s.sample(0.0, inputs)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for k in range(1000):
        s.sample(k * 0.001, inputs)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(stat.size_diff for stat in after.compare_to(before, "filename")
                if "sampler.py" in str(stat.traceback))
    assert grown < 256  # a few replaced floats held by inputs; nothing per call

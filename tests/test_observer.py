"""The hybrid observer: Eq. (7) mode logic, gear changes, invalid inputs, divergence, accuracy on
its own model."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from driveline_rt.offline.design.table import design_table
from driveline_rt.offline.model import two_mass as tm
from driveline_rt.onboard import observer as observer_mod
from driveline_rt.onboard.gain_table import DesignSettings
from driveline_rt.onboard.observer import (
    HybridObserver,
    StaticEstimator,
    first_mode_hz,
    make_estimator,
)
from driveline_rt.params import default_vehicle_path, load_vehicle
from driveline_rt.signals import Mode, ObserverInputs, ObserverOutputs

V = load_vehicle(default_vehicle_path())
TABLE = design_table(V, created="2026-01-01T00:00:00Z")
TRANSIENT_TICKS = len(TABLE.gear(1).contact.transient)


def coupled_inputs(gear: int, ww: float = 10.0, torque_nm: float = 500.0) -> ObserverInputs:
    i = V.total_ratio(gear)
    return ObserverInputs(engine_torque_nm=torque_nm, engine_speed_rad_s=ww * i,
                          wheel_speed_rad_s=ww, engine_speed_new=True, wheel_speed_new=True,
                          gear=gear, gear_ratio=V.gear_ratio(gear), coupled=True, valid=True)


def started(gear: int = 4, settle_periods: float = 0.0, **kw,
            ) -> tuple[HybridObserver, ObserverInputs, ObserverOutputs]:
    """An observer just past its transient gains after a gear engaged (no further settling
    time unless asked for)."""
    obs = HybridObserver(TABLE, settle_periods=settle_periods)
    inp, out = coupled_inputs(gear, **kw), ObserverOutputs()
    for _ in range(TRANSIENT_TICKS + 1):
        obs.step(inp, out)
    return obs, inp, out


def set_prior(obs: HybridObserver, gear: int, theta_b: float, torque_sign: float) -> None:
    """A state at the stop ``theta_b`` whose h(x) has the sign ``torque_sign``."""
    p = TABLE.gear(gear).two_mass
    ww = 10.0
    obs.x[:] = [ww * p.i_total, ww, theta_b + torque_sign * 1e-3, theta_b, 0.0, 0.0]


@pytest.mark.parametrize(
    ("theta_b_of_alpha", "h_sign", "expected"),
    [
        (+1.0, +1.0, Mode.CONTACT),  # at +α, pushing: stays in contact
        (+1.0, -1.0, Mode.BACKLASH),  # at +α, pulling away: leaves contact
        (-1.0, -1.0, Mode.CONTACT),  # at −α, pulling: stays in contact
        (-1.0, +1.0, Mode.BACKLASH),  # at −α, pushing away: leaves contact
        (+0.5, +1.0, Mode.BACKLASH),  # inside: always backlash
        (-0.5, -1.0, Mode.BACKLASH),
    ],
)
def test_mode_follows_eq7_on_each_side_of_alpha(theta_b_of_alpha, h_sign, expected):
    obs, inp, out = started()
    alpha = TABLE.gear(4).two_mass.alpha
    set_prior(obs, 4, theta_b_of_alpha * alpha, h_sign)
    inp.engine_speed_new = inp.wheel_speed_new = False  # judge the prior itself
    obs.step(inp, out)
    assert out.mode == expected
    assert out.valid
    if expected == Mode.BACKLASH:
        assert out.shaft_torque_nm == 0.0  # Eq. (3) with θ̇_b = h(x)
    else:
        assert math.copysign(1.0, out.shaft_torque_nm) == h_sign


def test_theta_b_is_held_at_the_stop_in_contact_and_kept_within_alpha():
    obs, inp, out = started(torque_nm=1500.0)
    alpha = TABLE.gear(4).two_mass.alpha
    for _ in range(300):
        obs.step(inp, out)
        assert -alpha <= obs.x[3] <= alpha
    assert out.mode == Mode.CONTACT and obs.x[3] == alpha


def test_neutral_is_decoupled_and_claims_no_torque():
    obs, inp, out = started()
    inp.gear = 0
    obs.step(inp, out)
    assert out.mode == Mode.DECOUPLED and not out.valid and math.isnan(out.shaft_torque_nm)


@pytest.mark.parametrize("field", ["coupled", "valid"])
def test_shift_in_progress_or_stale_input_claims_no_torque(field):
    obs, inp, out = started()
    setattr(inp, field, False)
    obs.step(inp, out)
    assert not out.valid and math.isnan(out.shaft_torque_nm)
    assert out.mode == (Mode.DECOUPLED if field == "coupled" else Mode.INVALID)


@pytest.mark.parametrize("gear", [-1, 13, 99])
def test_reverse_or_unknown_gear_claims_no_torque(gear):
    obs, inp, out = started()
    inp.gear = gear
    obs.step(inp, out)
    assert out.mode == Mode.DECOUPLED and not out.valid


def test_reported_ratio_not_matching_the_gear_claims_no_torque():
    obs, inp, out = started()
    inp.gear_ratio = V.gear_ratio(5)  # ETC2 says gear 4, the ratio is gear 5's
    obs.step(inp, out)
    assert out.mode == Mode.DECOUPLED and not out.valid


def test_slipping_clutch_speed_ratio_claims_no_torque_within_a_second():
    obs, inp, out = started()
    inp.engine_speed_rad_s *= 1.5
    modes = []
    for _ in range(100):
        obs.step(inp, out)
        modes.append(out.mode)
    assert modes[-1] == Mode.DECOUPLED and not out.valid
    assert Mode.DECOUPLED in modes[:60]


def test_driveline_oscillation_is_not_taken_for_a_slipping_clutch():
    """Gear 1 at 5 km/h: the first mode (0.8 Hz) swings the slip by ±60 % of the wheel speed."""
    obs, inp, out = started(gear=1, ww=2.7, torque_nm=500.0)
    i = V.total_ratio(1)
    for k in range(400):
        inp.engine_speed_rad_s = 2.7 * i * (1.0 + 0.6 * math.sin(2 * math.pi * 0.8 * k * 0.01))
        obs.step(inp, out)
        assert out.mode != Mode.DECOUPLED, k


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_never_yields_a_valid_output(bad):
    obs, inp, out = started()
    inp.engine_torque_nm = bad
    obs.step(inp, out)
    assert not out.valid and out.mode == Mode.INVALID


@pytest.mark.parametrize("accel_rad_s2", [0.0, 0.3, -0.2])
def test_the_first_slope_is_the_wheel_side_balance_not_a_level_road(accel_rad_s2):
    """Wheel speeds before the first estimate (the converter still open, EC1's reference
    torque not yet there) give the acceleration; the engine torque that holds it on a 5 %
    grade then says the grade at once."""
    gear, grade_rad, ww0 = 4, 0.05, 10.0
    p = TABLE.gear(gear).two_mass
    i = p.i_total
    obs, out = HybridObserver(TABLE), ObserverOutputs()
    roll, drag = TABLE.resistance_roll_nm, TABLE.resistance_drag_nm_s2

    def inputs(t_s: float, coupled: bool) -> ObserverInputs:
        ww = ww0 + accel_rad_s2 * t_s
        shaft = (p.slope_gain * grade_rad + p.b_wheel * ww + roll + drag * ww * ww
                 + p.j_wheel_side * accel_rad_s2)
        u = (shaft / i + p.b_total * ww * i + p.j_engine_side * i * accel_rad_s2)
        inp = coupled_inputs(gear, ww=ww, torque_nm=u)
        inp.coupled = coupled
        inp.gear = gear if coupled else 0
        return inp

    t = 0.0
    while t < 1.2:  # decoupled: the slope is not estimated yet
        obs.step(inputs(t, False), out)
        assert math.isnan(out.road_slope_rad)
        t += TABLE.period_s
    obs.step(inputs(t, True), out)
    assert out.road_slope_rad == pytest.approx(grade_rad, abs=0.002)


def test_with_no_wheel_speeds_before_it_the_first_slope_is_a_level_road():
    obs, out = HybridObserver(TABLE), ObserverOutputs()
    obs.step(coupled_inputs(4, ww=10.0, torque_nm=800.0), out)
    assert out.road_slope_rad == pytest.approx(0.0, abs=1e-3)


def test_reinitialises_from_measurements_when_a_gear_engages_and_keeps_the_slope():
    obs, inp, out = started(gear=4, ww=12.0, torque_nm=800.0)
    obs.x[4] = 0.02  # a slope estimate from before the shift
    inp.coupled = False
    obs.step(inp, out)
    assert not out.valid
    up = coupled_inputs(5, ww=12.0, torque_nm=800.0)
    for _ in range(TRANSIENT_TICKS + 1):
        obs.step(up, out)
    assert out.valid and out.gear == 5 and out.mode == Mode.CONTACT
    assert out.engine_speed_rad_s == pytest.approx(12.0 * V.total_ratio(5), rel=0.01)
    # the start is u·i; the transient gains then trust these speeds (constant, though the
    # torque would accelerate the truck) and take part of it out
    assert 0.0 < out.shaft_torque_nm < 1.05 * 800.0 * V.total_ratio(5)
    assert obs.x[4] == pytest.approx(0.02, abs=0.005)


def test_claims_no_torque_for_one_period_of_the_first_mode_after_a_gear_engages():
    obs, inp, out = started(gear=4, ww=12.0, torque_nm=800.0, settle_periods=1.0)
    assert not out.valid and math.isnan(out.shaft_torque_nm) and out.mode == Mode.CONTACT
    inp.coupled = False
    obs.step(inp, out)
    up = coupled_inputs(5, ww=12.0, torque_nm=800.0)
    # gear 5's first driveline mode is at 1.6 Hz for this truck: about 62 ticks of 10 ms
    settle_ticks = round(1.0 / (first_mode_hz(TABLE.gear(5)) * TABLE.period_s))
    assert 50 <= settle_ticks <= 80
    for _ in range(settle_ticks):
        obs.step(up, out)
        assert not out.valid and math.isnan(out.shaft_torque_nm)
        assert out.gear == 5 and out.mode == Mode.CONTACT  # the mode is known, the torque not yet
    obs.step(up, out)
    assert out.valid and math.isfinite(out.shaft_torque_nm)


def test_a_valid_torque_within_0_3_s_of_an_engagement_from_the_transient_gains():
    obs, inp, out = started(gear=4, ww=12.0, torque_nm=800.0)
    inp.coupled = False
    obs.step(inp, out)
    up = coupled_inputs(5, ww=12.0, torque_nm=800.0)
    ticks = 0
    while True:
        obs.step(up, out)
        ticks += 1
        if out.valid:
            break
        assert out.mode == Mode.CONTACT and math.isnan(out.shaft_torque_nm)
    assert ticks * TABLE.period_s <= 0.3
    assert ticks == TRANSIENT_TICKS + 1
    assert 0.0 < out.shaft_torque_nm < 1.05 * 800.0 * V.total_ratio(5)


def test_transient_gains_are_larger_than_the_steady_ones_and_tend_to_them():
    co = TABLE.gear(4).contact
    first, last = co.transient[0]["both"], co.transient[-1]["both"]
    steady = co.gains["both"]
    twist = tm.IDX_DTHETA
    assert np.abs(first[twist]).max() > 3.0 * np.abs(steady[twist]).max()
    assert (np.abs(last[twist] - steady[twist]).max()
            < np.abs(first[twist] - steady[twist]).max())
    assert TABLE.gear(4).backlash.transient == ()


def test_engaged_during_a_shift_runs_the_filter_but_claims_no_torque():
    obs, inp, out = started(gear=4, ww=12.0, torque_nm=800.0)
    inp.coupled = False
    obs.step(inp, out)
    up = coupled_inputs(5, ww=12.0, torque_nm=800.0)
    up.coupled, up.engaged = False, True  # clutch closed, ETC1 still says shift in process
    for _ in range(TRANSIENT_TICKS + 5):
        obs.step(up, out)
        assert not out.valid and out.mode == Mode.DECOUPLED
    up.coupled = True  # the shift ends: the transient has already run
    obs.step(up, out)
    assert out.valid and 0.0 < out.shaft_torque_nm < 1.05 * 800.0 * V.total_ratio(5)


def _shift_ramp_down(claim_through_shift: bool):
    """A driveline coupled in gear 4, then ETC1's 'shift in process' with the clutch still
    closed (an AMT ramping the engine torque down). The engine speed is held while the torque
    ramps, which no engine does: the consistency check is off so as not to judge that."""
    obs = HybridObserver(TABLE, claim_through_shift=claim_through_shift,
                         consistency_engine_rad_s=0.0)
    inp, out = coupled_inputs(4, ww=12.0, torque_nm=800.0), ObserverOutputs()
    for _ in range(TRANSIENT_TICKS + 20):
        obs.step(inp, out)
    assert out.valid
    inp.coupled, inp.engaged = False, True
    return obs, inp, out


def test_an_amt_keeps_claiming_through_a_shifts_ramp_down_until_the_clutch_opens():
    """... the torque it would claim with the shift not flagged."""
    obs, inp, out = _shift_ramp_down(claim_through_shift=True)
    ref, ref_inp, ref_out = _shift_ramp_down(claim_through_shift=False)
    ref_inp.coupled = True
    claimed = []
    for torque_nm in (800.0, 600.0, 400.0, 200.0):
        inp.engine_torque_nm = ref_inp.engine_torque_nm = torque_nm
        for _ in range(5):
            obs.step(inp, out)
            ref.step(ref_inp, ref_out)
            assert out.valid and out.mode == Mode.CONTACT
            assert out.shaft_torque_nm == ref_out.shaft_torque_nm
        claimed.append(out.shaft_torque_nm)
    assert claimed == sorted(claimed, reverse=True)
    inp.engaged = False  # the clutch opens
    obs.step(inp, out)
    assert not out.valid and out.mode == Mode.DECOUPLED


def test_a_driveline_with_a_converter_claims_nothing_while_a_shift_is_in_process():
    obs, inp, out = _shift_ramp_down(claim_through_shift=False)
    for _ in range(5):
        obs.step(inp, out)
        assert not out.valid and math.isnan(out.shaft_torque_nm)
        assert out.mode == Mode.DECOUPLED


def test_an_amts_ramp_back_up_after_the_clutch_closed_is_not_claimed():
    """Claiming through a shift needs the model to have seen the driveline coupled since it
    started again: after an engagement the driveline rings while the torque ramps up."""
    obs, inp, out = _shift_ramp_down(claim_through_shift=True)
    inp.engaged = False
    obs.step(inp, out)
    up = coupled_inputs(5, ww=12.0, torque_nm=800.0)
    up.coupled, up.engaged = False, True
    for _ in range(TRANSIENT_TICKS + 30):
        obs.step(up, out)
        assert not out.valid and out.mode == Mode.DECOUPLED
    up.coupled = True
    obs.step(up, out)
    assert out.valid
    up.coupled = False  # the next shift begins: claimed again
    obs.step(up, out)
    assert out.valid


def test_after_invalid_inputs_a_shift_in_process_is_not_claimed_until_coupled_again():
    obs, inp, out = _shift_ramp_down(claim_through_shift=True)
    inp.valid = False
    obs.step(inp, out)
    inp.valid = True
    for _ in range(TRANSIENT_TICKS + 30):
        obs.step(inp, out)
        assert not out.valid


def _steady_drive(obs, ticks: int, gear: int = 8, ww: float = 20.0, torque_nm: float = 900.0,
                  ratio_error: float = 0.0):
    """Constant speed and torque; the wheel sensor reads ``1 + ratio_error`` times the engine's
    speed over i (a rolling radius that much off)."""
    inp, out = coupled_inputs(gear, ww=ww, torque_nm=torque_nm), ObserverOutputs()
    inp.wheel_speed_rad_s = ww * (1.0 + ratio_error)
    for _ in range(ticks):
        obs.step(inp, out)
    return inp, out


def test_a_speed_ratio_error_is_learned_and_does_not_become_a_torque_bias():
    obs = HybridObserver(TABLE)
    ref = HybridObserver(TABLE, hybrid=False)  # the linear baseline learns nothing
    _, out = _steady_drive(obs, 2000, ratio_error=0.005)
    _, out_ref = _steady_drive(ref, 2000, ratio_error=0.005)
    assert obs.ratio_error_est == pytest.approx(0.005, abs=0.0005)
    assert out.ratio_error_est == obs.ratio_error_est
    p = TABLE.gear(8).two_mass
    quasi_static = p.i_total * (900.0 - p.b_total * 20.0 * p.i_total)  # engine losses out
    # an 0.5 % ratio error is about 1.7 kN m of torque bias in gear 8 for a filter that
    # trusts the vehicle file
    assert abs(out_ref.shaft_torque_nm - quasi_static) > 1000.0
    assert out.shaft_torque_nm == pytest.approx(quasi_static, abs=300.0)


def test_each_gear_keeps_its_own_ratio_error_and_a_new_gear_starts_from_the_last():
    obs = HybridObserver(TABLE)
    _steady_drive(obs, 2000, gear=8, ratio_error=0.005)
    assert obs.ratio_error_est == pytest.approx(0.005, abs=0.0005)
    # gear 9 not driven yet: it starts from gear 8's value (a radius error is every gear's)
    # and learns its own
    inp, out = coupled_inputs(9, ww=20.0, torque_nm=900.0), ObserverOutputs()
    obs.step(inp, out)
    assert obs.ratio_error_est == pytest.approx(0.005, abs=0.0005)
    _steady_drive(obs, 3000, gear=9, ratio_error=0.012)
    assert obs.ratio_error_est == pytest.approx(0.012, abs=0.001)
    _steady_drive(obs, 1, gear=8, ratio_error=0.005)  # back in gear 8: its own value again
    assert obs.ratio_error_est == pytest.approx(0.005, abs=0.0005)
    by_gear = obs.learned()["ratio_error_by_gear"]
    assert by_gear[8] == pytest.approx(0.012, abs=0.001) and by_gear[0] is None


def test_no_ratio_is_learned_from_a_mismatch_near_zero_shaft_torque():
    """Near zero shaft torque the truth may rattle through its backlash while the model holds
    contact; its speed mismatch then is no ratio error (a campaign case in gear 2 learned
    +0.4 % from it with an engine-torque gate, whose losses ate most of its 370 N m)."""
    obs = HybridObserver(TABLE)
    p = TABLE.gear(2).two_mass
    idle_push = p.b_total * 6.0 * p.i_total + 50.0  # the engine's own losses, and a little
    _steady_drive(obs, 2000, gear=2, ww=6.0, torque_nm=idle_push, ratio_error=0.01)
    assert obs.ratio_error_est == 0.0
    obs2 = HybridObserver(TABLE)
    _steady_drive(obs2, 2000, gear=2, ww=6.0, torque_nm=idle_push + 800.0, ratio_error=0.01)
    assert obs2.ratio_error_est == pytest.approx(0.01, abs=0.001)


def test_settling_counts_again_from_the_end_of_a_shift():
    """An automatic engages long before ETC1 ends its shift, the driveline still ringing:
    ``settle_periods`` then runs from the end of the shift, not from the engagement."""
    obs, inp, out = started(gear=4, ww=12.0, torque_nm=800.0, settle_periods=1.0)
    inp.coupled = False
    obs.step(inp, out)
    up = coupled_inputs(5, ww=12.0, torque_nm=800.0)
    up.coupled, up.engaged = False, True
    settle_ticks = round(1.0 / (first_mode_hz(TABLE.gear(5)) * TABLE.period_s))
    for _ in range(settle_ticks + 10):  # longer than the settling from the engagement
        obs.step(up, out)
    up.coupled = True
    for _ in range(settle_ticks):
        obs.step(up, out)
        assert not out.valid
    obs.step(up, out)
    assert out.valid and math.isfinite(out.shaft_torque_nm)


def test_backlash_is_learned_only_where_the_wheel_speed_resolves_the_first_mode():
    """From reversals, in the half period of the first mode after a re-contact: with 100 ms
    wheel speeds the fast gears' half period holds fewer than three (the recorded truck's
    ringing passed for reversals there and ran the estimate to its bound)."""
    fast = HybridObserver(TABLE)
    assert all(g.learn_resolved for g in fast._gears)  # 20 ms HRW
    slow_table = design_table(V, DesignSettings(period_s=0.01, wheel_speed_period_s=0.1),
                              created="2026-01-01T00:00:00Z")
    slow = HybridObserver(slow_table)
    resolved = [g.learn_resolved for g in slow._gears]
    assert resolved[0] and not resolved[-1]
    assert resolved == sorted(resolved, reverse=True)  # the first mode is faster in high gears


def test_a_reversal_window_moves_the_kept_backlash_from_its_own_value_not_the_models():
    """After a shift the model's gap may have been widened for the drive while the estimate a
    restart keeps was not (EARLY_KEEP_RATE). The window after a re-contact measures the
    truth's gap; the model's gap and the kept estimate each move half the way to it from
    where they are, so the kept one is not pulled up to the model's wider gap."""
    obs = HybridObserver(TABLE)
    bl = V.backlash.half_rad
    obs.set_backlash_half(2.0 * bl)  # the model's gap, as a firing after a shift leaves it
    obs._bl_kept = bl
    obs._learn_sign, obs._learn_sum = 1.0, 2.0 * 0.5 * bl  # the truth's gap: 1.5 bl
    obs._learn_from_window()
    assert obs._bl == pytest.approx(1.75 * bl)
    assert obs.backlash_half_rad_est == pytest.approx(1.25 * bl)
    assert obs.learned()["backlash_half_rad_est"] == pytest.approx(1.25 * bl)


def test_learned_values_restore_within_their_bounds():
    obs = HybridObserver(TABLE)
    bl = V.backlash.half_rad
    obs.restore({"backlash_half_rad_est": 10.0, "ratio_error_est": -0.2})
    assert obs.backlash_half_rad_est == pytest.approx(3.0 * bl)
    assert obs.ratio_error_est == pytest.approx(-0.05)
    obs.restore({"backlash_half_rad_est": 0.5 * bl, "ratio_error_est": 0.004,
                 "torque_offset_nm_est": -35.0, "torque_scale_est": 0.02})
    assert obs.learned() == {"backlash_half_rad_est": pytest.approx(0.5 * bl),
                             "ratio_error_est": pytest.approx(0.004),
                             "ratio_error_by_gear": [None] * TABLE.n_gears,
                             "torque_offset_nm_est": pytest.approx(-35.0),
                             "torque_scale_est": pytest.approx(0.02),
                             # an older state file: nothing kept of how sure the filter was
                             "inertia_error_est": 0.0,
                             "torque_filter_cov": list(HybridObserver(TABLE)._fe_p)}
    g = TABLE.gear(8).two_mass
    assert obs._gears[7].alpha == pytest.approx(g.alpha - bl + 0.5 * bl)
    # per gear: a gear's own value comes back when it is engaged again, bounded too
    by_gear = [None] * TABLE.n_gears
    by_gear[2], by_gear[7] = 0.01, 0.3
    obs.restore({"backlash_half_rad_est": bl, "ratio_error_est": 0.0,
                 "ratio_error_by_gear": by_gear})
    obs._select_ratio_gear(3)
    assert obs.ratio_error_est == pytest.approx(0.01)
    obs._select_ratio_gear(8)
    assert obs.ratio_error_est == pytest.approx(0.05)
    assert obs.learned()["ratio_error_by_gear"][2] == pytest.approx(0.01)
    obs.restore({"torque_scale_est": -1.0})
    assert obs.torque_scale_est == -observer_mod.SCALE_MAX


def test_torque_is_continuous_across_a_gear_change_without_decoupling():
    obs, inp, out = started(gear=4, ww=12.0, torque_nm=800.0)
    for _ in range(200):
        obs.step(inp, out)
    before = out.shaft_torque_nm
    # the same wheel torque, now through gear 5 (a power shift of an automatic)
    up = coupled_inputs(5, ww=12.0, torque_nm=800.0 * V.total_ratio(4) / V.total_ratio(5))
    obs.step(up, out)
    assert out.valid and out.gear == 5
    assert out.shaft_torque_nm == pytest.approx(before, rel=0.02)


def test_a_single_wheel_speed_glitch_is_left_out_not_corrected_with():
    """Two observers on the same drive, one sees a single 250 km/h wheel speed: the same
    estimates, tick for tick, to within 1 %."""
    (obs, inp, out), (ref, inp_ref, out_ref) = started(gear=4), started(gear=4)
    for n in range(150):
        inp.wheel_speed_rad_s = 70.0 if n == 100 else inp_ref.wheel_speed_rad_s
        obs.step(inp, out)
        ref.step(inp_ref, out_ref)
        assert out.valid and out.shaft_torque_nm == pytest.approx(out_ref.shaft_torque_nm,
                                                                  rel=0.01)
    assert obs.outliers == 1 and ref.outliers == 0 and obs.resets == 0


def test_divergence_resets_from_measured_speeds_and_is_counted():
    obs, inp, out = started()
    for _ in range(50):
        obs.step(inp, out)
    for _ in range(60):
        # a model that keeps running away from the measurements (e.g. a wrong table)
        obs.x[1] += 50.0
        obs.x[0] += 50.0 * V.total_ratio(4)
        obs.step(inp, out)
        if obs.resets:
            break
    obs.step(inp, out)
    assert obs.resets >= 1 and out.resets == obs.resets
    assert out.wheel_speed_rad_s == pytest.approx(10.0, abs=0.5)


def test_static_estimator_is_engine_torque_times_total_ratio():
    est, inp, out = StaticEstimator(TABLE), coupled_inputs(3, torque_nm=1000.0), ObserverOutputs()
    est.step(inp, out)
    assert out.valid and out.shaft_torque_nm == pytest.approx(1000.0 * V.total_ratio(3))
    inp.coupled = False
    est.step(inp, out)
    assert not out.valid


def test_static_estimator_claims_no_torque_that_overflows_through_the_ratio():
    est, out = StaticEstimator(TABLE), ObserverOutputs()
    est.step(coupled_inputs(1, torque_nm=1e307), out)  # finite; × 39 is inf
    assert not out.valid and math.isnan(out.shaft_torque_nm)


def test_make_estimator_names():
    assert make_estimator("hybrid", TABLE).hybrid
    assert not make_estimator("linear", TABLE).hybrid
    assert make_estimator("linear", TABLE, claim_through_shift=True)._claim_shift
    with pytest.raises(ValueError, match="unknown observer"):
        make_estimator("ekf", TABLE)


# -- accuracy on the observer's own (two-mass, backlash) model ---------------------------------

def _two_mass_truth_run(kind: str, gear: int = 4, seed: int = 1, offset_nm: float = 0.0,
                        obs=None, stiffness_scale: float = 1.0):
    """Integrate the continuous two-mass backlash model finely and observe it at 10 ms (with
    ``obs``, else a new estimator of ``kind``); the engine torque signal claims ``offset_nm``
    more than the engine gives; the truth's shaft is ``stiffness_scale`` times as stiff as
    the model's."""
    p = tm.derive_two_mass(V, gear)
    p = dataclasses.replace(p, k_drivel=p.k_drivel * stiffness_scale)
    kc = p.k_drivel / p.c_drivel
    dt, T, sub = 1e-4, 10.0, 100
    pts = [(0, 300), (3, 300), (3.3, 1800), (6, 1800), (6.2, -150), (8, -150), (8.3, 1000)]

    def u_of(t):
        for (t0, u0), (t1, u1) in itertools.pairwise(pts):
            if t0 <= t <= t1:
                return u0 + (u1 - u0) * (t - t0) / (t1 - t0)
        return pts[-1][1]

    ww0 = 30 / 3.6 / V.vehicle.wheel_radius_m
    x = [ww0 * p.i_total, ww0, p.alpha + 300 * p.i_total / p.k_drivel, p.alpha]
    obs = make_estimator(kind, TABLE) if obs is None else obs
    inp = coupled_inputs(gear)
    out = ObserverOutputs()
    rng = np.random.default_rng(seed)
    truth, est, in_bl = [], [], []
    for k in range(int(T / 0.01)):
        inp.engine_torque_nm = u_of(k * 0.01) + offset_nm
        inp.engine_speed_rad_s = x[0] + rng.normal(0, 0.05)
        inp.wheel_speed_new = k % 2 == 0
        h = x[0] / p.i_total - x[1] + kc * (x[2] - x[3])
        contact = (x[3] >= p.alpha and h > 0) or (x[3] <= -p.alpha and h < 0)
        # the sensor is on the rim, inside the compliance (two_mass.c_measured)
        rim = x[1] + (p.rim_share * (x[0] / p.i_total - x[1]) if contact else 0.0)
        inp.wheel_speed_rad_s = rim + rng.normal(0, 0.01)
        obs.step(inp, out)
        truth.append(p.c_drivel * h if contact else 0.0)
        est.append(out.shaft_torque_nm)
        in_bl.append(not contact)
        for s in range(sub):
            u = u_of(k * 0.01 + s * dt)
            h = x[0] / p.i_total - x[1] + kc * (x[2] - x[3])
            tbd = min(0.0, h) if x[3] >= p.alpha else (max(0.0, h) if x[3] <= -p.alpha else h)
            ts = p.c_drivel * (h - tbd)
            res = tm.resistance_torque(V, x[1])
            x[0] += dt * (u - ts / p.i_total - p.b_total * x[0]) / p.j_engine_side
            x[1] += dt * (ts + res) / p.j_wheel_side
            x[2] += dt * (x[0] / p.i_total - x[1])
            x[3] = min(max(x[3] + dt * tbd, -p.alpha), p.alpha)
    if isinstance(obs, HybridObserver):
        assert out.torque_offset_nm_est == obs.torque_offset_nm_est
    return np.array(truth), np.array(est), np.array(in_bl)


def test_hybrid_tracks_its_own_model_through_the_backlash_better_than_linear():
    truth, est, in_bl = _two_mass_truth_run("hybrid")
    _, est_lin, _ = _two_mass_truth_run("linear")
    m = slice(200, None)
    peak = np.max(np.abs(truth[m]))
    published = np.isfinite(est[m])  # not the last ticks before a stop (APPROACH_TICKS)
    assert published.mean() > 0.95
    rms = np.sqrt(np.mean((est[m] - truth[m])[published] ** 2))
    assert in_bl[m].any() and peak > 10000
    assert rms < 0.02 * peak
    window = (np.convolve(in_bl, np.ones(21), mode="same") > 0) & np.isfinite(est)
    window[:200] = False
    err_h = np.max(np.abs(est[window] - truth[window]))
    err_l = np.max(np.abs(est_lin[window] - truth[window]))
    assert err_h < 0.5 * err_l


def _published_rms(truth: np.ndarray, *ests: np.ndarray, from_tick: int = 200) -> list[float]:
    """Each estimate's RMS error from ``from_tick`` on (2 s), over the ticks all of them
    published."""
    shown = np.logical_and.reduce([np.isfinite(e) for e in ests])
    shown[:from_tick] = False
    return [float(np.sqrt(np.mean((e[shown] - truth[shown]) ** 2))) for e in ests]


def test_on_a_softer_shaft_than_the_files_the_engine_sides_share_brings_the_torque_closer(
        monkeypatch):
    """The model's twist lags a shaft 0.8x as stiff; the engine speed says so first."""
    truth, est, _ = _two_mass_truth_run("hybrid", stiffness_scale=0.8)
    monkeypatch.setattr(observer_mod, "ENGINE_SIDE_SHARE", 0.0)
    _, est_model_only, _ = _two_mass_truth_run("hybrid", stiffness_scale=0.8)
    with_share, model_only = _published_rms(truth, est, est_model_only)
    assert with_share < 0.9 * model_only


def test_the_engine_sides_share_is_the_hybrids_alone(monkeypatch):
    _, est, _ = _two_mass_truth_run("linear", stiffness_scale=0.8)
    monkeypatch.setattr(observer_mod, "ENGINE_SIDE_SHARE", 0.0)
    _, est_off, _ = _two_mass_truth_run("linear", stiffness_scale=0.8)
    assert np.array_equal(est, est_off, equal_nan=True)


def test_an_engine_torque_offset_is_learned_in_the_backlash_and_taken_out(monkeypatch):
    obs = HybridObserver(TABLE)
    assert obs.torque_offset_nm_est == 0.0
    truth, est, _ = _two_mass_truth_run("hybrid", offset_nm=60.0, obs=obs)
    _, est_clean, _ = _two_mass_truth_run("hybrid")
    monkeypatch.setattr(observer_mod, "BIAS_MIN_BACKLASH_TICKS", 1 << 30)  # never learned
    _, est_unlearned, _ = _two_mass_truth_run("hybrid", offset_nm=60.0)
    # learned only on the backlash stays that end at a stop, less their first and last ticks:
    # most of it within 10 s of a driveline that rattles through its backlash
    assert 30.0 < obs.torque_offset_nm_est < 72.0

    # from 3 s on (after a few crossings of the backlash), on the ticks all three published
    learned, clean, unlearned = _published_rms(truth, est, est_clean, est_unlearned,
                                               from_tick=300)
    # unlearned, the 60 N m are 60 i at the wheels in contact
    assert unlearned > 1.5 * clean
    assert learned < clean + 0.67 * (unlearned - clean)


def test_the_torque_offset_is_learned_only_in_backlash_mode_and_never_by_the_baselines():
    obs = HybridObserver(TABLE)
    _steady_drive(obs, 2000, torque_nm=960.0)  # contact: an offset and a slope look alike
    assert obs.torque_offset_nm_est == 0.0
    lin = HybridObserver(TABLE, hybrid=False)
    _two_mass_truth_run("linear", offset_nm=60.0, obs=lin)
    assert lin.torque_offset_nm_est == 0.0
    obs.restore({"torque_offset_nm_est": 1e6})
    assert obs.torque_offset_nm_est == observer_mod.BIAS_MAX_NM
    lin.restore({"torque_offset_nm_est": 50.0})
    assert lin.torque_offset_nm_est == 0.0


def _ended_stay(obs: HybridObserver, gear_index: int, n: int, error_nm: float,
                claimed_nm: float = 300.0, shallow: bool = False) -> float:
    """A backlash stay of ``n`` counted ticks whose engine torque error averaged ``error_nm``
    ends at a stop (``shallow``: the one it left, hardly leaving it); the offset estimate
    after it."""
    obs._bias_sum, obs._bias_u, obs._bias_n = n * error_nm, n * claimed_nm, n
    obs._stay_update(obs._gears[gear_index], n, shallow)
    return obs.torque_offset_nm_est


def test_a_long_backlash_stay_teaches_most_of_the_offset_and_a_short_one_little():
    resolved = next(k for k, g in enumerate(HybridObserver(TABLE)._gears) if g.learn_resolved)
    # 50 ticks: the stays the truth spent in its gap scatter by some 4-10 N m (STAY_*)
    assert _ended_stay(HybridObserver(TABLE), resolved, 50, 50.0) > 0.8 * 50.0
    # 3 ticks: mostly the switch's transient
    assert _ended_stay(HybridObserver(TABLE), resolved, 3, 50.0) < 0.3 * 50.0
    # a stay that hardly left the stop it came back to may be a truth that never left it
    assert _ended_stay(HybridObserver(TABLE), resolved, 50, 50.0, shallow=True) < 0.6 * 50.0
    # the second of two equal stays adds less: the filter knows the offset better by then
    obs = HybridObserver(TABLE)
    first = _ended_stay(obs, resolved, 20, 50.0)
    second = _ended_stay(obs, resolved, 20, 50.0 - first) - first
    assert 0.0 < second < 50.0 - first


def test_a_stay_on_a_heavier_engine_teaches_its_inertia_not_a_scale_of_eec1():
    """In the gap the engine side turns free: an engine 10 % heavier than the file's gives a
    stay an error of 10 % of the engine's share of J ω̇, which is no error of EEC1's. The
    stay carries that share as δ's regressor, so δ takes part of it and the scale, which
    contact applies to every torque, less than it would without."""
    gears = HybridObserver(TABLE)._gears
    k = next(k for k, g in enumerate(gears) if g.learn_resolved)
    share = TABLE.engine_inertia_kg_m2 / TABLE.gear(gears[k].gear).two_mass.j_engine_side
    claimed = 1500.0
    error = 0.1 * share * claimed  # b ω left out: the stay's engine speeds are 0 here
    learned = []
    for with_inertia in (True, False):
        obs = HybridObserver(TABLE)
        if not with_inertia:
            obs._fe_j = 0.0  # a table without the engine's inertia: no δ regressor
        _ended_stay(obs, k, 50, error, claimed_nm=claimed)
        learned.append((obs.torque_scale_est, obs._fe_dj))
    (scale, delta), (scale_without, delta_without) = learned
    assert delta > 0.02 and delta_without == 0.0
    assert 0.0 < scale < 0.8 * scale_without


def test_a_gear_whose_wheel_speeds_do_not_resolve_it_learns_the_offset_from_a_stay_less():
    gears = HybridObserver(TABLE)._gears
    resolved = next(k for k, g in enumerate(gears) if g.learn_resolved)
    unresolved = next((k for k, g in enumerate(gears) if not g.learn_resolved), None)
    if unresolved is None:  # HRW resolves every gear of the shipped table: make one
        unresolved = resolved
        obs = HybridObserver(TABLE)
        obs._gears[unresolved].learn_resolved = False
    else:
        obs = HybridObserver(TABLE)
    assert 0.0 < _ended_stay(obs, unresolved, 20, 50.0) < _ended_stay(
        HybridObserver(TABLE), resolved, 20, 50.0)


def test_the_offset_filter_still_learns_after_a_long_drive(monkeypatch):
    """Without a floor on its variance the filter would, after a few thousand stays, take no
    notice of an EEC1 error that moved (``FREE_P_BIAS_MIN_NM``)."""
    def moved_by_a_change_after(n_stays: int) -> float:
        obs = HybridObserver(TABLE)
        for _ in range(n_stays):
            obs._free_update(60.0, 300.0, 0.0, 20.0)
        before = obs.torque_offset_nm_est
        obs._free_update(0.0, 300.0, 0.0, 20.0)
        return before - obs.torque_offset_nm_est

    assert moved_by_a_change_after(3000) > 0.15 * 60.0
    monkeypatch.setattr(observer_mod, "FREE_P_BIAS_MIN_NM", 0.0)
    assert moved_by_a_change_after(3000) < 0.02 * 60.0


def test_a_restart_keeps_how_sure_the_offset_filter_was_with_a_little_more_doubt():
    """A drive's rows leave the (β, s, δ) filter surer than its prior; the state file keeps
    that, and the next drive starts from it plus ``RESTART_Q_*``, never above the prior. A
    restart that forgot it gave every drive's rows a prior's weight: the learned values never
    settled, and a truck got worse the longer it drove (accuracy.md, "Session 21")."""
    first = HybridObserver(TABLE)
    for _ in range(40):  # an upshift's neutral, a stay, a rev-up: all three states told apart
        for u, a in ((0.0, -500.0), (600.0, 0.0), (1200.0, 300.0)):
            first._free_update(40.0 + 0.02 * u + 0.05 * a, u, a, 20.0)
    kept = first.learned()
    assert kept["inertia_error_est"] == pytest.approx(0.05, abs=0.01)
    prior = HybridObserver(TABLE)._fe_p
    second = HybridObserver(TABLE)
    second.restore(kept)
    p, k = second._fe_p, kept["torque_filter_cov"]
    assert p[0] == pytest.approx(k[0] + observer_mod.RESTART_Q_BIAS_NM ** 2)
    assert p[3] == pytest.approx(k[3] + observer_mod.RESTART_Q_SCALE ** 2)
    assert p[5] == pytest.approx(k[5] + observer_mod.RESTART_Q_INERTIA ** 2)
    assert p[5] < 0.1 * prior[5]
    assert second.learned()["inertia_error_est"] == kept["inertia_error_est"]
    # the next drive's neutral disagrees by 60 N m: the filter that kept how sure it was of
    # the engine's inertia reads it as the offset having moved; one an older state file (no
    # covariance) handed on puts most of it into the inertia, which contact never uses
    older = HybridObserver(TABLE)
    older.restore({k: v for k, v in kept.items() if k != "torque_filter_cov"})
    moved = []
    for obs in (second, older):
        b0, s0, d0 = obs.torque_offset_nm_est, obs.torque_scale_est, obs._fe_dj
        obs._free_update(b0 + 600.0 * s0 - 500.0 * d0 + 60.0, 600.0, -500.0, 20.0)
        moved.append((obs.torque_offset_nm_est - b0, obs._fe_dj - d0))
    (b_kept, d_kept), (b_older, d_older) = moved
    assert abs(d_kept) < 0.25 * abs(d_older)
    assert b_kept > b_older > 0.0


@pytest.mark.parametrize("cov", [
    [1.0, 0.0, 0.0, 1e-4],  # not six numbers
    [100.0, 0.0, 0.0, float("nan"), 0.0, 1e-3],
    [-4000.0, 0.0, 0.0, -1.0, 0.0, -1.0],  # no covariance, even with the restart's doubt
    [100.0, 1e6, 0.0, 1e-4, 0.0, 1e-3],  # |ρ| far beyond 1
    "not a list",
])
def test_a_kept_covariance_that_is_none_starts_the_filter_from_its_prior(cov):
    obs = HybridObserver(TABLE)
    obs.restore({"torque_offset_nm_est": 20.0, "torque_filter_cov": cov,
                 "inertia_error_est": 0.05})
    assert obs._fe_p == HybridObserver(TABLE)._fe_p
    assert obs.torque_offset_nm_est == 20.0
    assert obs.learned()["inertia_error_est"] == 0.0


def test_a_restart_bounds_the_kept_inertia_error_and_the_doubt_by_the_prior():
    obs = HybridObserver(TABLE)
    prior = list(obs._fe_p)
    # a kept covariance already at the prior: the restart's doubt does not take it beyond,
    # and a correlation in it survives the bounding (D P D)
    rho = 0.5
    kept = [prior[0], rho * math.sqrt(prior[0] * prior[3]), 0.0, prior[3], 0.0, prior[5]]
    obs.restore({"torque_filter_cov": kept, "inertia_error_est": 7.0})
    p = obs._fe_p
    assert p[0] == pytest.approx(prior[0]) and p[3] == pytest.approx(prior[3])
    assert p[5] == pytest.approx(prior[5])
    assert p[1] / math.sqrt(p[0] * p[3]) == pytest.approx(
        rho * math.sqrt(prior[0] * prior[3])
        / math.sqrt((prior[0] + observer_mod.RESTART_Q_BIAS_NM ** 2)
                    * (prior[3] + observer_mod.RESTART_Q_SCALE ** 2)))
    assert obs.learned()["inertia_error_est"] == observer_mod.INERTIA_ERROR_MAX


def _free_engine_run(obs: HybridObserver, offset_nm: float, scale: float = 0.0,
                     ticks: int = 20, torque_end_nm: float = -250.0, grip_nm_s: float = 0.0,
                     grip_after: int = 10**9, end: bool = True,
                     inertia_scale: float = 1.0) -> None:
    """An AMT's neutral: the engine (the table's J × ``inertia_scale`` and b alone) follows a
    true torque that goes from 0 toward ``torque_end_nm`` (a 40 ms lag); the claimed torque is
    off by ``offset_nm + scale · claimed``; from tick ``grip_after`` a clutch closing adds a
    torque ramping at ``grip_nm_s``. Ends with the driveline coupled again if ``end``."""
    j, b, dt = TABLE.engine_inertia_kg_m2, TABLE.engine_loss_nm_s_rad, TABLE.period_s
    j *= inertia_scale
    we, u, grip = 150.0, 0.0, 0.0
    inp = ObserverInputs(wheel_speed_rad_s=10.0, gear=0, valid=True, clutch_open=True,
                         engine_speed_new=True, wheel_speed_new=True)
    out = ObserverOutputs()
    for k in range(ticks):
        inp.engine_speed_rad_s = we
        inp.engine_torque_nm = (u + offset_nm) / (1.0 - scale)
        obs.step(inp, out)
        assert not out.valid
        for _ in range(100):  # the engine over the tick, fine steps
            if k >= grip_after:
                grip += grip_nm_s * dt / 100
            u += (torque_end_nm - u) * (dt / 100) / 0.04
            we += (u - b * we - grip) / j * dt / 100
    if end:
        obs.step(coupled_inputs(4), out)


def _claimed_error(obs: HybridObserver, claimed_nm: float) -> float:
    return obs.torque_offset_nm_est + obs.torque_scale_est * claimed_nm


def test_the_torque_offset_is_measured_on_the_free_engine_while_an_amt_synchronises():
    """An upshift's neutral (J ω̇ < 0 near −250 N m) and a downshift's rev-up (J ω̇ > 0 up to
    1.5 kN m) together pin an EEC1 offset at every torque."""
    obs = HybridObserver(TABLE)
    _free_engine_run(obs, offset_nm=45.0, ticks=30)
    assert 0.0 < obs.torque_offset_nm_est < 45.0  # one neutral: shared with the inertia
    _free_engine_run(obs, offset_nm=45.0, torque_end_nm=1500.0)
    for claimed in (-250.0, 300.0, 1200.0):
        assert _claimed_error(obs, claimed) == pytest.approx(45.0, abs=6.0)


def test_a_calibrated_engine_inertia_lets_one_upshift_pin_the_offset():
    """A table whose J calibrate measured to 0.2 % (``engine_inertia_rel_sd``): the prior is
    then FREE_P_INERTIA_CALIBRATED, and one upshift's neutral takes most of a 45 N m offset,
    where an uncalibrated table shares it with the inertia."""
    from dataclasses import replace
    calibrated = HybridObserver(replace(TABLE, engine_inertia_rel_sd=0.002))
    _free_engine_run(calibrated, offset_nm=45.0, ticks=30)
    plain = HybridObserver(TABLE)
    _free_engine_run(plain, offset_nm=45.0, ticks=30)
    assert calibrated.torque_offset_nm_est > 40.0 > plain.torque_offset_nm_est


def test_an_engine_heavier_than_the_file_is_not_learned_as_an_eec1_error(monkeypatch):
    """The truth's engine 10 % heavier than the table's, EEC1 exact: in a free phase that is
    10 % of J ω̇. The filter's third state takes it once an upshift and a rev-up have been
    seen, where taken as EEC1's error it would be applied in contact (FREE_P_INERTIA)."""
    def learned_error() -> tuple[list[float], float]:
        obs = HybridObserver(TABLE)
        _free_engine_run(obs, offset_nm=0.0, ticks=30, inertia_scale=1.1)
        _free_engine_run(obs, offset_nm=0.0, torque_end_nm=1500.0, inertia_scale=1.1)
        return [_claimed_error(obs, c) for c in (-250.0, 300.0, 1200.0)], obs._fe_dj

    errors, dj = learned_error()
    assert all(abs(e) < 10.0 for e in errors) and 0.06 < dj < 0.12
    monkeypatch.setattr(observer_mod, "FREE_P_INERTIA", 0.0)  # the filter without it
    errors, _ = learned_error()
    assert abs(errors[0]) > 25.0 and abs(errors[2]) > 25.0


def test_a_rev_up_and_an_upshift_split_the_eec1_error_into_offset_and_scale():
    """Claimed − true = 30 N m + 3 % of the claimed torque. A downshift's rev-up, 0.8-1.5 kN m
    claimed, measures some 66 N m, which the estimate then has near 1.2 kN m, shared between
    offset, scale and the inertia; an upshift's neutral near −250 N m then tells the offset
    apart (at 300 N m the error is 39 N m)."""
    obs = HybridObserver(TABLE)
    _free_engine_run(obs, offset_nm=30.0, scale=0.03, torque_end_nm=1500.0)
    assert 20.0 < _claimed_error(obs, 1200.0) < 30.0 + 0.03 * 1200.0  # the rest: inertia
    assert 0.0 < obs.torque_offset_nm_est < 60.0 and obs.torque_scale_est > 0.0
    _free_engine_run(obs, offset_nm=30.0, scale=0.03, torque_end_nm=-250.0, ticks=30)
    assert _claimed_error(obs, 300.0) == pytest.approx(30.0 + 0.03 * 300.0, abs=6.0)
    assert 0.0 < obs.torque_scale_est < 0.04
    assert _claimed_error(obs, -250.0) < _claimed_error(obs, 1200.0)


def test_a_rev_up_on_an_engine_lighter_than_the_file_still_teaches_the_eec1_error():
    """A downshift's rev-up: J ω̇ runs up to 1.2 kN m within the phase, so an engine 10 %
    lighter than the table's spreads its chunks' errors by some 80 N m. They are the EEC1
    error plus an inertia term: each chunk is a row of the (β, s, δ) filter, which sees the
    lighter engine and learns an error of the right sign. (One phase cannot split three
    unknowns: the priors share it. Taken as one measurement at the mean of its agreeing
    chunks, the last ones, the phase taught −17 N m at no torque and −21 at 1 kN m.)"""
    obs = HybridObserver(TABLE)
    _free_engine_run(obs, offset_nm=45.0, torque_end_nm=1500.0, inertia_scale=0.9, end=False)
    errors = [c.error_nm for c in obs._fe_chunks]
    assert max(errors) - min(errors) > 2.0 * observer_mod.FREE_AGREE_NM
    obs.step(coupled_inputs(4), ObserverOutputs())  # the phase ends
    assert obs._fe_dj < -0.03  # the lighter engine, seen
    for claimed in (0.0, 1000.0):
        assert 5.0 < _claimed_error(obs, claimed) < 45.0


def test_a_clutch_gripping_again_is_left_out_of_the_free_engine_offset():
    clean = HybridObserver(TABLE)
    _free_engine_run(clean, offset_nm=45.0, ticks=30)
    obs = HybridObserver(TABLE)
    _free_engine_run(obs, offset_nm=45.0, ticks=30, grip_nm_s=8000.0, grip_after=18)
    assert obs.torque_offset_nm_est == pytest.approx(clean.torque_offset_nm_est, abs=4.0)
    # ... and the grip alone would have taught something else: it is the check that helps
    every = HybridObserver(TABLE)
    _free_engine_run(every, offset_nm=45.0, ticks=30, grip_nm_s=8000.0, grip_after=18,
                     end=False)  # the phase's chunks, not yet judged
    mean = sum(c.error_nm for c in every._fe_chunks) / len(every._fe_chunks)
    assert abs(mean - 45.0) > 20.0


def test_no_free_engine_offset_for_the_baselines_without_the_engine_or_from_one_chunk():
    from dataclasses import replace
    lin = HybridObserver(TABLE, hybrid=False)
    _free_engine_run(lin, offset_nm=45.0)
    old_table = HybridObserver(replace(TABLE, engine_inertia_kg_m2=math.nan))
    _free_engine_run(old_table, offset_nm=45.0)
    short = HybridObserver(TABLE)  # one chunk is no run
    _free_engine_run(short, offset_nm=45.0, ticks=8)
    for obs in (lin, old_table, short):
        assert obs.torque_offset_nm_est == 0.0 and obs.torque_scale_est == 0.0


def test_a_backlash_stay_that_never_ends_at_a_stop_teaches_no_torque_offset():
    """The model mid-gap while the measured speeds move together (the truth on a stop, its
    shaft torque in the engine innovation): nothing is learned until a stop is reached."""
    obs, inp, out = started(gear=4, torque_nm=600.0)
    for _ in range(300):
        obs.x[3] = 0.0  # held mid-gap: the stay never ends
        obs.x[2] = 0.0
        obs.step(inp, out)
        assert out.mode == Mode.BACKLASH
    assert obs.torque_offset_nm_est == 0.0


@pytest.mark.parametrize("ticks_missed", [False, True])
def test_a_backlash_stay_with_missed_ticks_teaches_no_torque_offset(ticks_missed):
    """A stay that reaches a stop is learned from, unless the loop missed ticks in it (the
    service's coast over an overrun): its innovations are then the loop's timing."""
    p = TABLE.gear(4).two_mass
    obs, inp, out = started(gear=4, torque_nm=p.b_total * 10.0 * p.i_total + 60.0)
    for _ in range(120):
        obs.x[3] = 0.0  # mid-gap
        obs.x[2] = 0.0
        obs.step(inp, out)
    if ticks_missed:
        obs.discard_stay()
    inp.engine_speed_rad_s = 10.3 * p.i_total  # the sides move apart: to the stop
    modes = []
    for _ in range(100):
        obs.step(inp, out)
        modes.append(out.mode)
    assert Mode.CONTACT in modes
    assert (obs.torque_offset_nm_est == 0.0) == ticks_missed


def _held_mid_gap(torque_nm: float, ticks: int, gear: int = 4):
    """Measured speeds that move together (a driveline in contact, or one floating in its gap)
    from a model put mid-gap once: the modes it publishes and its torque estimates."""
    obs, inp, out = started(gear=gear, torque_nm=torque_nm)
    obs.x[3] = 0.0
    obs.x[2] = 0.0
    modes, torques = [], []
    for _ in range(ticks):
        obs.step(inp, out)
        modes.append(out.mode)
        torques.append(out.shaft_torque_nm)
    return obs, modes, torques


def test_a_model_stuck_in_the_gap_while_the_truth_pulls_on_a_stop_is_put_on_that_stop():
    """The engine does not speed up under 900 N m: the shaft carries it, so the truth is on
    the positive stop although the model's relative speed never takes it there."""
    p = TABLE.gear(4).two_mass
    obs, modes, torques = _held_mid_gap(900.0, 100)
    first = modes.index(Mode.CONTACT)
    assert observer_mod.STUCK_MIN_TICKS <= first <= 40  # within 0.4 s, not at once
    assert all(m == Mode.BACKLASH for m in modes[:first])
    assert all(m == Mode.CONTACT for m in modes[first:])
    assert obs.x[3] == pytest.approx(p.alpha)
    steady = (900.0 - p.b_total * 10.0 * p.i_total) * p.i_total  # the engine's balance
    assert 0.5 * steady < torques[-1] < 1.5 * steady
    assert obs.torque_offset_nm_est == 0.0  # no crossing: nothing learned from it


def test_a_long_roll_in_the_gap_with_an_unlearned_torque_offset_stays_in_the_backlash():
    """The driveline floating in its gap, the sides together, the engine torque signal 60 N m
    above the engine's own losses (an EEC1 offset of 2.6 % of reference, not learned yet):
    that is no shaft torque, and no contact for 3 s."""
    p = TABLE.gear(4).two_mass
    _, modes, _ = _held_mid_gap(p.b_total * 10.0 * p.i_total + 60.0, 300)
    assert all(m == Mode.BACKLASH for m in modes)


def test_a_table_whose_slope_is_driven_by_other_states_is_refused():
    """The step predicts [δ, v_δ] from the slope block alone (the model's structure)."""
    import copy

    table = copy.deepcopy(TABLE)
    table.gears[2].backlash.Ad[4, 1] = 1e-3  # δ driven by the wheel speed
    with pytest.raises(ValueError, match="random walk"):
        HybridObserver(table)


def _first_contact_after(t_s: float, stamps, modes) -> float:
    return next(t for t, m in zip(stamps, modes, strict=True) if t >= t_s and m == Mode.CONTACT)


@pytest.fixture(scope="module")
def late_contact():
    """The late-contact scenario (truth backlash 0.6x the file's) as a log, its truth, and a
    way to replay it through the HRW service's hybrid pipeline."""
    from simcache import simulate_cached

    from driveline_rt.offline.replay import replay_frames
    from driveline_rt.offline.simulate import LOG_EPOCH_S
    from driveline_rt.onboard.pipeline import load_runtime
    from driveline_rt.service_config import default_config_dir, load_service_config

    _, trace, frames = simulate_cached(Path(__file__).parent / "files" / "late_contact_gear4.toml")
    log = [f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames]
    cfg = load_service_config(default_config_dir() / "service.toml")
    period = cfg.config.loop.period_s

    def replay(on_pipeline=None, **kw) -> list[tuple]:
        pipe = load_runtime(cfg).pipeline("hybrid")
        if on_pipeline is not None:
            kw["on_tick"] = on_pipeline(pipe)
        return replay_frames(log, pipe, period, **kw).rows

    return trace, period, replay


def test_a_model_late_to_the_stop_of_a_smaller_gap_is_put_on_it_by_the_impact(monkeypatch,
                                                                            late_contact):
    """The truth's gap is 0.6x the file's: at the tip-in it reaches its stop while the model
    is still travelling. The engine feels the impact before the model gets there, and the check
    puts the model on that stop 5 ticks sooner than the model's own relative speed does; the
    torque in the 0.2 s after the contact is the better for it (1.0 against 3.0 kN m RMS when
    this was written, of a 6.1 kN m peak)."""
    trace, period, replay = late_contact
    # the estimate itself is judged, also on the ticks before the model's contact, which
    # the approach check would otherwise hide in both runs
    monkeypatch.setattr(observer_mod, "APPROACH_TICKS", 0.0)
    gap = trace.in_backlash.astype(bool)
    entries = trace.t_s[np.flatnonzero(gap[:-1] & ~gap[1:]) + 1]
    t_contact = float(entries[entries > 5.0][0])  # the tip-in's, after a stay of a second

    def run() -> tuple[float, float]:
        rows = replay()
        stamps = [r[0] for r in rows]
        t_model = _first_contact_after(t_contact - 0.2, stamps, [r[3] for r in rows])
        win = [(r[1], np.interp(r[0], trace.t_s, trace.shaft_torque_nm)) for r in rows
               if t_contact <= r[0] < t_contact + 0.2]
        return t_model, math.sqrt(np.mean([(e - t) ** 2 for e, t in win]))

    t_with, rms_with = run()
    monkeypatch.setattr(observer_mod, "IMPACT_ENGINE_NM", math.inf)
    t_without, rms_without = run()
    assert t_contact <= t_with <= t_without - 3 * period  # never before the truth: no guess
    assert rms_with < 0.6 * rms_without


def test_no_impact_is_read_from_a_stay_the_loop_coasted_over(monkeypatch, late_contact):
    """After missed ticks the engine innovations are the loop's timing: in a stay the service
    coasted over (``discard_stay``) the model arrives on its own, as without the check."""
    _, _, replay = late_contact

    def contacts(coasting: bool) -> list[float]:
        def discarding(pipe):
            return lambda t, out: pipe.observer.discard_stay()

        rows = replay(discarding if coasting else None, bulk_decode=False)
        return [b[0] for a, b in itertools.pairwise(rows)
                if a[3] == Mode.BACKLASH and b[3] == Mode.CONTACT]

    # both coasted: a coasted stay teaches no offset either, and that alone moves a contact
    with_check, coasted = contacts(False), contacts(True)
    monkeypatch.setattr(observer_mod, "IMPACT_ENGINE_NM", math.inf)
    without_check, coasted_without_check = contacts(False), contacts(True)
    assert coasted == coasted_without_check
    assert with_check != without_check


def _after_engagements(scenario: str, monkeypatch, gap_hypothesis: bool) -> list[float]:
    """Torque RMS (N m) over the valid ticks of the second after each engagement of the truth,
    the scenario replayed through the HRW service's hybrid pipeline."""
    from simcache import simulate_cached

    from driveline_rt.offline.replay import replay_frames
    from driveline_rt.offline.simulate import LOG_EPOCH_S
    from driveline_rt.onboard.pipeline import load_runtime
    from driveline_rt.service_config import default_config_dir, load_service_config

    monkeypatch.setattr(observer_mod, "GAP_HYPOTHESIS", gap_hypothesis)
    _, trace, frames = simulate_cached(Path(__file__).parent / "files" / scenario)
    cfg = load_service_config(default_config_dir() / "service.toml")
    rows = replay_frames([f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames],
                         load_runtime(cfg).pipeline("hybrid"), cfg.config.loop.period_s).rows
    t = np.array([r[0] for r in rows])
    err = np.array([r[1] for r in rows]) - np.interp(t, trace.t_s, trace.shaft_torque_nm)
    valid = np.array([bool(r[4]) for r in rows])
    engaged = trace.driveline_engaged.astype(bool)
    starts = trace.t_s[np.flatnonzero(~engaged[:-1] & engaged[1:]) + 1]
    out = []
    for t0 in starts[np.diff(starts, append=np.inf) > 1.0]:  # a shift's last engagement
        m = valid & (t > t0) & (t < t0 + 1.0)
        assert m.sum() > 50, "valid within the second after the engagement"
        out.append(float(np.sqrt(np.mean(err[m] ** 2))))
    return out


def test_after_a_shift_into_a_wide_gap_the_model_that_fits_the_engine_speeds_goes_on(
        monkeypatch):
    """The truth's backlash is 1.86x the file's: after the first shift it still has its gap
    to cross when the model starts on its stop, and the transient gains wind a twist up that the
    truth does not have. The model started in the middle of the gap fits the engine speeds
    better and is kept: 1046 -> 388 N m RMS in the second after it, of an 11.5 kN m peak,
    when this was written. After the later shifts, onto a truth already near its stop, the
    start on the stop fits about as well (243 -> 250, 78 -> 85 N m): never worse by more than
    1 % of the peak. (The consistency check is off: it hides the worst of those ticks either
    way, and what is checked here is the start.)"""
    monkeypatch.setattr(observer_mod, "_CONSISTENCY_K2", math.inf)
    without = _after_engagements("wide_gap_shifts_gear8.toml", monkeypatch, False)
    with_gap = _after_engagements("wide_gap_shifts_gear8.toml", monkeypatch, True)
    assert len(with_gap) == 3
    assert with_gap[0] < 0.6 * without[0], (with_gap, without)
    assert all(a <= b + 115.0 for a, b in zip(with_gap, without, strict=True)), (with_gap, without)


def test_after_a_shift_onto_a_narrow_gap_the_model_started_on_the_stop_is_kept(monkeypatch):
    """The truth's backlash is 0.62x the file's and it is on its stop soon after each shift:
    the start on the stop fits, and the estimate is what it is without the gap hypothesis."""
    without = _after_engagements("narrow_gap_shifts_gear1.toml", monkeypatch, False)
    with_gap = _after_engagements("narrow_gap_shifts_gear1.toml", monkeypatch, True)
    assert with_gap == pytest.approx(without, rel=0.02)


@pytest.fixture(scope="module")
def early_contact():
    """The early-contact scenario (truth backlash 1.78x the file's): its truth, and its
    replay through the HRW service's hybrid pipeline."""
    from simcache import simulate_cached

    from driveline_rt.offline.replay import replay_frames
    from driveline_rt.offline.simulate import LOG_EPOCH_S
    from driveline_rt.onboard.pipeline import load_runtime
    from driveline_rt.service_config import default_config_dir, load_service_config

    _, trace, frames = simulate_cached(Path(__file__).parent / "files" / "early_contact_gear5.toml")
    log = [f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames]
    cfg = load_service_config(default_config_dir() / "service.toml")

    def replay() -> tuple[list[tuple], float]:  # rows, the learned backlash half-size
        pipe = load_runtime(cfg).pipeline("hybrid")
        rows = replay_frames(log, pipe, cfg.config.loop.period_s).rows
        return rows, pipe.observer.backlash_half_rad_est

    return trace, replay


def test_a_model_early_at_its_stop_goes_back_into_the_wider_gap_the_engine_says(
        monkeypatch, early_contact):
    """At the tip-in the model reaches the stop of the file's gap while the truth, whose gap is
    1.78x as wide, still crosses it: the engine runs on free. The check puts the model back
    into its gap within a few ticks, so it claims less than half the torque it claimed before
    the truth got there (2.9 against 6.4 kN m when this was written), and its torque over the
    crossing is the better for it (0.79 against 3.8 kN m RMS over the 0.5 s from the truth's
    leaving, of a 6.8 kN m peak). The gap it learns is not asserted: 0.090 rad against 0.045
    without the check, the truth's 0.062 (the second firing overshoots; benchmarks/accuracy.md).
    The consistency check and the engine side's share are off: each takes some of the early
    claims itself (with the share: 2.1 against 3.1 kN m claimed)."""
    monkeypatch.setattr(observer_mod, "_CONSISTENCY_K2", math.inf)
    monkeypatch.setattr(observer_mod, "ENGINE_SIDE_SHARE", 0.0)
    trace, replay = early_contact
    gap = trace.in_backlash.astype(bool)
    leaves = trace.t_s[np.flatnonzero(~gap[:-1] & gap[1:]) + 1]
    arrives = trace.t_s[np.flatnonzero(gap[:-1] & ~gap[1:]) + 1]
    t_leave = float(leaves[leaves > 8.0][0])  # the tip-in leaves the negative stop
    t_arrive = float(arrives[arrives > t_leave][0])

    def run() -> tuple[float, float]:
        rows, _ = replay()
        early = [r[1] for r in rows if t_leave <= r[0] < t_arrive and r[4]]
        win = [(r[1], np.interp(r[0], trace.t_s, trace.shaft_torque_nm)) for r in rows
               if t_leave <= r[0] < t_leave + 0.5 and r[4]]
        return max(early), math.sqrt(np.mean([(e - t) ** 2 for e, t in win]))

    claimed_with, rms_with = run()
    monkeypatch.setattr(observer_mod, "EARLY_MIN_NM", math.inf)
    claimed_without, rms_without = run()
    assert claimed_without > 3000.0  # the model on the file's stop, the truth still free
    assert claimed_with < 0.5 * claimed_without
    assert rms_with < 0.6 * rms_without


@pytest.mark.parametrize(("scenario", "service"), [
    *((f"tipin_gear{g}", s) for g in (1, 4, 8, 12) for s in ("service.toml", "service_ebc2.toml")),
    ("braking_coasting", "service_ebc2.toml"),  # with HRW the model never leaves its stop
    ("calibration_drive", "service.toml"), ("calibration_drive", "service_ebc2.toml")])
def test_the_early_contact_check_leaves_a_contact_the_engine_feels_alone(monkeypatch, scenario,
                                                                         service):
    """The shipped drives cross a gap the model knows (the file's, or 1.14x in gear 4): each
    contact loads the engine as the model says, and the model is never put back into its gap.
    With EARLY_SHARE 0.5 the check fired once in the braking drive (EBC2) and once in the
    calibration drive (HRW), the truth on its stop both times, and the widened gap made the
    next re-contacts late (backlash-window error 0.60 and 0.58 of the linear filter's)."""
    from simcache import simulate_cached

    from driveline_rt.offline.replay import replay_frames
    from driveline_rt.offline.simulate import LOG_EPOCH_S
    from driveline_rt.onboard.pipeline import load_runtime
    from driveline_rt.service_config import default_config_dir, load_service_config

    fired = []
    back = HybridObserver._back_into_gap
    monkeypatch.setattr(HybridObserver, "_back_into_gap",
                        lambda self, *a: fired.append(a) or back(self, *a))
    *_, frames = simulate_cached(default_config_dir() / "scenarios" / f"{scenario}.toml")
    log = [f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames]
    cfg = load_service_config(default_config_dir() / service)
    rows = replay_frames(log, load_runtime(cfg).pipeline("hybrid"), cfg.config.loop.period_s).rows
    reversals = sum(a[3] == Mode.BACKLASH and b[3] == Mode.CONTACT
                    for a, b in itertools.pairwise(rows))
    assert reversals >= 1  # there were contacts to misjudge
    assert fired == []


def test_a_gear_the_wheel_speeds_do_not_resolve_still_learns_the_torque_offset(monkeypatch):
    """EBC2's 100 ms wheel speeds put fewer than three samples into half a period of gear 6's
    first mode, so the backlash learner stays off there; the offset learner still takes each
    stay, as a measurement twice as noisy (``STAY_UNRESOLVED_FACTOR``). Seed 2026 case 79 (a dwell
    in gear 6, EEC1 bias −2.475 % of the reference torque): −59 N m learned against −57, and
    the torque 3.0 against 5.6 % of peak RMS without it, when this was written."""
    from simcache import simulate_cached

    # the campaign's own columns, so the figures are the ones its rows would carry
    from driveline_rt.analysis.campaign import _estimate_columns, _truth_columns
    from driveline_rt.offline.evaluate import evaluate
    from driveline_rt.offline.replay import replay_frames
    from driveline_rt.offline.simulate import LOG_EPOCH_S
    from driveline_rt.onboard.pipeline import load_runtime
    from driveline_rt.service_config import default_config_dir, load_service_config

    sc, trace, frames = simulate_cached(Path(__file__).parent / "files" / "offset_ebc2_gear6.toml")
    log = [f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames]
    cfg = load_service_config(default_config_dir() / "service_ebc2.toml")
    truth = _truth_columns(trace)
    bias_nm = (sc.scenario.sensors.torque_bias_pct / 100.0
               * sc.params.engine.reference_torque_nm)

    def run() -> tuple[float, float]:
        pipe = load_runtime(cfg).pipeline("hybrid")
        wheel_period_s = pipe.table.settings.wheel_speed_period_s
        assert 0.5 / first_mode_hz(pipe.table.gear(6)) < 3 * wheel_period_s  # unresolved
        rows = replay_frames(log, pipe, cfg.config.loop.period_s).rows
        fig = evaluate(_estimate_columns(rows), truth)
        return pipe.observer.torque_offset_nm_est, fig["torque_rms_pct_of_peak"]

    learned, rms_with = run()
    monkeypatch.setattr(observer_mod, "STAY_UNRESOLVED_FACTOR", math.inf)  # never learned
    unlearned, rms_without = run()
    assert bias_nm < -50.0 and unlearned == 0.0
    assert 1.25 * bias_nm < learned < 0.75 * bias_nm
    assert rms_with < 0.7 * rms_without


def test_a_gap_widened_after_a_shift_is_not_what_a_restart_keeps(monkeypatch):
    """After each shift the model re-initialises on a stop (or the twin in the middle of the
    gap): its place in the gap is a guess, so when the early-contact check puts it back into
    the gap, the angle it travelled measures no gap. The model's own gap for the drive widens
    as before, the backlash estimate a restart keeps and DRV_EST3 publishes does not
    (only the windows after a re-contact teach it). An earlier drive of seed 2026 case 193
    (campaign_warm: downshifts 7 → 6 → 5, truth backlash 0.037 rad, the file's 0.035): the
    model's gap went to 0.089 and, before 0ec37e5, so did the kept estimate, 2.4x the truth,
    which the case after it then started from."""
    from simcache import simulate_cached

    from driveline_rt.offline.replay import replay_frames
    from driveline_rt.offline.simulate import LOG_EPOCH_S
    from driveline_rt.onboard.pipeline import load_runtime
    from driveline_rt.service_config import default_config_dir, load_service_config

    sc, _, frames = simulate_cached(Path(__file__).parent / "files"
                                    / "backlash_downshifts_gear7.toml")
    log = [f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames]
    cfg = load_service_config(default_config_dir() / "service.toml")
    pipe = load_runtime(cfg).pipeline("hybrid")
    firings = []
    back = observer_mod.HybridObserver._back_into_gap

    def spy(self, *args):
        firings.append(self._bl_kept)
        out = back(self, *args)
        assert self._bl_kept == firings[-1]  # a firing never moves what a restart keeps
        return out

    monkeypatch.setattr(observer_mod.HybridObserver, "_back_into_gap", spy)
    replay_frames(log, pipe, cfg.config.loop.period_s)
    ob = pipe.observer
    truth = sc.params.backlash.half_rad
    assert firings
    assert ob._bl > 1.5 * truth  # the model's gap for this drive did widen
    assert ob.backlash_half_rad_est == pytest.approx(ob.learned()["backlash_half_rad_est"])
    assert ob.backlash_half_rad_est < 1.1 * truth


def _jolted(obs: HybridObserver, jolt_rad_s: float) -> tuple[ObserverOutputs, list[bool]]:
    """Steady driving in gear 4, then one engine speed ``jolt_rad_s`` off: that tick's output
    and the validity of the ten ticks after it."""
    inp, out = coupled_inputs(4), ObserverOutputs()
    for _ in range(TRANSIENT_TICKS + 300):
        obs.step(inp, out)
    assert out.valid
    steady = inp.engine_speed_rad_s
    inp.engine_speed_rad_s = steady + jolt_rad_s
    obs.step(inp, out)
    jolt = ObserverOutputs(**{k: getattr(out, k) for k in ("shaft_torque_nm", "valid", "mode")})
    inp.engine_speed_rad_s = steady
    after = []
    for _ in range(10):
        obs.step(inp, out)
        after.append(out.valid)
    return jolt, after


def test_a_tick_whose_engine_speed_the_model_cannot_explain_is_not_published():
    obs = HybridObserver(TABLE, settle_periods=0.0)
    jolt, after = _jolted(obs, 3.0)
    assert not jolt.valid and math.isnan(jolt.shaft_torque_nm)
    assert jolt.mode == Mode.CONTACT  # the filter's mode is still published
    assert obs.inconsistent >= 1
    assert after[-1], "valid again once the engine speed fits the model"
    small, _ = _jolted(HybridObserver(TABLE, settle_periods=0.0), 0.4)
    assert small.valid  # within the bound: the filter takes it as it takes any measurement


def _in_gap_ticks_from_stop(ticks: float) -> ObserverOutputs:
    """One tick in backlash mode, ``ticks`` ticks of its relative speed short of the stop it
    travels to (no new measurement: the prior is judged)."""
    obs, inp, out = started()
    p = TABLE.gear(4).two_mass
    rel = 0.2  # rad/s of θ̇_b towards +α (10 ticks: half the gap of gear 4)
    pos = p.alpha - ticks * rel * TABLE.period_s
    ww = 10.0
    obs.x[:] = [(ww + rel) * p.i_total, ww, pos, pos, 0.0, 0.0]
    inp.engine_speed_new = inp.wheel_speed_new = False
    assert -p.alpha < pos < p.alpha
    obs.step(inp, out)
    assert out.mode == Mode.BACKLASH
    return out


def test_the_last_ticks_before_the_models_stop_publish_no_torque():
    """The truth's gap may be smaller than the model's: on the ticks before the model's own
    contact the truth may already push, and a published zero would be off by the clunk."""
    near = _in_gap_ticks_from_stop(0.5)
    assert not near.valid and math.isnan(near.shaft_torque_nm)
    mid = _in_gap_ticks_from_stop(10.0)
    assert mid.valid and mid.shaft_torque_nm == 0.0


def test_with_approach_ticks_zero_the_gap_is_published_up_to_the_stop(monkeypatch):
    monkeypatch.setattr(observer_mod, "APPROACH_TICKS", 0.0)
    near = _in_gap_ticks_from_stop(0.5)
    assert near.valid and near.shaft_torque_nm == 0.0


@pytest.mark.parametrize("kind", ["linear", "bound 0"])
def test_the_linear_baseline_and_a_bound_of_zero_publish_every_tick_the_filter_runs(kind):
    obs = (HybridObserver(TABLE, hybrid=False, settle_periods=0.0) if kind == "linear"
           else HybridObserver(TABLE, settle_periods=0.0, consistency_engine_rad_s=0.0))
    jolt, after = _jolted(obs, 3.0)
    assert jolt.valid and all(after)
    assert obs.inconsistent == 0


def _valid_share_with_engine_noise(sd_rad_s: float) -> float:
    rng = np.random.default_rng(5)
    obs = HybridObserver(TABLE, settle_periods=0.0)
    inp, out = coupled_inputs(4), ObserverOutputs()
    steady = inp.engine_speed_rad_s
    valid = []
    for k in range(TRANSIENT_TICKS + 1500):
        inp.engine_speed_rad_s = steady + sd_rad_s * rng.standard_normal()
        obs.step(inp, out)
        if k >= TRANSIENT_TICKS + 500:  # the running RMS has seen the noise
            valid.append(out.valid)
    return float(np.mean(valid))


def test_an_engine_speed_with_noise_of_its_own_keeps_its_estimate(monkeypatch):
    """Noise of 0.5 rad/s (a ringing engine, a coarse sensor) is beyond the 0.6 rad/s bound on
    a quarter of the ticks; the bound relative to the innovations' own RMS keeps the estimate
    published, where the absolute bound alone would drop a good share of it."""
    assert _valid_share_with_engine_noise(0.5) > 0.98
    monkeypatch.setattr(observer_mod, "_CONSISTENCY_K2", 0.0)
    assert _valid_share_with_engine_noise(0.5) < 0.9

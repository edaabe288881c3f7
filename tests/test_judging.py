"""The vcan tests' judging helpers: when a starved live run can be judged, and when a live
estimate was made."""

import numpy as np
import pytest
from judging import Unjudged, longest_fresh_stretch_s, require, tick_times

from driveline_rt.can.frame import CanFrame

EEC1, HRW = 0xF004, 0xFE6E


def _frames(pgn: int, sa: int, times) -> list[CanFrame]:
    return [CanFrame(t, (6 << 26) | (pgn << 8) | sa, bytes(8)) for t in times]


def test_a_condition_that_fails_makes_the_run_unjudged_not_failed():
    require(True, "fine")
    with pytest.raises(Unjudged, match="only 3 fresh"):
        require(False, "only 3 fresh")
    assert not issubclass(Unjudged, AssertionError)


def test_the_longest_fresh_stretch_ends_where_any_input_goes_stale():
    t = np.arange(0.0, 10.0, 0.01)
    engine = _frames(EEC1, 0x00, t[(t < 3.0) | (t >= 3.5)])  # silent 3.0-3.5 s
    wheel = _frames(HRW, 0x0B, t[(t < 7.0) | (t >= 7.2)])  # silent 7.0-7.2 s
    ages = {(EEC1, 0x00): 0.08, (HRW, 0x0B): 0.08}
    got = longest_fresh_stretch_s(engine + wheel, 0.0, 10.0, ages)
    # fresh from 3.5 s until the wheel's last frame before 7.0 s is older than 0.08 s
    assert got == pytest.approx(7.0 - 0.01 + 0.08 - 3.5, abs=1e-6)
    assert longest_fresh_stretch_s(engine + wheel, 3.1, 3.4, ages) == 0.0
    assert longest_fresh_stretch_s(engine, 0.0, 10.0, ages) == 0.0, "one input never came"


def test_tick_times_put_late_frames_back_on_their_deadlines():
    rng = np.random.default_rng(3)
    deadlines = 1_700_000_000.0037 + 0.01 * np.arange(4000)
    # mostly well under a millisecond late, a tail to 9 ms as a starved guest gives
    late = 2e-4 + rng.exponential(4e-4, deadlines.size)
    tail = rng.uniform(size=deadlines.size) < 0.05
    late[tail] += rng.uniform(0.0, 9e-3, tail.sum())
    err = tick_times(deadlines + late) - deadlines
    assert np.mean(np.abs(err) < 1e-3) > 0.97
    assert np.median(np.abs(err)) < 5e-4

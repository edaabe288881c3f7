"""``Sampler.sample`` for a run of ticks at once, from bulk-decoded frames (offline replay).

Replay knows a block of frames in advance. Between two frames that need the decoder itself
(a BAM transfer, an Address Claimed, a message decoded one frame at a time, a frame the rate
watch has a word about), a mapped frame only sets its inputs' latest value and time, and a
tick only reads them: each tick's ``Sampler.sample`` is then a function of the frames' times
and values, computed here for all the run's ticks with numpy (for each input, the last frame
before each tick, by ``searchsorted``; its value and age; and from those what ``sample`` puts
into ``ObserverInputs``). At the end the sampler is left as those frames and ticks would have
left it, so the decoder and ``sample`` carry on from there.

The rules are ``onboard/sampler.py``'s, one for one; ``tests/test_replay_bulk.py`` compares
every estimate with the frame-by-frame path and ``tests/test_replay_golden.py`` with a plain
cantools reference. Only for runs in which no input is contested (the caller checks): the
guard's clock would otherwise take part.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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

_NEW = (ENGINE_SPEED, WHEEL_SPEED)  # the inputs whose ``new`` the observer reads

#: Per input index, the run's frames that carry it: (times, values; NaN: not usable).
Updates = dict[int, tuple[np.ndarray, np.ndarray]]


@dataclass(slots=True)
class TickInputs:
    """Per tick of a run, the ``ObserverInputs`` fields ``Sampler.sample`` fills."""

    torque: list[float]
    engine_speed: list[float]
    wheel_speed: list[float]
    engine_speed_new: list[bool]
    wheel_speed_new: list[bool]
    gear: list[int]
    gear_ratio: list[float]
    coupled: list[bool]
    engaged: list[bool]
    clutch_open: list[bool]
    valid: list[bool]
    invalid: list[int]


def sample_run(sampler: Sampler, ticks: np.ndarray, updates: Updates) -> TickInputs:
    """``sample`` at each of ``ticks`` (sorted), the inputs set by ``updates`` in between (a
    frame stamped at a tick's time comes after that tick); the sampler is then left as after
    the last frame, whether before or after the last tick."""
    n = len(ticks)
    value, fresh, avail, last = [], [], [], {}
    for i in range(len(sampler._value)):
        v0, t0, a0 = sampler._value[i], sampler._t[i], sampler._available[i]
        if i in updates:
            t_i, v_i = updates[i]
            k = np.searchsorted(t_i, ticks, side="left") - 1  # the last frame before the tick
            last[i] = k
            seen = k >= 0
            kk = np.maximum(k, 0)
            v = np.where(seen, v_i[kk], v0)
            a = np.where(seen, ~np.isnan(v_i[kk]), a0)
            age = ticks - np.where(seen, t_i[kk], t0)
        else:
            v = np.full(n, v0)
            a = np.full(n, a0)
            age = ticks - t0
        value.append(v)
        avail.append(a)
        fresh.append(a & (age <= sampler._timeouts[i]))
    out, stale = _fields(sampler, value, fresh, avail)
    new = {i: _new_flags(sampler, i, updates.get(i), last.get(i), n) for i in _NEW}
    out.engine_speed_new, out.wheel_speed_new = new[ENGINE_SPEED], new[WHEEL_SPEED]
    _leave(sampler, updates, last, fresh, stale, n)
    return out


def _fields(sampler: Sampler, value: list, fresh: list, avail: list
            ) -> tuple[TickInputs, np.ndarray]:
    """The fields per tick, and the stale inputs' bits per tick."""
    flags, required = sampler._flags, sampler._required
    invalid = np.zeros(len(value[0]), dtype=np.int64)
    stale = np.zeros(len(value[0]), dtype=np.int64)
    for i, f in enumerate(fresh):
        bits = np.where(f, 0, flags[i])
        stale |= bits
        if required[i]:
            invalid |= bits
    torque = value[ENGINE_TORQUE]
    if sampler.torque_in_percent:
        torque = torque * value[REFERENCE_TORQUE]  # NaN until EC1 has arrived
    gear = np.where(avail[CURRENT_GEAR], np.rint(value[CURRENT_GEAR]), 0.0)
    tcl = TORQUE_CONVERTER_LOCKUP
    locked = np.where(fresh[tcl], value[tcl] == 1.0, not required[tcl])
    engaged = fresh[DRIVELINE_ENGAGED] & (value[DRIVELINE_ENGAGED] == 1.0) & locked
    coupled = engaged & fresh[SHIFT_IN_PROCESS] & (value[SHIFT_IN_PROCESS] == 0.0)
    clutch_open = (fresh[SHIFT_IN_PROCESS] & (value[SHIFT_IN_PROCESS] == 1.0)
                   & fresh[DRIVELINE_ENGAGED] & (value[DRIVELINE_ENGAGED] == 0.0)
                   & (not required[tcl]))
    return TickInputs(
        torque=torque.tolist(), engine_speed=value[ENGINE_SPEED].tolist(),
        wheel_speed=value[WHEEL_SPEED].tolist(), engine_speed_new=[], wheel_speed_new=[],
        gear=gear.astype(np.int64).tolist(),
        gear_ratio=np.where(fresh[GEAR_RATIO], value[GEAR_RATIO], math.nan).tolist(),
        coupled=coupled.tolist(), engaged=engaged.tolist(),
        clutch_open=clutch_open.tolist(), valid=(invalid == 0).tolist(),
        invalid=invalid.tolist()), \
        stale


def _new_flags(sampler: Sampler, i: int, upd: tuple | None, k: np.ndarray | None,
               n: int) -> list[bool]:
    """``new`` of input ``i`` per tick: the last frame since the previous tick decides (an
    update sets it, 'not available' clears it); without one, cleared by the previous tick,
    or for the first tick, what the sampler held."""
    if upd is None or k is None:
        out = [False] * n
        if n:
            out[0] = sampler._new[i]
        return out
    _, v_i = upd
    arrived = k > np.concatenate(([-1], k[:-1]))
    good = (k >= 0) & ~np.isnan(v_i[np.maximum(k, 0)])
    flags = (arrived & good).tolist()
    if n and not arrived[0]:
        flags[0] = sampler._new[i]
    return flags


def _leave(sampler: Sampler, updates: Updates, last: dict, fresh: list, stale: np.ndarray,
           n: int) -> None:
    """The sampler's state after the run: each input's last usable value and, if its last
    frame said 'not available', that (as ``update`` and ``mark_unavailable`` leave it); the
    last tick's clearing of ``new``, its ``ok`` and stale inputs."""
    for i, (t_i, v_i) in updates.items():
        usable = np.flatnonzero(~np.isnan(v_i))
        if len(usable):
            j = int(usable[-1])
            sampler.update(i, float(t_i[j]), float(v_i[j]))
        if len(v_i) and np.isnan(v_i[-1]):
            sampler.mark_unavailable(i, float(t_i[-1]))
    if not n:
        return
    for i in _NEW:  # the last tick read and cleared it, unless a frame came after it
        k = last.get(i)
        if k is None or k[-1] == len(updates[i][0]) - 1:
            sampler._new[i] = False
    for i, f in enumerate(fresh):
        sampler._ok[i] = bool(f[-1])
    sampler.stale_inputs = int(stale[-1])

"""When a live run on vcan0 can be judged at all.

Inside the user-mode kernel on a slow or busy machine the peers (canplayer, sim-ecu, a python-can
sender) fall behind their schedule for seconds, and the service then rightly calls its inputs
stale. A test judges the service only on what the bus gave it in time; when a starved run leaves
too little of that, the run says nothing either way. Such a run raises ``Unjudged`` instead of
failing, and the test is run again (``conftest``: at most ``UNJUDGED_RERUNS`` more times, then
it fails with this message). A run that can be judged and is wrong fails at once, never again.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

#: Runs after the first that a vcan test may make when the first could not be judged.
UNJUDGED_RERUNS = 2

#: The inputs a valid estimate needs, keyed (PGN, pinned source address): EEC1, HRW, ETC1, ETC2,
#: and how old each may be on the bus when DRV_EST1 goes out (the config's timeouts, less two
#: ticks: the service stamps a frame when it drains it, which can only make it look younger to
#: the service than on the bus).
REQUIRED_MAX_AGE_S = {(0xF004, 0x00): 0.08, (0xFE6E, 0x0B): 0.08, (0xF002, 0x03): 0.08,
                      (0xF005, 0x03): 0.48}
#: After its inputs were stale, the observer re-initialises and claims no torque for one period
#: of the driveline's first mode (``loop.settle_periods``): gear 8's 32 ticks, plus two.
GEAR8_SETTLE_S = 0.34


class Unjudged(Exception):
    """Too little of this live run had its inputs on time to judge the service by."""


def require(condition: bool, what: str) -> None:
    """``what`` must hold for the run to be judged; if not, the run is ``Unjudged``."""
    if not condition:
        raise Unjudged(what)


def longest_fresh_stretch_s(frames: Iterable, t0: float, t1: float,
                            max_age_s: Mapping[tuple[int, int], float]) -> float:
    """The longest span within [t0, t1] over which every input in ``max_age_s`` (keyed by
    (PGN, source address)) was on the bus no more than its age before: the time a service had
    to settle and be valid in. ``frames`` are recorded CanFrames (``t_s``, ``can_id``)."""
    seen: dict[tuple[int, int], list[float]] = {k: [] for k in max_age_s}
    for f in frames:
        key = ((f.can_id >> 8) & 0x3FFFF, f.can_id & 0xFF)
        if key in seen:
            seen[key].append(f.t_s)
    # a moment is fresh when every input's newest frame is young enough: the stale intervals
    # are each input's gaps longer than its age, less that age
    stale: list[tuple[float, float]] = []
    for key, stamps in seen.items():
        age = max_age_s[key]
        prev = -float("inf")
        for t in [*stamps, float("inf")]:
            if t - prev > age:
                stale.append((prev + age, t))
            prev = t
    best, start = 0.0, t0
    for a, b in sorted(stale):
        if b <= start:
            continue
        if a > start:
            best = max(best, min(a, t1) - start)
        start = max(start, b)
        if start >= t1:
            break
    if start < t1:
        best = max(best, t1 - start)
    return max(0.0, best)


def tick_times(est1_t: np.ndarray, period_s: float = 0.01) -> np.ndarray:
    """The deadline of the tick that made each DRV_EST1 (bus times ``est1_t``).

    A frame reaches the bus after its tick's deadline by the loop's lateness (under a period:
    later is an overrun, and the loop skips to the newest deadline) and the tick's own work,
    which inside a starved user-mode kernel is milliseconds: stamped with its bus time, an
    estimate that follows a clunk rising 3 kN m a tick looked 2-5 % of peak wrong. The
    deadlines are one grid, ``period_s`` apart. Its phase is first the one that makes the
    frames least late on average, which is where their phases crowd (each step later makes
    every frame less late and passes one more over to a period late), then moved back by the
    quarter-millisecond bins, still a quarter as full as the fullest, that lead up to it (2 ms
    at most): the earliest frames of the crowd are then not stamped a period early. Idle, the
    frames crowd within a millisecond after their deadline (p50 0.4 ms, p99 5.5 ms)."""
    candidates = np.linspace(0.0, period_s, 200, endpoint=False)
    late = np.mod(est1_t[None, :] - candidates[:, None], period_s).mean(axis=1)
    start = candidates[np.argmin(late)]
    width = 0.25e-3
    n = round(period_s / width)
    bins = np.bincount(np.minimum((np.mod(est1_t - start, period_s) // width).astype(int), n - 1),
                       minlength=n)
    k = len(bins) - 1
    while k > len(bins) - 1 - round(2e-3 / width) and bins[k] >= 0.25 * bins.max():
        k -= 1
    start -= (len(bins) - 1 - k) * width
    return est1_t - np.mod(est1_t - start, period_s)

"""Log → arrays: a CAN log decoded by the service's own decoder and sampler on a fixed grid.

The calibration works on numpy arrays, one sample per loop period, holding what the service
would have held at each tick: the frames go through ``can.codec.InputDecoder`` into the
``onboard.sampler.Sampler`` of the service config's signal mapping, exactly as in replay, so
units, source-address pinning and J1939 not-available values are handled once, there. The wheel
speed is decoded with the *base* vehicle file's radius (as the service would), so a wrong radius
shows up as a wrong engine/wheel speed ratio.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from driveline_rt.can.codec import InputDecoder
from driveline_rt.can.dbc import load_database
from driveline_rt.can.logs import CanLogReader
from driveline_rt.can.mapping import compile_mapping
from driveline_rt.service_config import LoadedServiceConfig
from driveline_rt.signals import ObserverInputs

_FIELDS = ("t_s", "engine_torque_nm", "engine_speed_rad_s", "wheel_speed_rad_s", "gear",
           "gear_ratio", "coupled", "valid", "engine_speed_new", "wheel_speed_new",
           "clutch_open")


@dataclass(frozen=True)
class LogSignals:
    """One log's sampled inputs (SI), ``period_s`` apart, plus where they came from.

    ``wheel_speed_rad_s`` is the bus's wheel speed divided by ``wheel_radius_m`` (the radius it
    was decoded with); ``coupled``, ``valid`` and ``clutch_open`` are the sampler's flags of the
    same name.
    """

    source: str
    period_s: float
    wheel_radius_m: float
    t_s: np.ndarray
    engine_torque_nm: np.ndarray
    engine_speed_rad_s: np.ndarray
    wheel_speed_rad_s: np.ndarray
    gear: np.ndarray
    gear_ratio: np.ndarray
    coupled: np.ndarray
    valid: np.ndarray
    engine_speed_new: np.ndarray
    wheel_speed_new: np.ndarray
    clutch_open: np.ndarray
    frames: int

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if len(self.t_s) > 1 else 0.0

    def __len__(self) -> int:
        return len(self.t_s)

    def slice(self, mask: np.ndarray) -> dict[str, np.ndarray]:
        return {f: getattr(self, f)[mask] for f in _FIELDS}


def decode_log(path: Path, cfg: LoadedServiceConfig, wheel_radius_m: float, *,
               skip_bad_lines: bool = False) -> LogSignals:
    """Decode ``path`` with the signal mapping of ``cfg`` and sample it every loop period."""
    db = load_database(cfg.dbc_path)
    mapping = compile_mapping(cfg.config.inputs, db, wheel_radius_m=wheel_radius_m,
                              config_path=str(cfg.source), dbc_path=str(cfg.dbc_path))
    decoder = InputDecoder(db, mapping, wheel_radius_m=wheel_radius_m)
    sample = decoder.sampler.sample
    feed = decoder.feed
    period = cfg.config.loop.period_s
    reader = CanLogReader(path, skip_bad_lines=skip_bad_lines)
    inputs = ObserverInputs()
    rows: list[tuple] = []
    append = rows.append
    next_tick = math.inf
    t_origin = 0.0
    n = 0
    for f in reader.iter_kept(decoder.reads):
        t = f[0]
        while t >= next_tick:
            sample(next_tick, inputs)
            append((next_tick - t_origin, inputs.engine_torque_nm, inputs.engine_speed_rad_s,
                    inputs.wheel_speed_rad_s, inputs.gear, inputs.gear_ratio, inputs.coupled,
                    inputs.valid, inputs.engine_speed_new, inputs.wheel_speed_new,
                    inputs.clutch_open))
            n += 1
            next_tick = t_origin + (n + 1) * period
        if next_tick == math.inf:
            t_origin = float(math.floor(t))
            n = math.floor((t - t_origin) / period)
            next_tick = t_origin + (n + 1) * period
        feed(*f)
    cols = list(zip(*rows, strict=True)) if rows else [()] * len(_FIELDS)
    arr = {name: np.asarray(c, dtype=float) for name, c in zip(_FIELDS, cols, strict=True)}
    for name in ("coupled", "valid", "engine_speed_new", "wheel_speed_new", "clutch_open"):
        arr[name] = arr[name].astype(bool)
    arr["gear"] = arr["gear"].astype(int)
    return LogSignals(source=str(path), period_s=period, wheel_radius_m=wheel_radius_m,
                      frames=decoder.counters.frames_in + reader.skipped_frames, **arr)


def runs(mask: np.ndarray, min_len: int = 1) -> list[tuple[int, int]]:
    """``(start, stop)`` index pairs of the runs of True in ``mask`` at least ``min_len`` long."""
    m = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(d[::2], d[1::2], strict=True) if b - a >= min_len]


def in_gear_mask(sig: LogSignals, settle_s: float = 1.0) -> np.ndarray:
    """Ticks in a forward gear, coupled and valid, at least ``settle_s`` after the gear engaged
    (the shift's transient has rung down) and with finite speeds and torque."""
    ok = (sig.coupled & sig.valid & (sig.gear > 0) & np.isfinite(sig.engine_speed_rad_s)
          & np.isfinite(sig.wheel_speed_rad_s) & np.isfinite(sig.engine_torque_nm))
    settle = round(settle_s / sig.period_s)
    out = np.zeros_like(ok)
    for a, b in runs(ok):
        # a gear change inside a run (no shift flag seen) starts a new run too
        g = sig.gear[a:b]
        cuts = [a, *(a + 1 + np.flatnonzero(np.diff(g) != 0)).tolist(), b]
        for c0, c1 in itertools.pairwise(cuts):
            if c1 - c0 > settle:
                out[c0 + settle:c1] = True
    return out


def torque_steps(sig: LogSignals, threshold_nm: float, span_s: float = 0.5
                 ) -> list[tuple[int, int]]:
    """``(start, end)`` ticks of each fast change of the claimed engine torque: a change of more
    than ``threshold_nm`` within ``span_s`` (tip-ins and back-outs)."""
    tq = np.nan_to_num(sig.engine_torque_nm)
    k = max(round(span_s / sig.period_s), 1)
    d = np.zeros_like(tq)
    d[k:] = tq[k:] - tq[:-k]
    fast = np.abs(d) > threshold_nm
    steps = []
    n = len(tq)
    for a, b in runs(fast):
        start, end = max(a - k, 0), min(b + k, n - 1)
        tol = 0.05 * abs(tq[end] - tq[start])
        # trim the quiet ends: the change starts and ends where the torque leaves and reaches
        # its levels before and after within 5 % of the step
        while start < end and abs(tq[start + 1] - tq[max(a - k, 0)]) < tol:
            start += 1
        while end > start and abs(tq[end - 1] - tq[min(b + k, n - 1)]) < tol:
            end -= 1
        steps.append((start, end))
    return steps

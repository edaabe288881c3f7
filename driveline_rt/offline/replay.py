"""Offline replay: a log's frames through the same pipeline as the service, as fast as it goes.

Ticks fall on the log's own time base at ``t_origin + n·period``; a tick sees every frame
stamped before it, exactly as the live loop sees every frame that arrived before its deadline.
``t_origin`` is the whole second at or before the first frame, so the estimates of a simulated
log line up with the simulator's truth sample for sample.
"""

from __future__ import annotations

import csv
import gc
import math
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from driveline_rt.can.bulk import BulkCandumpReader, KeptColumns, chunk_columns
from driveline_rt.can.bulk_decode import BlockDecode, BulkDecoder
from driveline_rt.can.frame import CanFrame
from driveline_rt.can.logs import CanLogReader
from driveline_rt.offline.batch_sampler import TickInputs, sample_run
from driveline_rt.onboard.pipeline import EstimationPipeline
from driveline_rt.signals import ObserverOutputs

EST_HEADER = ("t_s", "shaft_torque_nm", "road_slope_rad", "mode", "valid", "gear",
              "engine_speed_rad_s", "wheel_speed_rad_s", "backlash_pos_rad", "invalid_inputs",
              "backlash_half_rad_est", "ratio_error_est", "torque_offset_nm_est",
              "torque_scale_est")


#: Runs of fewer frames are fed one by one: sampling a run costs about 0.3 ms of numpy calls,
#: the frames between two BAM packets (a dozen) 15 µs one at a time.
MIN_BULK_RUN = 64


@dataclass
class ReplayResult:
    frames: int = 0
    ticks: int = 0
    t_origin: float = 0.0
    duration_s: float = 0.0
    rows: list[tuple] = field(default_factory=list)


@contextmanager
def collector_paused() -> Iterator[None]:
    """No automatic garbage collection inside: the replay loop makes no reference cycles (a
    test checks it), only a tuple per tick and a few per decoded frame, and the collections
    those trigger, which walk every survivor again, took 12-20 % of a 600 s log's replay."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def replay_frames(frames: Iterable[CanFrame], pipeline: EstimationPipeline, period_s: float,
                  *, keep_rows: bool = True,
                  on_tick: Callable[[float, ObserverOutputs], None] | None = None,
                  progress: Callable[[float], None] | None = None,
                  bulk_decode: bool = True) -> ReplayResult:
    """Feed ``frames`` (time-ordered) and tick the pipeline on the log's time base.

    ``bulk_decode`` decodes the mapped messages' signals a chunk of frames at a time
    (``can/bulk_decode.py``) and samples the ticks between the frames that need the decoder
    itself in bulk (``batch_sampler.py``): the same values, counters and estimates as ``feed``
    decoding each frame and ``tick`` sampling each tick, which ``bulk_decode=False`` does,
    the reference the tests compare with.

    Given a ``CanLogReader``, the frames nobody reads are skipped by the reader
    (``iter_kept``) and only added to the frame counts at the end: a tick due before such a
    frame runs at the next frame read instead, on the same inputs, so the estimates are the
    same, and the reader always yields the last frame, so the ticks end at the same time.
    """
    with collector_paused():
        return _replay(frames, pipeline, period_s, keep_rows, on_tick, progress, bulk_decode)


class _Ticker:
    """The ticks on the log's time base, ``t_origin + n·period``, and the rows they give."""

    def __init__(self, pipeline: EstimationPipeline, period_s: float, keep_rows: bool,
                 on_tick: Callable[[float, ObserverOutputs], None] | None,
                 progress: Callable[[float], None] | None, rows: list) -> None:
        self.pipeline = pipeline
        self.period_s = period_s
        self.rows = rows if keep_rows else None
        self.on_tick = on_tick
        self.progress = progress
        self.n = 0
        self.ticks = 0
        self.next_tick = math.inf
        self.t_origin = 0.0

    def start(self, t: float) -> None:
        """The first frame, at ``t``, sets the time base."""
        self.t_origin = t_origin = float(math.floor(t))
        self.n = math.floor((t - t_origin) / self.period_s)
        self.next_tick = t_origin + (self.n + 1) * self.period_s

    def run_until(self, t: float) -> None:
        """Every tick due at or before ``t`` (a frame stamped ``t`` comes after them)."""
        tick = self.pipeline.tick
        inputs = self.pipeline.inputs
        while t >= self.next_tick:
            self._done(self.next_tick, tick(self.next_tick), inputs.invalid_inputs)

    def due_until(self, t: float) -> np.ndarray:
        """The times of the ticks ``run_until(t)`` would run, as ``next_tick`` computes them."""
        m = max(0, math.floor((t - self.t_origin) / self.period_s) - self.n + 1)
        times = self.t_origin + np.arange(self.n + 1, self.n + 1 + m) * self.period_s
        return times[:np.searchsorted(times, t, side="right")]

    def run_sampled(self, times: np.ndarray, sampled: TickInputs) -> None:
        """The ticks at ``times``, their inputs sampled beforehand (``batch_sampler``)."""
        p = self.pipeline
        decoder_tick, step, inputs, out = p.decoder.tick, p.observer.step, p.inputs, p.outputs
        for k, t in enumerate(times.tolist()):
            decoder_tick(t)  # expires BAM transfers; nothing is contested (the caller checks)
            inputs.engine_torque_nm = sampled.torque[k]
            inputs.engine_speed_rad_s = sampled.engine_speed[k]
            inputs.wheel_speed_rad_s = sampled.wheel_speed[k]
            inputs.engine_speed_new = sampled.engine_speed_new[k]
            inputs.wheel_speed_new = sampled.wheel_speed_new[k]
            inputs.gear = sampled.gear[k]
            inputs.gear_ratio = sampled.gear_ratio[k]
            inputs.coupled = sampled.coupled[k]
            inputs.engaged = sampled.engaged[k]
            inputs.clutch_open = sampled.clutch_open[k]
            inputs.valid = sampled.valid[k]
            inputs.invalid_inputs = invalid = sampled.invalid[k]
            step(inputs, out)
            self._done(t, out, invalid)

    def _done(self, t: float, out: ObserverOutputs, invalid: int) -> None:
        tr = t - self.t_origin
        if self.rows is not None:
            self.rows.append((tr, out.shaft_torque_nm, out.road_slope_rad, out.mode, out.valid,
                              out.gear, out.engine_speed_rad_s, out.wheel_speed_rad_s,
                              out.backlash_pos_rad, invalid, out.backlash_half_rad_est,
                              out.ratio_error_est, out.torque_offset_nm_est,
                              out.torque_scale_est))
        if self.on_tick is not None:
            self.on_tick(tr, out)
        self.n += 1
        self.ticks += 1
        self.next_tick = self.t_origin + (self.n + 1) * self.period_s
        if self.progress is not None and self.ticks % 1000 == 0:
            self.progress(tr)


def _replay(frames: Iterable[CanFrame], pipeline: EstimationPipeline, period_s: float,
            keep_rows: bool, on_tick: Callable[[float, ObserverOutputs], None] | None,
            progress: Callable[[float], None] | None, bulk_decode: bool) -> ReplayResult:
    res = ReplayResult()
    reader = frames if isinstance(frames, CanLogReader) else None  # or its bulk subclass
    keep = pipeline.decoder.reads
    ticker = _Ticker(pipeline, period_s, keep_rows, on_tick, progress, res.rows)
    if not bulk_decode:
        count, t = _feed_each(reader.iter_kept(keep) if reader is not None else frames,
                              pipeline, ticker)
    else:
        if isinstance(reader, BulkCandumpReader):
            blocks = reader.iter_kept_blocks(keep)
        else:
            blocks = chunk_columns(reader.iter_kept(keep) if reader else frames)
        decode = BulkDecoder(pipeline.decoder).decode
        count = 0
        t = 0.0
        for cols in blocks:
            if len(cols):
                _feed_block(cols, decode(cols), pipeline, ticker)
                count += len(cols)
                t = cols.t[-1]
    if reader is not None:
        count += reader.skipped_frames
        pipeline.decoder.counters.frames_in += reader.skipped_frames
    res.frames = count
    res.ticks = ticker.ticks
    res.t_origin = ticker.t_origin
    res.duration_s = t - ticker.t_origin
    return res


def _feed_each(frames: Iterable[CanFrame], pipeline: EstimationPipeline, ticker: _Ticker
               ) -> tuple[int, float]:
    """The reference: each frame decoded by ``feed``, the ticks due before it first."""
    feed = pipeline.feed
    count = 0
    t = 0.0
    for t, can_id, data, error, extended in frames:
        if t >= ticker.next_tick:
            ticker.run_until(t)
        elif ticker.next_tick == math.inf:
            ticker.start(t)
        feed(t, can_id, data, error, extended)
        count += 1
    return count, t


def _feed_block(cols: KeptColumns, dec: BlockDecode, pipeline: EstimationPipeline,
                ticker: _Ticker) -> None:
    """A block: runs of frames that only set inputs, with their ticks, in bulk
    (``batch_sampler``); each frame that needs the decoder itself, one at a time."""
    n = len(cols)
    times = np.asarray(cols.t)
    if ticker.next_tick == math.inf:
        ticker.start(cols.t[0])
    start = 0
    for stop in [*dec.singles, n]:
        if stop > start:
            _feed_run(cols, dec, times, start, stop, pipeline, ticker)
        if stop < n:
            t = cols.t[stop]
            ticker.run_until(t)
            op = dec.op(stop)
            if op is None:
                pipeline.feed(t, cols.can_id[stop], cols.data[stop], cols.error[stop],
                              cols.extended[stop])
            else:
                pipeline.decoder.feed_decoded(t, cols.can_id[stop], cols.data[stop], op)
        start = stop + 1


def _feed_run(cols: KeptColumns, dec: BlockDecode, times: np.ndarray, start: int, stop: int,
              pipeline: EstimationPipeline, ticker: _Ticker) -> None:
    """Frames ``start:stop``, all decoded in bulk and none with a rate verdict, and the ticks
    due up to the last of them."""
    decoder = pipeline.decoder
    ticks = ticker.due_until(cols.t[stop - 1]) if stop - start >= MIN_BULK_RUN else None
    if (ticks is None or decoder.contested_sources
            or (len(ticks) and ticks[0] < decoder.guard.latest_until)):
        # short (numpy's per-call cost would exceed the work), or an address is or may be
        # contested during the run: frame by frame
        for i in range(start, stop):
            ticker.run_until(cols.t[i])
            decoder.feed_decoded(cols.t[i], cols.can_id[i], cols.data[i], dec.op(i))
        return
    updates = {}
    c = decoder.counters
    for pc in dec.columns:
        lo, hi = np.searchsorted(pc.positions, (start, stop))
        if hi == lo:
            continue
        at = pc.positions[lo:hi]
        for index, values in zip(pc.indices, pc.values, strict=True):
            updates[index] = (times[at], values[lo:hi])
        c.out_of_range += int(pc.n_oor[lo:hi].sum())
        c.not_available += int(pc.n_na[lo:hi].sum())
        c.frames_rejected += int(pc.rejected[lo:hi].sum())
    c.frames_in += stop - start
    ticker.run_sampled(ticks, sample_run(pipeline.sampler, ticks, updates))


def write_estimates(rows: list[tuple], path: str | Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(EST_HEADER)
        for r in rows:
            w.writerow((f"{r[0]:.4f}", repr(r[1]), repr(r[2]), r[3], int(r[4]), r[5],
                        repr(r[6]), repr(r[7]), repr(r[8]), r[9], repr(r[10]), repr(r[11]),
                        repr(r[12]), repr(r[13])))

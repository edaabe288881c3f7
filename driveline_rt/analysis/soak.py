"""The soak: hours of simulated traffic through the pipeline offline, then minutes live through the
service loop, checking that memory stays flat, every counter adds up and no tick is lost.

Offline, a scenario's frames are repeated back to back (shifted in time) for the requested
duration and replayed as fast as they go; live, the same frames are paced onto a bus from a
second thread while the real ``Service`` loop runs on it, and the same thread receives what the
service publishes. Each part returns figures and a list of failed checks; nothing here asserts
timing (overruns are reported, not judged), only accounting: frames in = frames sent that pass
the kernel filters, ticks + skipped ticks = wall time / period, sends + dropped sends = what the
output rates call for = what a listener on the bus received, with no gap in DRV_EST1's alive
counter.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import can

from driveline_rt.can.frame import CanFrame
from driveline_rt.can.j1939 import passes_filters
from driveline_rt.offline.replay import replay_frames
from driveline_rt.onboard.pipeline import LoadedRuntime

log = logging.getLogger(__name__)

#: Allowed RSS growth from the end of the warm-up (the first fifth) to the end of a part.
RSS_GROWTH_LIMIT_MIB = 8.0


def rss_mib(pid: int | None = None) -> float:
    """Resident set size of this process (or of ``pid``) now (Linux /proc; 0 elsewhere)."""
    try:
        with open(f"/proc/{pid or 'self'}/statm", encoding="ascii") as fh:
            pages = int(fh.read().split()[1])
    except (OSError, ValueError, IndexError):
        return 0.0
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


@dataclass
class SoakPart:
    name: str
    duration_s: float = 0.0
    wall_s: float = 0.0  # how long the part took
    frames_sent: int = 0
    frames_send_failed: int = 0  # live: the simulated ECUs' own sends that failed (ENOBUFS)
    frames_expected_in: int = 0
    frames_in: int = 0
    frames_rejected: int = 0
    ticks: int = 0
    ticks_expected: int = 0
    skipped_ticks: int = 0
    overruns: int = 0
    frames_out: int = 0
    frames_out_dropped: int = 0
    frames_out_expected: int = 0
    frames_held: int = 0  # outputs not sent while our J1939 address claim was not done
    frames_out_seen: int = 0  # by the listener on the bus
    alive_gaps: int = 0  # DRV_EST1 frames the listener saw whose alive counter skipped
    valid_ticks: int = 0
    observer_resets: int = 0
    observer_outliers: int = 0  # measurements the observer left out (innovation beyond bound)
    rss_start_mib: float = 0.0
    rss_after_warmup_mib: float = 0.0
    rss_end_mib: float = 0.0
    rss_samples_mib: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)

    @property
    def rss_growth_mib(self) -> float:
        return self.rss_end_mib - self.rss_after_warmup_mib

    def check(self, ok: bool, what: str) -> None:
        if not ok:
            self.failures.append(what)

    def summary(self) -> str:
        lines = [f"{self.name}: {self.duration_s:.0f} s in {self.wall_s:.1f} s wall time, "
                 f"{self.frames_sent} frames sent, "
                 f"{self.frames_in} in (expected {self.frames_expected_in}), "
                 f"{self.frames_rejected} rejected",
                 f"  ticks {self.ticks} + skipped {self.skipped_ticks} (expected "
                 f"{self.ticks_expected}), overruns {self.overruns}, valid "
                 f"{100.0 * self.valid_ticks / max(self.ticks, 1):.1f} %, observer resets "
                 f"{self.observer_resets}, outliers left out {self.observer_outliers}"]
        if self.name == "live":
            lines.append(f"  frames out {self.frames_out} + dropped {self.frames_out_dropped} "
                         f"(expected {self.frames_out_expected}), seen on the bus "
                         f"{self.frames_out_seen}, alive-counter gaps {self.alive_gaps}, "
                         f"ECU send failures {self.frames_send_failed}")
        lines.append(f"  RSS {self.rss_start_mib:.1f} -> {self.rss_after_warmup_mib:.1f} "
                     f"(after warm-up) -> {self.rss_end_mib:.1f} MiB: growth "
                     f"{self.rss_growth_mib:+.2f} MiB (limit {RSS_GROWTH_LIMIT_MIB:.0f})")
        lines.append("  OK" if not self.failures else "  FAILED: " + "; ".join(self.failures))
        return "\n".join(lines)


def repeated_frames(frames: list[CanFrame], duration_s: float) -> Iterator[CanFrame]:
    """``frames`` (one scenario) back to back, each copy shifted by the scenario's length,
    until ``duration_s``. The observer sees a jump at each seam (speeds and gear restart): it
    resets or goes invalid there, which is part of what a soak should survive."""
    if not frames:
        return
    span = math.ceil(frames[-1][0] + 0.01)
    new = tuple.__new__  # a soak repeats millions of frames: skip CanFrame's Python __new__
    k = 0
    while True:
        base = k * span
        for t, cid, data, err, ext in frames:
            tt = base + t
            if tt >= duration_s:
                return
            yield new(CanFrame, (tt, cid, data, err, ext))
        k += 1


def soak_offline(runtime: LoadedRuntime, frames: list[CanFrame],
                 duration_s: float) -> SoakPart:
    part = SoakPart("offline", duration_s=duration_s)
    wall0 = time.monotonic()
    pipe = runtime.pipeline()
    period = runtime.config.config.loop.period_s
    part.rss_start_mib = rss_mib()
    warmup_tick = round(0.2 * duration_s / period)
    state = {"n": 0, "valid": 0}

    def on_tick(_t: float, out) -> None:
        n = state["n"] = state["n"] + 1
        state["valid"] += out.valid
        if n == warmup_tick:
            part.rss_after_warmup_mib = rss_mib()
        if n % 6000 == 0:
            part.rss_samples_mib.append(rss_mib())

    sent = 0
    t_first = t_last = 0.0

    def counted():
        nonlocal sent, t_first, t_last
        for f in repeated_frames(frames, duration_s):
            if not sent:
                t_first = f.t_s
            sent += 1
            t_last = f.t_s
            yield f

    res = replay_frames(counted(), pipe, period, keep_rows=False, on_tick=on_tick)
    part.wall_s = time.monotonic() - wall0
    part.rss_end_mib = rss_mib()
    if not part.rss_after_warmup_mib:
        part.rss_after_warmup_mib = part.rss_start_mib
    c = pipe.decoder.counters
    part.frames_sent = sent
    part.frames_expected_in = sent
    part.frames_in = c.frames_in
    part.frames_rejected = c.frames_rejected
    part.ticks = res.ticks
    part.valid_ticks = state["valid"]
    part.observer_resets = pipe.observer.resets
    part.observer_outliers = pipe.observer.outliers
    # one tick per period between the first frame and the last (the replay's grid may put
    # one more or one fewer in that span)
    part.ticks_expected = math.floor((t_last - t_first) / period)
    part.check(part.frames_in == part.frames_sent, "frames_in != frames sent")
    part.check(part.frames_rejected == 0, "frames rejected")
    part.check(abs(part.ticks - part.ticks_expected) <= 1,
               f"ticks {part.ticks} != expected {part.ticks_expected}")
    part.check(part.rss_growth_mib <= RSS_GROWTH_LIMIT_MIB, "memory grew")
    part.check(part.valid_ticks > 0.5 * part.ticks, "valid less than half the time")
    return part


class _Peer(threading.Thread):
    """The ECUs and a listener on a second bus, in one thread: puts the repeated frames on the
    bus at their times, counting what went out and what of it the service's kernel filters let
    through, and in between receives what the service publishes. Receiving is also what keeps
    this bus's queue from growing: python-can's virtual bus queues every frame for every other
    bus on the channel until it is read."""

    def __init__(self, bus: can.BusABC, frames: list[CanFrame],
                 duration_s: float, filters: list[dict] | None, output_ids: set[int],
                 est1_id: int) -> None:
        super().__init__(daemon=True, name="soak-ecu")
        self.bus = bus
        self.frames = frames
        self.duration_s = duration_s
        self.filters = filters
        self.output_ids = output_ids
        self.est1_id = est1_id
        self.sent = 0
        self.sent_relevant = 0
        self.dropped = 0
        self.seen = 0
        self.alive_gaps = 0
        self._alive: int | None = None
        self.stop_event = threading.Event()

    def run(self) -> None:
        msg = can.Message(is_extended_id=True)
        t0 = time.monotonic()
        passes: dict[int, bool] = {}
        for t, cid, data, _, _ in repeated_frames(self.frames, self.duration_s):
            if self.stop_event.is_set():
                break
            self._receive_until(t0 + t)
            msg.arbitration_id = cid
            msg.data = data
            msg.dlc = len(data)
            try:
                self.bus.send(msg, timeout=0.0)
            except (can.CanError, OSError):
                self.dropped += 1
                continue
            self.sent += 1
            p = passes.get(cid)
            if p is None:
                p = passes[cid] = passes_filters(self.filters, cid)
            self.sent_relevant += p
        while not self.stop_event.is_set():
            self._receive_until(time.monotonic() + 0.1)
        self._receive_until(time.monotonic())  # what the service sent last

    def _receive_until(self, when: float) -> None:
        recv = self.bus.recv
        while True:
            try:
                m = recv(timeout=max(0.0, when - time.monotonic()))
            except (can.CanError, OSError):
                return
            if m is None:
                return
            cid = m.arbitration_id
            if cid not in self.output_ids:
                continue
            self.seen += 1
            if cid == self.est1_id and len(m.data) > 4:
                alive = m.data[4] >> 4  # DRV_EST1 AliveCounter: bits 36..39
                if self._alive is not None and alive != (self._alive + 1) & 0xF:
                    self.alive_gaps += 1
                self._alive = alive


def soak_live(runtime: LoadedRuntime, frames: list[tuple[float, int, bytes]], duration_s: float, *,
              interface: str = "virtual", channel: str | None = None) -> SoakPart:
    """The real service loop for ``duration_s`` on ``interface``/``channel`` (a private
    virtual channel by default), fed from a second bus on the same channel."""
    from driveline_rt.onboard.service import Service, open_bus

    part = SoakPart("live", duration_s=duration_s)
    cfg = runtime.config.config
    pipe = runtime.pipeline()
    channel = channel or f"soak-{os.getpid()}"
    filters = pipe.can_filters() if cfg.can.kernel_filters else None
    svc_bus = open_bus(interface, channel, filters=filters)
    ecu_bus = open_bus(interface, channel)
    service = Service(runtime, svc_bus, pipeline=pipe)
    # the ECU starts a little after the loop, and the loop ends a little after the ECU, so every
    # frame sent falls inside the service's run
    enc = service.encoder
    peer = _Peer(ecu_bus, frames, duration_s, filters,
                 {enc.est1_id, enc.est2_id, enc.status_id, enc.status2_id, enc.est3_id}
                 - {None}, enc.est1_id)
    period = cfg.loop.period_s
    loop_s = duration_s + 1.0
    part.rss_start_mib = rss_mib()
    valid = [0]
    tick = pipe.tick

    def counting_tick(t_s: float):
        out = tick(t_s)
        valid[0] += out.valid
        return out

    pipe.tick = counting_tick  # type: ignore[method-assign]
    end_ns = [0]
    crashed: list[BaseException] = []

    def run() -> None:
        try:
            service.run(duration_s=loop_s)
        except BaseException as exc:  # reported as a failed check, not lost in a thread
            crashed.append(exc)
            log.exception("the service loop raised")
        end_ns[0] = time.monotonic_ns()

    runner = threading.Thread(target=run, daemon=True, name="soak-service")
    t_start = time.monotonic()
    try:
        runner.start()
        time.sleep(0.5)
        peer.start()
        warm = t_start + 0.2 * loop_s
        while runner.is_alive():
            runner.join(1.0)
            part.rss_samples_mib.append(rss_mib())
            if not part.rss_after_warmup_mib and time.monotonic() >= warm:
                part.rss_after_warmup_mib = rss_mib()
        peer.stop_event.set()
        peer.join(5.0)
    finally:
        service.stop()
        runner.join(5.0)
        svc_bus.shutdown()
        ecu_bus.shutdown()
    part.wall_s = time.monotonic() - t_start
    part.rss_end_mib = rss_mib()
    if not part.rss_after_warmup_mib:
        part.rss_after_warmup_mib = part.rss_start_mib
    keeper = service.keeper
    snap = service.snapshot()
    part.frames_sent = peer.sent
    part.frames_send_failed = peer.dropped
    part.frames_expected_in = peer.sent_relevant
    part.frames_in = snap.frames_in
    part.frames_rejected = snap.frames_rejected
    part.ticks = snap.ticks
    part.skipped_ticks = snap.skipped_ticks
    part.overruns = snap.overruns
    # wall time from the loop's start to its end, in periods: every one of them must be a tick
    # that ran or a tick counted as skipped (the last may be up to a period late)
    elapsed_s = (end_ns[0] - keeper.start_ns) * 1e-9 if keeper and end_ns[0] else 0.0
    part.ticks_expected = math.floor(elapsed_s / period)
    part.frames_out = snap.frames_out
    part.frames_out_dropped = snap.frames_out_dropped
    part.frames_out_expected = service.frames_out_due(snap.ticks) - service.counters.frames_held
    part.frames_held = service.counters.frames_held
    part.frames_out_seen = peer.seen
    part.alive_gaps = peer.alive_gaps
    part.valid_ticks = valid[0]
    part.observer_resets = snap.observer_resets
    part.observer_outliers = snap.observer_outliers
    part.check(not crashed, f"the service loop raised {crashed[0]!r}" if crashed else "")
    part.check(part.frames_in == part.frames_expected_in,
               f"frames_in {part.frames_in} != frames sent through the filters "
               f"{part.frames_expected_in}")
    part.check(part.frames_rejected == 0, "frames rejected")
    # every tick either ran or was counted as skipped: none lost
    part.check(keeper is not None and keeper.ticks == part.ticks + part.skipped_ticks,
               "ticks + skipped != ticks started")
    part.check(part.ticks == round(loop_s / period), "the loop stopped early")
    lost = part.ticks_expected - (part.ticks + part.skipped_ticks)
    part.check(-1 <= lost <= 1, f"{lost} ticks neither run nor counted as skipped")
    part.check(part.frames_out + part.frames_out_dropped == part.frames_out_expected,
               "frames out + dropped != what the output rates call for")
    part.check(part.frames_out_seen == part.frames_out,
               f"the listener saw {part.frames_out_seen} of {part.frames_out} frames sent")
    part.check(part.alive_gaps == 0, f"{part.alive_gaps} gaps in DRV_EST1's alive counter")
    part.check(part.valid_ticks > 0.5 * part.ticks, "valid less than half the time")
    part.check(part.rss_growth_mib <= RSS_GROWTH_LIMIT_MIB, "memory grew")
    # a real bus may refuse a send now and then (reported above); the virtual one never does
    part.check(peer.dropped == 0 or interface != "virtual", "the ECU could not send")
    return part

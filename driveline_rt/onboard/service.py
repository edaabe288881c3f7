"""The real-time service loop: drain the bus, tick the pipeline on fixed deadlines, publish.

One thread. Each tick (period from the config, 10 ms by default, 1 ms works):

1. wait for the tick's absolute deadline on the CAN socket itself, so frames are decoded as
   they arrive instead of piling up (no Notifier thread: its hand-over adds milliseconds when
   the interpreter is busy);
2. drain whatever else has arrived, stamping each frame with the loop's monotonic clock;
3. sample-and-hold the inputs with their ages, step the observer;
4. encode and send DRV_EST1 (every tick by default), DRV_EST2 and DRV_STATUS(2) at their rates,
   but only while our J1939-81 address claim allows it (``can.address_claim``: 250 ms after our
   Address Claimed, never after losing the address);
5. ping the systemd watchdog, but only while the loop keeps its deadlines.

Nothing here is physics: the pipeline (``pipeline.py``) owns decoding and estimation and never
sees a clock; this module owns the clock, the bus, signals and systemd.
"""

from __future__ import annotations

import errno
import logging
import math
import select
import signal
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can

from driveline_rt.can.address_claim import AddressClaimer, ClaimEvent, ClaimState
from driveline_rt.can.codec import OutputEncoder
from driveline_rt.can.j1939 import passes_filters
from driveline_rt.errors import BusUnavailable, ConfigError
from driveline_rt.onboard import learned_state, realtime
from driveline_rt.onboard.pacing import RateKeeper
from driveline_rt.onboard.pipeline import EstimationPipeline, LoadedRuntime
from driveline_rt.onboard.sdnotify import SystemdNotifier, watchdog_interval_s
from driveline_rt.signals import InputFlag, ObserverOutputs

log = logging.getLogger(__name__)

# SocketCAN error-frame classes (linux/can/error.h) that mean the controller is in trouble.
CAN_ERR_CRTL = 0x00000004
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_RESTARTED = 0x00000100
#: The last stretch before each deadline is slept, not spent waiting for frames.
FINAL_SLEEP_S = 0.0002
#: While the required inputs keep going stale and fresh, say so at most once a second.
INVALID_LOG_INTERVAL_S = 1.0
# getsockopt(SO_MEMINFO) (asm-generic/socket.h; Python does not name it) gives the socket's
# counters, SK_MEMINFO_DROPS (linux/sock_diag.h) the frames the kernel dropped because our
# receive queue was full: the frames a slow loop lost, counted without touching the recv path.
SO_MEMINFO = 55
SK_MEMINFO_DROPS = 8


@dataclass
class ServiceCounters:
    ticks: int = 0
    frames_out: int = 0
    frames_out_dropped: int = 0  # ENOBUFS or interface down: dropped, never waited for
    bus_errors: int = 0  # controller problems and bus-off reported by error frames
    bus_offs: int = 0
    receive_errors: int = 0  # recv failed (interface down)
    watchdog_pings: int = 0
    kernel_dropped: int = 0  # passed the kernel filters, dropped with the receive queue full
    frames_held: int = 0  # outputs not sent: our address not (or no longer) claimed
    network_frames_out: int = 0  # Address Claimed / Cannot Claim (not in frames_out)
    ticks_held: int = 0  # ticks whose outputs were held so


@dataclass(frozen=True)
class ServiceSnapshot:
    """Every counter of a running or finished service at one moment, for reports and tests."""

    ticks: int
    skipped_ticks: int
    overruns: int
    frames_in: int
    frames_rejected: int
    frames_out: int
    frames_out_dropped: int
    bus_errors: int
    bus_offs: int
    receive_errors: int
    watchdog_pings: int
    observer_resets: int
    observer_outliers: int
    stale_inputs: int


class Service:
    """The service loop around one bus and one pipeline.

    ``stop()`` may be called from a signal handler or another thread; the loop then finishes
    its tick, and ``run()`` returns after closing nothing it did not open (the caller owns the
    bus).
    """

    def __init__(self, runtime: LoadedRuntime, bus: can.BusABC, *,
                 pipeline: EstimationPipeline | None = None,
                 notifier: SystemdNotifier | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        cfg = runtime.config.config
        self.cfg = cfg
        self.bus = bus
        self.pipeline = pipeline or runtime.pipeline()
        self.period_s = cfg.loop.period_s
        self.notifier = notifier or SystemdNotifier()
        self._clock = clock_ns
        self._stop = threading.Event()
        self.counters = ServiceCounters()
        self.keeper: RateKeeper | None = None
        self.encoder = OutputEncoder(runtime.db, cfg.j1939.source_address,
                                     dbc_path=str(runtime.config.dbc_path))
        self._db = runtime.db
        self.claimer = AddressClaimer(cfg.j1939.name_value, cfg.j1939.source_address,
                                      tuple(cfg.j1939.fallback_addresses))
        self._may_transmit = self.claimer.may_transmit
        self._claim_started = False
        ticks = self.period_s
        self._est1_every = max(1, round(cfg.outputs.est1_period_s / ticks))
        self._est2_every = max(1, round(cfg.outputs.est2_period_s / ticks))
        self._status_every = max(1, round(cfg.outputs.status_period_s / ticks))
        self._counters_every = max(1, round(cfg.logging.counters_interval_s / ticks))
        self._overrun_log_ns = round(cfg.logging.overrun_log_interval_s * 1e9)
        self._last_overrun_log_ns = -(10**18)
        self._overruns_logged = 0
        self._skipped_seen = 0  # the keeper's skipped ticks the observer has coasted over
        self._invalid_logged = int(InputFlag.NONE)
        self._invalid_log_t = -math.inf
        # Messages are built once; each tick only refreshes their payload and timestamp.
        self._msg_est1 = can.Message(arbitration_id=self.encoder.est1_id, is_extended_id=True,
                                     data=bytes(8))
        self._msg_est2 = can.Message(arbitration_id=self.encoder.est2_id, is_extended_id=True,
                                     data=bytes(8))
        self._msg_status = can.Message(arbitration_id=self.encoder.status_id,
                                       is_extended_id=True, data=bytes(8))
        self._msg_status2 = can.Message(arbitration_id=self.encoder.status2_id or 0,
                                        is_extended_id=True, data=bytes(8))
        self._msg_est3 = None if self.encoder.est3_id is None else can.Message(
            arbitration_id=self.encoder.est3_id, is_extended_id=True, data=bytes(8))
        # learned values (backlash, speed ratio) survive a restart: onboard/learned_state.py
        self._state_path = runtime.state_path
        self._vehicle_hash = runtime.vehicle.content_hash()
        self._state_every = max(1, round(learned_state.SAVE_INTERVAL_S / ticks))
        self._state_writer: threading.Thread | None = None
        if self._state_path is not None and self.pipeline.restore_learned(
                self._state_path, self._vehicle_hash):
            log.info("learned values restored from %s", self._state_path)
        wd = watchdog_interval_s()
        self._watchdog_every = max(1, round(wd / ticks)) if wd else 0
        self._overruns_at_ping = 0
        self.stall_hook: Callable[[], None] | None = None  # tests: simulate a hung tick
        self._final_sleep_s = min(FINAL_SLEEP_S, 0.25 * self.period_s)
        try:
            self._fd: int | None = bus.fileno()
        except (NotImplementedError, AttributeError, OSError):
            self._fd = None  # e.g. python-can's virtual bus: poll with recv(timeout)
        # Where the filters are not applied in the kernel (python-can's virtual bus), python-can
        # filters in recv(), and recv(0) returns None at the first frame it drops: the drain
        # would stop there and leave the rest for later ticks. The service takes the filters
        # over and drops those frames itself; the bus is left without them, so a second
        # Service on the same bus does not filter.
        self._accepted: dict[int, bool] | None = None
        self._filters: list[dict] = []
        if bus.filters and not _kernel_filtered(bus):
            self._filters = list(bus.filters)
            self._accepted = {}
            bus.set_filters(None)

    # -- what it publishes and has counted ---------------------------------------------------

    @property
    def outputs(self) -> tuple[tuple[can.Message, int], ...]:
        """Each output message (DRV_EST1, DRV_EST2, DRV_STATUS, and DRV_EST3 / DRV_STATUS2 where
        the DBC has them) with its period in ticks."""
        est3 = (((self._msg_est3, self._est2_every),) if self._msg_est3 is not None else ())
        status2 = (((self._msg_status2, self._status_every),)
                   if self.encoder.status2_id is not None else ())
        return ((self._msg_est1, self._est1_every), (self._msg_est2, self._est2_every), *est3,
                (self._msg_status, self._status_every), *status2)

    def frames_out_due(self, ticks: int) -> int:
        """How many frames the output rates call for in ``ticks`` ticks."""
        return sum(ticks // every for _, every in self.outputs)

    def snapshot(self) -> ServiceSnapshot:
        p = self.pipeline
        c = p.decoder.counters
        k = self.keeper
        sc = self.counters
        return ServiceSnapshot(
            ticks=sc.ticks, skipped_ticks=k.skipped_ticks if k else 0,
            overruns=k.overruns if k else 0, frames_in=c.frames_in,
            frames_rejected=c.frames_rejected, frames_out=sc.frames_out,
            frames_out_dropped=sc.frames_out_dropped, bus_errors=sc.bus_errors,
            bus_offs=sc.bus_offs, receive_errors=sc.receive_errors,
            watchdog_pings=sc.watchdog_pings, observer_resets=p.observer.resets,
            observer_outliers=p.observer.outliers, stale_inputs=p.sampler.stale_inputs)

    # -- control -----------------------------------------------------------------------------

    def stop(self, *_: object) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def install_signal_handlers(self) -> None:
        signal.signal(signal.SIGTERM, self.stop)
        signal.signal(signal.SIGINT, self.stop)

    # -- the loop ----------------------------------------------------------------------------

    def run(self, *, max_ticks: int | None = None, duration_s: float | None = None) -> int:
        """Run until ``stop()`` (or for ``max_ticks`` / ``duration_s``); returns 0."""
        keeper = self.keeper = RateKeeper(self.period_s, self._clock)
        self._overruns_logged = 0  # the new keeper counts from 0: so does its overrun log
        self._last_overrun_log_ns = -(10**18)
        self._skipped_seen = 0
        if duration_s is not None:
            max_ticks = round(duration_s / self.period_s)
        if not self._claim_started:  # once per Service: a second run() keeps the address
            self._claim_started = True
            self._send_network(self.claimer.start(self._clock() * 1e-9))
        self.notifier.ready(f"running at {1 / self.period_s:.0f} Hz on {self.bus.channel_info}")
        log.info("service started: %.1f ms loop, observer %s, SA 0x%02X",
                 self.period_s * 1e3, self.cfg.loop.observer, self.encoder.source_address)
        wait = self._wait_for_deadline
        start_tick = keeper.start_tick
        tick = self.tick
        counters = self.counters
        first = counters.ticks
        while not self._stop.is_set():
            wait(keeper)
            tick(start_tick())
            if max_ticks is not None and counters.ticks - first >= max_ticks:
                break
        self.notifier.stopping()
        if self._state_path is not None:
            if self._state_writer is not None:
                self._state_writer.join()
            self.pipeline.save_learned(self._state_path, self._vehicle_hash)
        self.log_counters()
        log.info("service stopped after %d ticks", counters.ticks - first)
        return 0

    def tick(self, t_ns: int) -> None:
        """One tick once its deadline ``t_ns`` has passed: drain, step, publish, watchdog.

        ``run`` calls it; the benchmark times it on its own (``keeper`` must be set)."""
        pipe = self.pipeline
        counters = self.counters
        keeper = self.keeper
        missed = keeper.skipped_ticks - self._skipped_seen
        if missed:
            self._skipped_seen = keeper.skipped_ticks
            pipe.coast(missed)  # the observer's model keeps the bus's time
        self._drain()
        if self.stall_hook is not None:
            self.stall_hook()
        t = t_ns * 1e-9
        out = pipe.tick(t)
        n = counters.ticks = counters.ticks + 1
        if t >= self.claimer.next_due_s:  # a Cannot Claim held back by its random delay
            self._send_network(self.claimer.due(t))
        if self._may_transmit(t):
            self._publish(n, t, out)
        else:
            self._hold_outputs(n)
        if pipe.inputs.invalid_inputs != self._invalid_logged:
            self._log_invalid_inputs(t, pipe.inputs.invalid_inputs)
        if keeper.overruns != self._overruns_logged:
            self._log_overruns(t_ns)
        if self._watchdog_every and n % self._watchdog_every == 0:
            self._maybe_ping_watchdog()
        if n % self._counters_every == 0:
            self.log_counters()

    def _publish(self, n: int, t: float, out: ObserverOutputs) -> None:
        """Send what tick ``n`` is due to send (our address claimed)."""
        pipe = self.pipeline
        enc = self.encoder
        if n % self._est1_every == 0:
            est1 = self._msg_est1
            est1.data = enc.encode_est1(out, pipe.inputs.invalid_inputs)
            self._send(est1, t)
        if n % self._est2_every == 0:
            est2 = self._msg_est2
            est2.data = enc.encode_est2(out)
            self._send(est2, t)
            if self._msg_est3 is not None:
                est3 = self._msg_est3
                est3.data = enc.encode_est3(out)
                self._send(est3, t)
        if self._state_path is not None and n % self._state_every == 0:
            self._save_learned_in_background()
        if n % self._status_every == 0:
            status = self._msg_status
            status.data = enc.encode_status(
                pipe.decoder.counters, stale_inputs=pipe.sampler.stale_inputs,
                overruns=self.keeper.overruns, observer_resets=pipe.observer.resets,
                frames_out_dropped=self.counters.frames_out_dropped,
                bus_errors=self.counters.bus_errors)
            self._send(status, t)
            if enc.status2_id is not None:
                self._send_status2(t)

    def _save_learned_in_background(self) -> None:
        """The learned values of this tick, written (temporary file, fsync, rename) by a thread:
        an fsync on a gateway's flash can take longer than a tick. If the last write is still
        going, this interval's is skipped; the stop writes the last values anyway."""
        if self._state_writer is not None and self._state_writer.is_alive():
            return
        learned = self.pipeline.learned()
        if learned is None:
            return
        self._state_writer = threading.Thread(
            target=learned_state.save_learned, name="learned-state", daemon=True,
            args=(self._state_path, self._vehicle_hash, learned))
        self._state_writer.start()

    def _wait_for_deadline(self, keeper: RateKeeper) -> None:
        fd = self._fd
        # Frames are taken as they arrive until shortly before the deadline, then the loop
        # only sleeps: handling a frame that lands just before it (or, on the virtual bus,
        # dropping one in python-can's software filter) would otherwise make the tick late;
        # the tick's drain takes what came in meanwhile. Halved the p99 lateness at 1 kHz.
        guard = self._final_sleep_s
        while not self._stop.is_set():
            rem = keeper.remaining_s()
            if rem <= guard:
                if rem > 0.0:
                    time.sleep(rem)
                return
            if fd is not None:
                try:
                    ready, _, _ = select.select((fd,), (), (), rem - guard)
                except (OSError, ValueError):
                    time.sleep(rem)
                    return
                if ready:
                    self._drain()
            else:
                msg = self._recv(rem - guard)
                if msg is not None:
                    self._handle(msg, self._clock() * 1e-9)
                    self._drain()

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            return self.bus.recv(timeout)
        except (can.CanError, OSError) as exc:
            # The interface is down (ENETDOWN) or gone: keep ticking, inputs will go stale
            # and the outputs invalid; the raw socket works again once the link is back up.
            self.counters.receive_errors += 1
            if self.counters.receive_errors == 1 or self.counters.receive_errors % 1000 == 0:
                log.warning("CAN receive failed (%s); outputs go invalid until it recovers "
                            "(%d failures so far)", exc, self.counters.receive_errors)
            if timeout > 0:
                time.sleep(min(timeout, self.period_s))
            return None

    def _drain(self) -> None:
        recv = self._recv
        handle = self._handle
        clock = self._clock
        while True:
            msg = recv(0.0)
            if msg is None:
                return
            # Each frame is stamped when it is read: a drain of a long backlog on a slow
            # machine can outlast an input's timeout, and one stamp for all of it taken at its
            # start made the last frames look stale on arrival (seen inside user-mode Linux).
            handle(msg, clock() * 1e-9)

    def _handle(self, msg: can.Message, t: float) -> None:
        accepted = self._accepted
        if accepted is not None and not msg.is_error_frame:
            cid = msg.arbitration_id
            ok = accepted.get(cid)
            if ok is None:  # a bus carries a few hundred identifiers: decide each once
                ok = accepted[cid] = passes_filters(self._filters, cid)
            if not ok:
                return
        if msg.is_error_frame:
            self._on_error_frame(msg)
        elif (msg.arbitration_id >> 16) & 0xFB == 0xEA:  # PF 0xEA Request, 0xEE Address Claimed
            self._on_network_frame(msg, t)
        # the kernel's receive stamp for the rate watch (0.0: the interface gives none)
        self.pipeline.feed(t, msg.arbitration_id, msg.data, msg.is_error_frame,
                           msg.is_extended_id, msg.is_remote_frame,
                           msg.timestamp if msg.timestamp > 0.0 else None)

    def _on_error_frame(self, msg: can.Message) -> None:
        cls = msg.arbitration_id
        if cls & (CAN_ERR_CRTL | CAN_ERR_BUSOFF):
            self.counters.bus_errors += 1
        if cls & CAN_ERR_BUSOFF:
            self.counters.bus_offs += 1
            log.error("CAN controller bus-off (error class 0x%X); waiting for the interface "
                      "to restart", cls)
        elif cls & CAN_ERR_RESTARTED:
            log.warning("CAN controller restarted after bus-off")
        elif cls & CAN_ERR_CRTL:
            log.warning("CAN controller problem (error class 0x%X, data %s)", cls,
                        bytes(msg.data).hex())

    def _send(self, msg: can.Message, t: float) -> None:
        msg.timestamp = t
        try:
            self.bus.send(msg, timeout=0.0)
            self.counters.frames_out += 1
        except (can.CanError, OSError) as exc:
            self._dropped(exc)

    def _dropped(self, exc: Exception) -> None:
        # ENOBUFS (transmit queue full) or the link down: drop this one, never wait
        self.counters.frames_out_dropped += 1
        dropped = self.counters.frames_out_dropped
        if dropped == 1 or dropped % 1000 == 0:
            code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
            log.warning("CAN send failed (%s%s); frame dropped (%d dropped so far)",
                        exc, " ENOBUFS" if code == errno.ENOBUFS else "", dropped)

    # -- J1939-81 address claim ----------------------------------------------------------------

    def _hold_outputs(self, n: int) -> None:
        """A tick whose outputs are not sent: count what it would have sent."""
        held = (n % self._est1_every == 0) + (n % self._est2_every == 0) * (
            1 + (self._msg_est3 is not None))
        self.counters.ticks_held += 1
        if n % self._status_every == 0:
            held += 1 + (self.encoder.status2_id is not None)
        self.counters.frames_held += held

    def _on_network_frame(self, msg: can.Message, t: float) -> None:
        if not msg.is_extended_id or (msg.arbitration_id >> 16) & 0xFF not in (0xEA, 0xEE):
            return
        claimer = self.claimer
        address = claimer.address
        self._send_network(claimer.feed(t, msg.arbitration_id, bytes(msg.data)))
        for event in claimer.events:
            self._log_claim_event(event)
        claimer.events.clear()
        if claimer.address != address:
            self._readdress(claimer.address)

    def _log_claim_event(self, e: ClaimEvent) -> None:
        if e.kind == "moved":
            log.error("NAME %016X claimed our address 0x%02X with a higher priority: stopped "
                      "sending from it, claiming 0x%02X", e.other_name, e.address, e.new_address)
        else:
            log.error("NAME %016X claimed our address 0x%02X with a higher priority and no "
                      "fallback address is free: sent Cannot Claim, no more outputs",
                      e.other_name, e.address)

    def _readdress(self, sa: int) -> None:
        """Our outputs move to the address we claim now (a fallback after losing ours)."""
        self.encoder = OutputEncoder(self._db, sa)
        self._msg_est1.arbitration_id = self.encoder.est1_id
        self._msg_est2.arbitration_id = self.encoder.est2_id
        self._msg_status.arbitration_id = self.encoder.status_id
        self._msg_status2.arbitration_id = self.encoder.status2_id or 0

    def _send_network(self, frames: list[tuple[int, bytes]]) -> None:
        for can_id, data in frames:
            msg = can.Message(arbitration_id=can_id, is_extended_id=True, data=data)
            try:
                self.bus.send(msg, timeout=0.0)
                self.counters.network_frames_out += 1
            except (can.CanError, OSError) as exc:
                self._dropped(exc)

    def _send_status2(self, t: float) -> None:
        claimer = self.claimer
        state = claimer.state
        msg = self._msg_status2
        msg.data = self.encoder.encode_status2(
            self.pipeline.decoder.counters,
            our_address=0xFE if state is ClaimState.CANNOT_CLAIM else claimer.address,
            claim_state=int(state), address_losses=claimer.counters.lost,
            claims_defended=claimer.counters.defended,
            contested_inputs=self.pipeline.sampler.contested_inputs)
        self._send(msg, t)

    def _log_invalid_inputs(self, t: float, invalid: int) -> None:
        """Each change of the set of required inputs that are not fresh (at most one a second
        while they keep changing): which ones, and how old, so that the journal says why an
        output went invalid."""
        if invalid and t - self._invalid_log_t < INVALID_LOG_INTERVAL_S:
            return
        if invalid:
            log.info("outputs invalid: required inputs not fresh: %s",
                     self.pipeline.sampler.describe_invalid(t, invalid))
        else:
            log.info("required inputs fresh again")
        self._invalid_logged = invalid
        self._invalid_log_t = t

    def _log_overruns(self, now_ns: int) -> None:
        """Rate-limited: a loop that keeps overrunning must not also flood the journal."""
        k = self.keeper
        if k is not None and now_ns - self._last_overrun_log_ns >= self._overrun_log_ns:
            log.warning("loop overran its deadline %d times so far (%d ticks skipped)",
                        k.overruns, k.skipped_ticks)
            self._last_overrun_log_ns = now_ns
            self._overruns_logged = k.overruns

    def _maybe_ping_watchdog(self) -> None:
        """Ping only if the loop kept (most of) its deadlines since the last ping: a loop that
        is starved or hung must let systemd restart the service."""
        k = self.keeper
        if k is None:
            return
        new_overruns = k.overruns - self._overruns_at_ping
        self._overruns_at_ping = k.overruns
        if new_overruns * 2 <= self._watchdog_every and self.notifier.watchdog():
            self.counters.watchdog_pings += 1

    def log_counters(self) -> None:
        drops = kernel_rx_drops(self.bus)
        if drops is not None:
            self.counters.kernel_dropped = drops
        p = self.pipeline
        c = p.decoder.counters
        k = self.keeper
        log.info(
            "counters: ticks=%d frames_in=%d rejected=%d (bad_dlc=%d not_available=%d "
            "out_of_range=%d wrong_source=%d error_frames=%d) frames_out=%d dropped=%d "
            "overruns=%d skipped=%d resets=%d outliers=%d inconsistent=%d stale=0x%02X "
            "bus_errors=%d recv_errors=%d kernel_dropped=%d watchdog_pings=%d bam_completed=%d "
            "bam_aborted=%d bam_timeouts=%d "
            "bam_out_of_order=%d name_conflicts=%d rate_conflicts=%d contested=0x%02X "
            "claim_state=%d our_address=0x%02X claims_lost=%d claims_defended=%d held=%d",
            self.counters.ticks, c.frames_in, c.frames_rejected, c.bad_dlc, c.not_available,
            c.out_of_range, c.wrong_source, c.error_frames, self.counters.frames_out,
            self.counters.frames_out_dropped, k.overruns if k else 0,
            k.skipped_ticks if k else 0, p.observer.resets, p.observer.outliers,
            p.observer.inconsistent,
            p.sampler.stale_inputs,
            self.counters.bus_errors, self.counters.receive_errors,
            self.counters.kernel_dropped, self.counters.watchdog_pings,
            c.bam_completed, c.bam_aborted, c.bam_timeouts, c.bam_out_of_order,
            c.name_conflicts, c.rate_conflicts, p.sampler.contested_inputs,
            int(self.claimer.state), self.claimer.address, self.claimer.counters.lost,
            self.claimer.counters.defended, self.counters.frames_held)


def kernel_rx_drops(bus: can.BusABC) -> int | None:
    """Frames the kernel dropped for this bus's socket (its receive queue was full); None where
    the bus has no kernel socket (virtual bus) or the kernel does not say."""
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket):
        return None
    size = 4 * (SK_MEMINFO_DROPS + 1)
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, size)
    except OSError:
        return None
    if len(raw) < size:
        return None
    return struct.unpack_from("=I", raw, 4 * SK_MEMINFO_DROPS)[0]


def _kernel_filtered(bus: can.BusABC) -> bool:
    """Does this bus apply ``can_filters`` in the kernel (SocketCAN) rather than in recv()?"""
    try:
        from can.interfaces.socketcan import SocketcanBus
    except ImportError:  # pragma: no cover - python-can always ships it
        return False
    return isinstance(bus, SocketcanBus)


def open_bus(interface: str, channel: str, *, filters: list[dict] | None = None,
             receive_own_messages: bool = False, bitrate: int | None = None,
             receive_error_frames: bool = True) -> can.BusABC:
    """A python-can bus with kernel filters (SocketCAN applies ``can_filters`` in the kernel);
    error frames are asked for on SocketCAN (unless ``receive_error_frames`` is off) so bus-off
    and controller problems are seen.

    A SocketCAN interface that is not there or not up raises ``BusUnavailable`` (exit 75: it
    may heal, systemd retries); anything else that stops the bus opening is a ``ConfigError``.
    """
    kwargs: dict = {"interface": interface, "channel": channel,
                    "receive_own_messages": receive_own_messages}
    if filters is not None:
        kwargs["can_filters"] = filters
    if interface == "socketcan":
        # bitrate belongs to the interface (systemd-networkd), not to the socket
        kwargs["ignore_rx_error_frames"] = not receive_error_frames
        _require_af_can(interface, channel)
        problem = socketcan_link_problem(channel)
        if problem:
            raise BusUnavailable(f"CAN interface {channel!r} {problem}")
    elif bitrate and interface not in ("virtual",):
        kwargs["bitrate"] = bitrate
    try:
        bus = can.Bus(**kwargs)
    except OSError as exc:
        if exc.errno in _LINK_NOT_READY:
            raise BusUnavailable(f"CAN interface {channel!r} is not up: {exc}") from exc
        hint = _NO_CAN_HINT if exc.errno == errno.EAFNOSUPPORT else ""
        raise ConfigError(f"cannot open CAN interface {interface!r} channel {channel!r}: "
                          f"{exc}{hint}") from exc
    except (can.CanError, ValueError, ImportError) as exc:
        raise ConfigError(f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}"
                          ) from exc
    return bus


#: errno values of a link that exists later or comes up later: retried, not a config error.
_LINK_NOT_READY = frozenset({errno.ENODEV, errno.ENETDOWN, errno.ENXIO})
_NO_CAN_HINT = ("; this kernel has no SocketCAN: run under scripts/uml-run (user-mode Linux "
                "with vcan), or use --interface virtual (one process only, see `driveline-rt "
                "demo`)")
_IFF_UP = 0x1


def _require_af_can(interface: str, channel: str) -> None:
    """Before the link state: a kernel without SocketCAN has no CAN interface to wait for."""
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        if exc.errno != errno.EAFNOSUPPORT:
            return  # python-can will meet it again and say what it is
        raise ConfigError(f"cannot open CAN interface {interface!r} channel {channel!r}: "
                          f"{exc}{_NO_CAN_HINT}") from exc


def socketcan_link_problem(channel: str, sys_class_net: Path = Path("/sys/class/net")) -> str:
    """Why ``channel`` cannot carry frames yet ('is not there', 'is down'), or ''.

    A raw CAN socket binds to an interface that is down without complaint and then never sees a
    frame, so the link state is read from sysfs first. Without sysfs nothing is claimed.
    """
    if not sys_class_net.is_dir():
        return ""
    link = sys_class_net / channel
    if not link.exists():
        return "is not there (yet): no such network interface"
    try:
        flags = int((link / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return ""
    return "" if flags & _IFF_UP else f"is down (not up yet): `ip link set {channel} up`"


def apply_realtime(cfg) -> None:
    rt = cfg.realtime
    if rt.cpu_affinity:
        realtime.set_affinity(rt.cpu_affinity)
    if rt.timer_slack_ns:
        realtime.set_timer_slack_ns(rt.timer_slack_ns)
    if rt.sched_fifo_priority:
        realtime.set_fifo_priority(rt.sched_fifo_priority)
    if rt.lock_memory:
        realtime.lock_memory()

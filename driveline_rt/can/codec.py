"""The hot path: J1939 frames in -> sampler, observer outputs -> DRV_EST1/DRV_EST2/DRV_STATUS.

Extractors and packers are precomputed from the cantools definitions once; per frame there is
one dict lookup by identifier (priority masked off), one ``int.from_bytes`` and a shift and a
mask per mapped signal. Nothing here raises on bus data: bad frames are counted and dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from cantools.database.can import Database, Message

from driveline_rt.can.address_claim import PGN_ADDRESS_CLAIMED, claim_filters, name_of
from driveline_rt.can.dbc import SignalLayout
from driveline_rt.can.j1939 import (
    GLOBAL_ADDRESS,
    ID_WITHOUT_PRIORITY_MASK,
    PGN_TP_CM,
    PGN_TP_DT,
    BamReassembler,
    make_can_id,
    pgn_of,
    priority_of,
    shortest_period_s,
)
from driveline_rt.can.mapping import CompiledInput, CompiledMapping
from driveline_rt.can.source_guard import EARLY_HOLD_PERIODS, TWO_SENDERS, RateWatch, SourceGuard
from driveline_rt.errors import ConfigError
from driveline_rt.onboard.sampler import Sampler
from driveline_rt.signals import Mode, ObserverOutputs


@dataclass(slots=True)
class DecoderCounters:
    """What the decoder saw; plain ints that grow forever (DRV_STATUS sends them modulo width).

    ``frames_rejected`` counts frames: bad DLC, error and remote frames, mapped PGNs from a
    source that is not pinned, and frames in which a *required* input was not available or out
    of range. ``not_available`` and ``out_of_range`` count input samples (an optional input
    reporting 'not available', e.g. an AMT's converter lockup, counts there only). The BAM
    counters are transfers: completed, aborted (for any reason), and of those the ones that
    timed out (J1939-21 T1) or had a packet out of sequence. ``name_conflicts`` and
    ``rate_conflicts`` are episodes in which a pinned source address was contested
    (``source_guard``): claimed by another NAME, or sending too fast for one node.
    """

    frames_in: int = 0
    frames_rejected: int = 0
    bad_dlc: int = 0
    not_available: int = 0
    out_of_range: int = 0
    wrong_source: int = 0
    error_frames: int = 0
    remote: int = 0
    bam_completed: int = 0
    bam_aborted: int = 0
    bam_timeouts: int = 0
    bam_out_of_order: int = 0
    name_conflicts: int = 0
    rate_conflicts: int = 0

    def reset(self) -> None:
        for f in fields(self):
            setattr(self, f.name, 0)


# Combination codes, resolved once so the hot path compares small ints.
_SINGLE, _SUM, _MEAN, _FIRST_PLUS_MEAN_REST = range(4)
_COMBINE = {"single": _SINGLE, "sum": _SUM, "mean": _MEAN,
            "first_plus_mean_rest": _FIRST_PLUS_MEAN_REST}
_OK, _NA, _OOR = range(3)
_NONE = math.nan  # placeholder value of an unusable signal, never published
_CLAIM_PF_PS = PGN_ADDRESS_CLAIMED | GLOBAL_ADDRESS  # Address Claimed, as PF and PS of an id


def _signal_spec(layout: SignalLayout, factor: float, indicators: dict[int, float]) -> tuple:
    lo = -math.inf if layout.minimum is None else layout.minimum
    hi = math.inf if layout.maximum is None else layout.maximum
    sign_bit = 1 << (layout.length - 1) if layout.is_signed else 0
    return (layout.shift, layout.mask, sign_bit, layout.available_max_raw, layout.scale,
            layout.offset, lo, hi, factor, indicators or None, layout.big_endian)


@dataclass(slots=True)
class _Plan:
    """Everything needed to decode one (PGN, SA): the mapped inputs and their signals."""

    message: Message
    min_len: int
    big_endian: bool
    inputs: list  # [(index, combine, required, (signal spec, ...)), ...]
    rate: RateWatch | None = None  # two senders on the pinned address (not for BAM transfers)


class InputDecoder:
    """Decodes the mapped J1939 inputs of each received frame into a Sampler.

    ``feed`` never raises on bus data. Standard (11-bit) frames are not J1939 and are ignored
    without counting them as rejected. Address Claimed frames for the pinned addresses and the
    rate of each mapped message go to a ``SourceGuard``; ``tick`` marks the inputs of a
    contested address as not fresh in the sampler and expires overdue BAM transfers.
    """

    def __init__(
        self,
        db: Database,
        mapping: CompiledMapping,
        wheel_radius_m: float | None = None,
        sampler: Sampler | None = None,
    ) -> None:
        self.db = db
        self.mapping = mapping
        self.counters = DecoderCounters()
        self.sampler = sampler if sampler is not None else Sampler.from_mapping(mapping)
        radius = wheel_radius_m if wheel_radius_m is not None else mapping.wheel_radius_m
        self._plans: dict[int, _Plan] = {}
        self._bam_plans: dict[tuple[int, int], _Plan] = {}
        self._tp_keys: set[int] = set()
        mapped_pgns: set[int] = set()
        for inp in mapping.inputs:
            if inp.message is None:
                continue
            plan = self._plan_for(inp)
            plan.inputs.append(self._input_spec(inp, radius))
            plan.min_len = max(plan.min_len, *(lay.min_bytes for lay in inp.layouts))
            plan.big_endian = plan.big_endian or any(lay.big_endian for lay in inp.layouts)
            if not inp.via_bam:
                mapped_pgns.add(inp.pgn)
        self._mapped_pgns = frozenset(mapped_pgns)
        self._bam = BamReassembler(
            pgns={pgn for pgn, _ in self._bam_plans},
            sources={sa for _, sa in self._bam_plans},
        )
        by_sa: dict[int, list[int]] = {}
        for inp in mapping.inputs:
            if inp.message is not None:
                by_sa.setdefault(inp.source_address, []).append(inp.index)
        self._indices_by_sa = by_sa
        self.guard = SourceGuard(by_sa)
        for plan in self._plans.values():
            period = shortest_period_s(pgn_of(plan.message.frame_id), plan.message.cycle_time)
            if period is not None:
                plan.rate = RateWatch(period)
        self._contested: frozenset[int] = frozenset()

    def _plan_for(self, inp: CompiledInput) -> _Plan:
        assert inp.message is not None
        if inp.via_bam:
            key = (inp.pgn, inp.source_address)
            plan = self._bam_plans.get(key)
            if plan is None:
                plan = self._bam_plans[key] = _Plan(inp.message, 0, False, [])
                # TP.CM / TP.DT to the global address from that source.
                for tp in (PGN_TP_CM, PGN_TP_DT):
                    self._tp_keys.add(((tp | 0xFF) << 8) | inp.source_address)
            return plan
        key = (inp.pgn << 8) | inp.source_address
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = _Plan(inp.message, 0, False, [])
        return plan

    @staticmethod
    def _input_spec(inp: CompiledInput, radius: float | None) -> tuple:
        specs = []
        for i, (layout, factor) in enumerate(zip(inp.layouts, inp.si_factors, strict=True)):
            if inp.per_wheel_radius:
                if radius is None or not radius > 0.0:
                    raise ValueError(f"inputs.{inp.name}: needs a positive wheel radius")
                factor = factor / radius
            specs.append(_signal_spec(layout, factor, inp.raw_indicators if i == 0 else {}))
        return (inp.index, _COMBINE[inp.combine], inp.required, tuple(specs))

    def can_filters(self) -> list[dict]:
        """Kernel receive filters for the mapped inputs (python-can ``set_filters``), and for
        J1939 network management: Address Claimed (who holds the pinned addresses; the service
        defends its own) and Requests (the service answers a Request for its claim)."""
        return self.mapping.can_filters() + claim_filters()

    def reads(self, can_id: int) -> bool:
        """Does ``feed`` do more with a 29-bit data frame of ``can_id`` than count it in
        ``frames_in``? (Offline replay skips the others without building them.)"""
        key = can_id & ID_WITHOUT_PRIORITY_MASK
        return (key in self._plans or key in self._tp_keys or pgn_of(can_id) in self._mapped_pgns
                or key >> 8 == _CLAIM_PF_PS)

    # --- hot path ---------------------------------------------------------------------------
    def feed(
        self,
        t_s: float,
        can_id: int,
        data: bytes,
        is_error_frame: bool = False,
        is_extended: bool = True,
        is_remote: bool = False,
        t_bus_s: float | None = None,
    ) -> None:
        """``t_s``: when the frame was read (inputs age from it); ``t_bus_s``: when it was on
        the bus (the kernel's receive stamp, in any time base), which the rate watch judges:
        a reader that stalls and reads a backlog at once does not bunch those stamps up."""
        c = self.counters
        c.frames_in += 1
        if is_error_frame:
            c.error_frames += 1
            c.frames_rejected += 1
            return
        if is_remote:
            c.remote += 1  # J1939 never uses remote frames
            c.frames_rejected += 1
            return
        if not is_extended:
            return
        key = can_id & ID_WITHOUT_PRIORITY_MASK
        plan = self._plans.get(key)
        if plan is None:
            if key in self._tp_keys:
                self._feed_tp(t_s, can_id, data)
            elif key >> 8 == _CLAIM_PF_PS:
                name = name_of(data)
                if name is not None:
                    self.guard.on_claim(t_s, key & 0xFF, name)
            elif self._mapped_pgns and pgn_of(can_id) in self._mapped_pgns:
                c.wrong_source += 1
                c.frames_rejected += 1
            return
        n = len(data)
        if n < plan.min_len or n > 8:
            c.bad_dlc += 1
            c.frames_rejected += 1
            return
        rate = plan.rate
        if rate is not None:
            verdict = rate.verdict(t_s if t_bus_s is None else t_bus_s, data)
            if verdict:
                self._on_rate_verdict(t_s, key & 0xFF, plan, verdict)
        self._decode(plan, t_s, data)

    def _on_rate_verdict(self, t_s: float, sa: int, plan: _Plan, verdict: int) -> None:
        if verdict == TWO_SENDERS:
            self.guard.on_second_sender(t_s, sa, plan.message.name)
        else:
            self.guard.on_early(t_s, sa, EARLY_HOLD_PERIODS * plan.rate.period_s)

    def feed_decoded(self, t_s: float, can_id: int, data: bytes, op: tuple) -> None:
        """``feed`` of a frame of a mapped message whose signals ``can.bulk_decode`` decoded
        beforehand (``op``, with the rate watch's verdict): the same counters, guard and
        sampler calls, in the same order, without decoding again (offline replay)."""
        self.counters.frames_in += 1
        plan, indices, values, extra = op
        sampler = self.sampler
        for index, value in zip(indices, values, strict=True):
            if value != value:  # NaN: the input was not usable
                sampler.mark_unavailable(index, t_s)
            else:
                sampler.update(index, t_s, value)
        if extra is not None:
            n_oor, n_na, rejected, verdict = extra
            if verdict:
                self._on_rate_verdict(t_s, can_id & 0xFF, plan, verdict)
            c = self.counters
            c.out_of_range += n_oor
            c.not_available += n_na
            if rejected:
                c.frames_rejected += 1

    def tick(self, t_s: float) -> None:
        """Once per tick, before the sampler: expire overdue BAM transfers and mark the inputs
        of contested source addresses as not fresh (the decoder never reads a clock)."""
        bam = self._bam
        if bam.in_progress:
            bam.expire(t_s)
            self._bam_counters()
        guard = self.guard
        if t_s < guard.latest_until or self._contested:
            contested = guard.contested(t_s)
            if contested != self._contested:
                self._contested = contested
                self.sampler.set_contested(
                    [i for sa in contested for i in self._indices_by_sa.get(sa, ())])
            gc = guard.counters
            self.counters.name_conflicts = gc.name_conflicts
            self.counters.rate_conflicts = gc.rate_conflicts

    @property
    def contested_sources(self) -> frozenset[int]:
        """The pinned source addresses whose inputs are not used now."""
        return self._contested

    def _bam_counters(self) -> None:
        bam = self._bam
        c = self.counters
        c.bam_completed = bam.completed
        c.bam_aborted = bam.aborted
        c.bam_timeouts = bam.timeouts
        c.bam_out_of_order = bam.out_of_order

    def _feed_tp(self, t_s: float, can_id: int, data: bytes) -> None:
        bam = self._bam
        try:
            done = bam.feed(t_s, can_id, data)
        except Exception:  # defensive: a reassembler bug must not take the service down
            done = None
        self._bam_counters()
        c = self.counters
        if done is None:
            return
        pgn, sa, payload = done
        plan = self._bam_plans.get((pgn, sa))
        if plan is None:
            return
        if len(payload) < plan.min_len:
            c.bad_dlc += 1
            c.frames_rejected += 1
            return
        self._decode(plan, t_s, payload)

    def _decode(self, plan: _Plan, t_s: float, data: bytes) -> None:
        word = int.from_bytes(data, "little")
        word_be = (
            int.from_bytes(data[: plan.message.length], "big") if plan.big_endian else 0
        )
        c = self.counters
        sampler = self.sampler
        rejected = False
        for index, combine, required, specs in plan.inputs:
            head = _NONE  # value of the first signal (SI), _NONE if unusable
            head_status = _OK
            rest = 0.0
            n_rest = 0
            started = False
            for (shift, mask, sign_bit, na_max, scale, offset, lo, hi, factor, indicators,
                 big_endian) in specs:
                raw = ((word_be if big_endian else word) >> shift) & mask
                status = _OK
                if indicators is not None and raw in indicators:
                    v = indicators[raw]
                elif raw > na_max:
                    v = _NONE
                    status = _NA
                else:
                    if sign_bit and raw & sign_bit:
                        raw -= mask + 1
                    v = raw * scale + offset
                    if lo <= v <= hi:
                        v = v * factor
                    else:
                        v = _NONE
                        status = _OOR
                if not started:
                    started = True
                    head = v
                    head_status = status
                    if status != _OK and combine != _MEAN:
                        break  # single, sum and first_plus_mean_rest need the first signal
                elif status == _OK:
                    rest += v
                    n_rest += 1
            # combine; an unusable refinement of a sum counts as 0, means skip unusable ones
            if combine == _SINGLE or combine == _SUM:
                ok = head_status == _OK
                value = head + rest if ok else 0.0
            elif combine == _MEAN:
                n = n_rest + (head_status == _OK)
                ok = n > 0
                value = ((head if head_status == _OK else 0.0) + rest) / n if ok else 0.0
                if ok:
                    head_status = _OK
            else:  # first plus mean of the rest
                ok = head_status == _OK and n_rest > 0
                value = head + rest / n_rest if ok else 0.0
                if head_status == _OK and not ok:
                    head_status = _NA
            if ok:
                sampler.update(index, t_s, value)
            else:
                if head_status == _OOR:
                    c.out_of_range += 1
                else:
                    c.not_available += 1
                if required:
                    rejected = True
                sampler.mark_unavailable(index, t_s)
        if rejected:
            c.frames_rejected += 1

    # --- for tests and tools ------------------------------------------------------------------
    def physical_values(self, can_id: int, data: bytes) -> dict[str, float]:
        """Raw-to-physical values of a frame's mapped signals, through the same precomputed
        specs as ``feed`` but without J1939 range checks (to compare with cantools)."""
        plan = self._plans.get(can_id & ID_WITHOUT_PRIORITY_MASK)
        if plan is None:
            plan = self._bam_plans.get((pgn_of(can_id), can_id & 0xFF))
        if plan is None:
            return {}
        word = int.from_bytes(data, "little")
        word_be = int.from_bytes(data[: plan.message.length], "big")
        out = {}
        for index, _, _, specs in plan.inputs:
            inp = self.mapping.inputs[index]
            for layout, spec in zip(inp.layouts, specs, strict=True):
                shift, mask, sign_bit, _, scale, offset, _, _, _, _, big_endian = spec
                raw = ((word_be if big_endian else word) >> shift) & mask
                if sign_bit and raw & sign_bit:
                    raw -= mask + 1
                out[layout.name] = raw * scale + offset
        return out



class _Packer:
    """Packs one message's signals into a reused 8-byte buffer, J1939 padding bits set to 1."""

    __slots__ = ("alive", "buffer", "can_id", "fill", "message", "specs")

    def __init__(self, message: Message, can_id: int) -> None:
        if message.length != 8:
            raise ValueError(f"{message.name}: output messages must be 8 bytes")
        self.message = message
        self.can_id = can_id
        self.buffer = bytearray(8)
        self.alive = 0
        used = 0
        self.specs: dict[str, tuple] = {}
        for s in message.signals:
            if s.byte_order != "little_endian" or s.is_signed or s.is_float:
                raise ValueError(f"{message.name}.{s.name}: outputs must be unsigned Intel")
            layout = SignalLayout.of(s, message)
            lo = 0 if s.minimum is None else round((s.minimum - s.offset) / s.scale)
            hi = layout.mask if s.maximum is None else round((s.maximum - s.offset) / s.scale)
            self.specs[s.name] = (layout.shift, layout.mask, s.scale, s.offset,
                                  max(lo, 0), min(hi, layout.mask))
            used |= layout.mask << layout.shift
        self.fill = ((1 << 64) - 1) & ~used

    def raw(self, name: str, value: float) -> int:
        """Saturated raw value; NaN -> the J1939 'not available' raw value (all ones)."""
        _, mask, scale, offset, lo, hi = self.specs[name]
        if value != value:  # NaN
            return mask
        raw = round((value - offset) / scale) if math.isfinite(value) else (
            hi if value > 0 else lo)
        return lo if raw < lo else hi if raw > hi else raw

    def counter(self, name: str, value: int) -> int:
        return value & self.specs[name][1]  # counters roll over modulo their width

    def pack(self, raws: dict[str, int]) -> bytearray:
        word = self.fill
        for name, raw in raws.items():
            word |= raw << self.specs[name][0]
        self.buffer[:] = word.to_bytes(8, "little")
        return self.buffer

    def next_alive(self) -> int:
        alive = self.alive
        self.alive = (alive + 1) & 0xF
        return alive


class OutputEncoder:
    """Encodes the estimates and status into DRV_EST1, DRV_EST2 and DRV_STATUS payloads.

    Each ``encode_*`` returns the same preallocated bytearray every call (copy it if you keep
    it); ``est1_id``/``est2_id``/``status_id`` carry the configured source address. Values
    saturate at the DBC minimum/maximum; NaN, or a torque while not valid, goes out as the
    J1939 'not available' raw value with EstValid = 0.
    """

    def __init__(self, db: Database, source_address: int = 0x2A, *,
                 dbc_path: str = "(the DBC)") -> None:
        packers = []
        for name in ("DRV_EST1", "DRV_EST2", "DRV_STATUS", "DRV_STATUS2"):
            try:
                message = db.get_message_by_name(name)
            except KeyError:  # a user's DBC without our outputs: a config error, not a bug
                if name == "DRV_STATUS2":  # optional: a DBC of an older release lacks it
                    packers.append(None)
                    continue
                raise ConfigError(f"DBC {dbc_path} has no message {name!r}, which the service "
                                  "publishes (add DRV_EST1, DRV_EST2 and DRV_STATUS from "
                                  "dbc/driveline_rt.dbc)") from None
            can_id = make_can_id(priority_of(message.frame_id), pgn_of(message.frame_id),
                                 source_address)
            packers.append(_Packer(message, can_id))
        self._est1, self._est2, self._status, self._status2 = packers
        #: DRV_STATUS2's identifier, None when the DBC has no DRV_STATUS2
        self.status2_id = self._status2.can_id if self._status2 is not None else None
        self.est1_id = self._est1.can_id
        self.est2_id = self._est2.can_id
        # DRV_EST3 (the learned values) is optional: a DBC without it still runs the service
        est3 = next((m for m in db.messages if m.name == "DRV_EST3"), None)
        self._est3 = None if est3 is None else _Packer(est3, make_can_id(
            priority_of(est3.frame_id), pgn_of(est3.frame_id), source_address))
        self.est3_id = None if self._est3 is None else self._est3.can_id
        self._raws3: dict[str, int] = dict.fromkeys(self._est3.specs if self._est3 else (), 0)
        self.status_id = self._status.can_id
        self.source_address = source_address
        self._raws1: dict[str, int] = dict.fromkeys(self._est1.specs, 0)
        self._raws2: dict[str, int] = dict.fromkeys(self._est2.specs, 0)
        self._raws_status: dict[str, int] = dict.fromkeys(self._status.specs, 0)
        self._raws_status2: dict[str, int] = (
            dict.fromkeys(self._status2.specs, 0) if self._status2 is not None else {})

    def encode_est1(self, out: ObserverOutputs, invalid_inputs: int = 0) -> bytearray:
        p = self._est1
        r = self._raws1
        valid = bool(out.valid) and out.mode != Mode.INVALID
        torque = out.shaft_torque_nm
        slope = out.road_slope_rad
        if not valid or not math.isfinite(torque):
            torque = math.nan
            valid = False
        if not valid:
            slope = math.nan
        r["EstShaftTorque"] = p.raw("EstShaftTorque", torque)
        r["EstRoadSlope"] = p.raw("EstRoadSlope", slope)
        mode = int(out.mode)
        r["EstMode"] = mode if 0 <= mode <= 3 else int(Mode.INVALID)
        r["EstValid"] = 1 if valid else 0
        r["AliveCounter"] = p.next_alive()
        r["EstGear"] = p.raw("EstGear", float(out.gear))
        r["InvalidInputs"] = invalid_inputs & 0xFF
        return p.pack(r)

    def encode_est2(self, out: ObserverOutputs) -> bytearray:
        p = self._est2
        r = self._raws2
        r["EstEngineSpeed"] = p.raw("EstEngineSpeed", out.engine_speed_rad_s)
        r["EstWheelSpeed"] = p.raw("EstWheelSpeed", out.wheel_speed_rad_s)
        r["EstBacklashPos"] = p.raw("EstBacklashPos", out.backlash_pos_rad)
        r["AliveCounter"] = p.next_alive()
        return p.pack(r)

    def encode_est3(self, out: ObserverOutputs) -> bytearray | None:
        """The learned backlash half-size, speed-ratio error and EEC1 torque offset and scale;
        None without DRV_EST3."""
        p = self._est3
        if p is None:
            return None
        r = self._raws3
        r["EstBacklashHalf"] = p.raw("EstBacklashHalf", out.backlash_half_rad_est)
        r["EstRatioError"] = p.raw("EstRatioError", out.ratio_error_est)
        r["EstTorqueOffset"] = p.raw("EstTorqueOffset", out.torque_offset_nm_est)
        if "EstTorqueScale" in p.specs:  # a DRV_EST3 of before the scale was learned
            r["EstTorqueScale"] = p.raw("EstTorqueScale", out.torque_scale_est)
        r["AliveCounter"] = p.next_alive()
        return p.pack(r)

    def encode_status(
        self,
        counters: DecoderCounters,
        *,
        stale_inputs: int = 0,
        overruns: int = 0,
        observer_resets: int = 0,
        frames_out_dropped: int = 0,
        bus_errors: int = 0,
    ) -> bytearray:
        p = self._status
        r = self._raws_status
        r["FramesIn"] = p.counter("FramesIn", counters.frames_in)
        r["FramesRejected"] = p.counter("FramesRejected", counters.frames_rejected)
        r["StaleInputs"] = stale_inputs & 0xFF
        r["Overruns"] = p.counter("Overruns", overruns)
        r["ObserverResets"] = p.counter("ObserverResets", observer_resets)
        r["FramesOutDropped"] = p.counter("FramesOutDropped", frames_out_dropped)
        r["BusErrors"] = p.counter("BusErrors", bus_errors)
        r["AliveCounter"] = p.next_alive()
        return p.pack(r)

    def encode_status2(self, counters: DecoderCounters, *, our_address: int, claim_state: int,
                       address_losses: int, claims_defended: int,
                       contested_inputs: int) -> bytearray:
        """DRV_STATUS2: our address claim, contested input addresses, BAM transfers."""
        p = self._status2
        if p is None:
            raise ValueError("the DBC has no DRV_STATUS2")
        r = self._raws_status2
        r["OurAddress"] = our_address & 0xFF
        r["ClaimState"] = claim_state & 0x3
        r["AddressLosses"] = p.counter("AddressLosses", address_losses)
        r["ClaimsDefended"] = p.counter("ClaimsDefended", claims_defended)
        r["ContestedInputs"] = contested_inputs & 0xFF
        r["SourceConflicts"] = p.counter("SourceConflicts",
                                         counters.name_conflicts + counters.rate_conflicts)
        r["BamTimeouts"] = p.counter("BamTimeouts", counters.bam_timeouts)
        r["BamOutOfOrder"] = p.counter("BamOutOfOrder", counters.bam_out_of_order)
        r["BamAborted"] = p.counter("BamAborted", counters.bam_aborted)
        r["AliveCounter"] = p.next_alive()
        return p.pack(r)

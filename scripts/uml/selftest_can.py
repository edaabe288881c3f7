"""SocketCAN checks for `scripts/uml-run --self-test` (run inside the guest).

Prints PASS/FAIL lines; exit status = number of failures (0 = all passed).
Not part of the driveline_rt package.
"""

from __future__ import annotations

import socket
import struct
import sys
import time
import traceback

import can

FAILS = 0


def check(name):
    def deco(fn):
        global FAILS
        try:
            detail = fn()
            print(f"PASS {name}" + (f" ({detail})" if detail else ""), flush=True)
        except Exception as exc:
            FAILS += 1
            print(f"FAIL {name}: {exc!r}", flush=True)
            traceback.print_exc(file=sys.stdout)
        return fn

    return deco


@check("python-can socketcan bus on vcan0, send + receive_own_messages")
def _own():
    with can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=True) as bus:
        msg = can.Message(arbitration_id=0x18FEF100, is_extended_id=True, data=b"\x01\x02\x03\x04")
        bus.send(msg)
        rx = bus.recv(2.0)
        assert rx is not None, "no frame received"
        assert rx.arbitration_id == msg.arbitration_id and rx.data == msg.data, rx
        return f"got {rx.arbitration_id:#x} {rx.data.hex()}"


@check("two python-can buses on vcan0 (tx on one, filtered rx on the other)")
def _two():
    with (
        can.Bus(interface="socketcan", channel="vcan0") as tx,
        can.Bus(
            interface="socketcan",
            channel="vcan0",
            can_filters=[{"can_id": 0x0CF00400, "can_mask": 0x1FFFFFFF, "extended": True}],
        ) as rx,
    ):
        tx.send(
            can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\xff")
        )  # filtered out
        for i in range(20):
            tx.send(
                can.Message(arbitration_id=0x0CF00400, is_extended_id=True, data=bytes([i] * 8))
            )
        got = [rx.recv(2.0) for _ in range(20)]
        assert all(m is not None for m in got), "frames missing"
        assert [m.data[0] for m in got] == list(range(20)), "order/content wrong"
        assert rx.recv(0.1) is None, "filter let an extra frame through"
        return "20 frames in order, filter applied"


@check("BCM send_periodic (10 ms) task on vcan0, modify_data, stop")
def _bcm():
    with (
        can.Bus(interface="socketcan", channel="vcan0") as tx,
        can.Bus(interface="socketcan", channel="vcan0") as rx,
    ):
        msg = can.Message(arbitration_id=0x18FEF200, is_extended_id=True, data=bytes(8))
        task = tx.send_periodic(msg, 0.010)
        assert type(task).__name__.startswith("CyclicSendTask"), type(task)
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < 0.5:
            m = rx.recv(0.5)
            if m is not None and m.arbitration_id == msg.arbitration_id:
                n += 1
        task.modify_data(
            can.Message(arbitration_id=0x18FEF200, is_extended_id=True, data=b"\xaa" * 8)
        )
        seen_new = False
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0 and not seen_new:
            m = rx.recv(0.5)
            seen_new = m is not None and m.data == b"\xaa" * 8
        task.stop()
        time.sleep(0.05)
        while rx.recv(0.05) is not None:  # drain
            pass
        leftover = rx.recv(0.2)
        assert n >= 10, f"only {n} periodic frames in 0.5 s"
        assert seen_new, "modify_data not applied"
        assert leftover is None, "frames still sent after stop()"
        return f"{type(task).__name__}, {n} frames in 0.5 s"


@check("raw AF_CAN socket on vcan1 (stdlib socket module)")
def _raw():
    fmt = "=IB3x8s"
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    r = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    try:
        s.bind(("vcan1",))
        r.bind(("vcan1",))
        r.settimeout(2.0)
        s.send(struct.pack(fmt, 0x7FF, 2, b"\x12\x34" + bytes(6)))
        can_id, dlc, data = struct.unpack(fmt, r.recv(16))
        assert (can_id, dlc, data[:2]) == (0x7FF, 2, b"\x12\x34")
    finally:
        s.close()
        r.close()


@check("kernel J1939 socket (CAN_J1939) binds on vcan0")
def _j1939():
    if not hasattr(socket, "CAN_J1939"):
        return "skipped: python has no socket.CAN_J1939"
    s = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_J1939)
    try:
        s.bind(("vcan0", socket.J1939_NO_NAME, socket.J1939_NO_PGN, 0x20))
    finally:
        s.close()


@check("throughput: 1000 python-can sends (informational, no timing assertion)")
def _tput():
    with can.Bus(interface="socketcan", channel="vcan1") as bus:
        msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8))
        t0 = time.perf_counter()
        for _ in range(1000):
            bus.send(msg)
        dt = time.perf_counter() - t0
        return f"{dt * 1000:.0f} ms, {dt:.3f} ms/send"


sys.exit(min(FAILS, 100))

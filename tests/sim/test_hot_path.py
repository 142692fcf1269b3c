"""The simulator's work per packet, counted rather than timed (timing is the bench's).

A simulator's CPU per packet limits how many buses one machine serves at the wire's pace
(`spatialkey bench --only buses`). Python function calls are what that CPU is made of
here, and their number is deterministic, so it can be held to a budget on a busy machine:
a live loop's tick, a goal SYNC_WRITE and a feedback SYNC_READ of five servos, in no more
calls than the budget (about 380 today; it took 670 when each servo looked every register
up by name and re-derived each write's layout per packet).
"""

from __future__ import annotations

import struct
import sys

from sim.protocols import dynamixel2 as dx
from sim.server import BusServer

IDS = range(1, 6)
CALL_BUDGET = 450


def _tick(server: BusServer, k: int, t_s: float) -> None:
    goals = b"".join(bytes([i]) + struct.pack("<i", 2048 + 100 * (k % 2)) for i in IDS)
    server.receive(dx.encode(0xFE, dx.SYNC_WRITE, struct.pack("<HH", 116, 4) + goals), t_s)
    server.receive(dx.encode(0xFE, dx.SYNC_READ, struct.pack("<HH", 132, 4) + bytes(IDS)),
                   t_s + 0.001)


def test_a_live_loop_tick_costs_the_simulator_few_calls():
    server = BusServer("dynamixel2", {i: "XL430-W250" for i in IDS}, 1_000_000,
                       clock=lambda: 0.0)
    torque_on = b"".join(bytes([i, 1]) for i in IDS)
    server.receive(dx.encode(0xFE, dx.SYNC_WRITE, struct.pack("<HH", 64, 1) + torque_on), 1.0)
    for k in range(3):  # warm: the per-range caches are filled by the first packets
        _tick(server, k, 1.0 + 0.01 * k)
    server.outbox.clear()
    calls = 0

    def count(frame, event, arg):
        nonlocal calls
        calls += event == "call"

    sys.setprofile(count)
    try:
        _tick(server, 3, 2.0)
    finally:
        sys.setprofile(None)
    # The tick was served: five replies, each with the horn's present position.
    assert len(server.outbox) == 5
    assert calls <= CALL_BUDGET, f"{calls} Python calls for one tick (budget {CALL_BUDGET})"

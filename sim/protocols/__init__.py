"""The simulator's registry of wire protocols: one unit (a module) per protocol, each holding
its codec (the servo side of the wire) and its servo firmware (a `sim.servo.Servo` subclass)
as a `sim.wire.ProtocolUnit` named `PROTOCOL`. The bus server and `make_servo` ask
`PROTOCOLS`; no other module of `sim` keeps a dict keyed by protocol name.

Adding a protocol: a module defining `PROTOCOL`, listed below.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from sim.protocols import dynamixel1, dynamixel2, feetech_scs, feetech_sts
from sim.servo import Servo
from sim.tables import Model
from sim.wire import ProtocolUnit

PROTOCOLS: Mapping[str, ProtocolUnit] = MappingProxyType({
    unit.PROTOCOL.name: unit.PROTOCOL
    for unit in (dynamixel2, feetech_sts, dynamixel1, feetech_scs)})


def make_servo(model: Model, servo_id: int, now_s: float = 0.0,
               baudrate: int | None = None) -> Servo:
    """A servo of `model`, running its protocol's firmware."""
    return PROTOCOLS[model.protocol].servo(model, servo_id, now_s, baudrate)


__all__ = ["PROTOCOLS", "ProtocolUnit", "make_servo"]

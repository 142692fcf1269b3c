"""Feetech SMS/STS protocol, servo side.

Packet: ``FF FF | ID | LEN | INST | params | CHK``, where LEN counts INST,
params and CHK and CHK is the inverted low byte of the sum of ID..params.
A status packet carries the servo's error bits (the Status register:
voltage, angle sensor, overheat, over-current, overload) in place of INST.
Words are little-endian (the STS series; ``SCS_SETEND(0)``); position and
speed are sign-magnitude at bit 15 (see `sim.tables`).

A packet with a bad checksum is dropped without a reply (there is no
checksum-error status in this protocol), as is an unknown instruction.
Writes the servo refuses (read-only field, value out of range) are ignored.
"""

from __future__ import annotations

from sim.servo import Servo
from sim.wire import FramedParser, Request, Segment

BROADCAST_ID = 0xFE
PING, READ, WRITE, REG_WRITE, ACTION, RESET = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
SYNC_READ, SYNC_WRITE = 0x82, 0x83


def checksum(body: bytes) -> int:
    return ~sum(body) & 0xFF


def encode(servo_id: int, instruction_or_error: int, params: bytes = b"") -> bytes:
    body = bytes([servo_id, len(params) + 2, instruction_or_error]) + params
    return b"\xff\xff" + body + bytes([checksum(body)])


class Parser(FramedParser):
    header = b"\xff\xff"
    sized_by = 4  # FF FF, ID, LEN

    def size(self, buf: bytearray) -> int:
        # FF FF FF ...: the header starts later; LEN counts at least INST and CHK.
        return 0 if buf[2] == 0xFF or buf[3] < 2 else buf[3] + 4

    def request(self, packet: bytes, t_first_s: float) -> Request:
        ok = checksum(packet[2:-1]) == packet[-1]
        return Request(packet[2], packet[4], packet[5:-1], len(packet), t_first_s, ok)


class FeetechCodec:
    checksum_size = 1
    read_only = frozenset({PING, READ, SYNC_READ})  # see `DynamixelCodec.read_only`

    def parser(self) -> Parser:
        return Parser()

    def handle(self, req: Request, servos: dict[int, Servo], now_s: float) -> list[Segment]:
        target = servos.get(req.servo_id)
        broadcast = req.servo_id == BROADCAST_ID
        if not req.checksum_ok or (target is None and not broadcast):
            return []
        chosen = [target] if target else list(servos.values())
        inst, p = req.instruction, req.params
        if inst == PING:
            return self._reply(target, always=True) if target else []
        if inst == READ and target and len(p) == 2:
            address, length = p
            target.refresh(now_s, address, length)
            if target.read_error(address, length):
                return []
            return self._reply(target, target.read(address, length), always=True)
        if inst in (WRITE, REG_WRITE) and len(p) >= 2:
            for s in chosen:
                if inst == WRITE:
                    self._write(s, p[0], p[1:], now_s)
                else:
                    s.registered = (p[0], p[1:])
                    s.set("async_write_flag", 1)
            # A write to ID is acknowledged under the ID it was addressed to.
            return self._reply(target, servo_id=req.servo_id) if target else []
        if inst == ACTION:
            for s in chosen:
                if s.registered is not None:
                    address, data = s.registered
                    s.registered = None
                    s.set("async_write_flag", 0)
                    self._write(s, address, data, now_s)
            return self._reply(target) if target else []
        if inst == RESET and target:
            reply = self._reply(target)
            target.factory_reset(("id",), now_s)
            return reply
        if inst == SYNC_READ and broadcast and len(p) >= 2:
            return self._sync_read(p[0], p[1], p[2:], servos, now_s)
        if inst == SYNC_WRITE and broadcast and len(p) >= 2:
            address, length, blocks = p[0], p[1], p[2:]
            if length and not len(blocks) % (length + 1):
                for k in range(0, len(blocks), length + 1):
                    s = servos.get(blocks[k])
                    if s is not None:
                        self._write(s, address, blocks[k + 1:k + 1 + length], now_s)
        return []

    @staticmethod
    def _write(s: Servo, address: int, data: bytes, now_s: float) -> None:
        if not s.write_error(address, data):
            s.write(address, data, now_s)

    @staticmethod
    def _status(s: Servo, params: bytes = b"", servo_id: int | None = None) -> Segment:
        sid = s.servo_id if servo_id is None else servo_id
        return Segment(sid, encode(sid, s.hardware_error_bits, params), s.return_delay_s)

    def _reply(self, s: Servo, params: bytes = b"", always: bool = False,
               servo_id: int | None = None) -> list[Segment]:
        # Response Status Level 0: only PING and READ are answered.
        if not always and s.get("response_status_level") == 0:
            return []
        return [self._status(s, params, servo_id)]

    def _sync_read(self, address, length, ids, servos, now_s) -> list[Segment]:
        replies = []
        for servo_id in ids:
            s = servos.get(servo_id)
            if s is None:
                break  # the next servo waits for this one's reply, which never comes
            s.refresh(now_s, address, length)
            if s.read_error(address, length):
                break
            replies.append(self._status(s, s.read(address, length)))
        return replies


class ScsCodec(FeetechCodec):
    """The SCS series (SCS0009, SCS15): the same packets, every word high byte first (that
    is in its control table, `sim.tables`), and no SYNC_READ: Feetech's SCSCL library
    offers none, and the simulated SCS firmware does not answer it (the driver probes
    for it at connect and reads servo by servo without it)."""

    read_only = frozenset({PING, READ})

    def handle(self, req: Request, servos: dict[int, Servo], now_s: float) -> list[Segment]:
        if req.instruction == SYNC_READ:
            return []
        return super().handle(req, servos, now_s)

"""Dynamixel Protocol 2.0, servo side: framing, CRC, byte stuffing, every instruction.

Packet: ``FF FF FD 00 | ID | LEN_L LEN_H | INST | params | CRC_L CRC_H``, where
LEN counts INST, params and CRC, the CRC-16 (poly 0x8005, as in the e-manual)
covers everything before it as sent, and ``FF FF FD`` inside INST/params is
sent as ``FF FF FD FD``.

The CRC is `anycrc`'s CRC-16/BUYPASS (the e-manual's: poly 0x8005, init 0, no
reflection, no final xor), in C: in Python, table-driven, it was a tenth of the
simulator's CPU on a 20-servo sync write + sync read (~1 µs a status packet, 9
µs the 114-byte sync write). The stuffing is written here (two lines), because
the only other implementation is inside the vendor SDK, which `sim` must not
lean on: the SDK is what the simulator is judged by.

Fast Sync/Bulk Read replies are one status packet (ID 0xFE) with one
``ERR ID DATA CRC`` block per servo, each CRC covering the packet so far, so
the last one is the packet CRC. They are sent unstuffed, because the SDK
reads them without un-stuffing.
"""

from __future__ import annotations

import struct

import anycrc

from sim import servo as sv
from sim.servo import Servo
from sim.wire import FramedParser, Request, Segment

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_PACKET_BYTES = 1024 + 16
ALERT = 0x80

PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET, REBOOT = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x08
CLEAR, CONTROL_TABLE_BACKUP, STATUS = 0x10, 0x20, 0x55
SYNC_READ, SYNC_WRITE, FAST_SYNC_READ = 0x82, 0x83, 0x8A
BULK_READ, BULK_WRITE, FAST_BULK_READ = 0x92, 0x93, 0x9A

_CLEAR_MULTI_TURN = b"\x01\x44\x58\x4c\x22"
_BACKUP_STORE, _BACKUP_RESTORE = b"\x01CTRL", b"\x02CTRL"


_CRC = anycrc.Model("CRC16-BUYPASS")


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16 of `data`, carried on from `crc` (the CRC of the bytes before it)."""
    return _CRC.calc(data, crc)


def stuff(body: bytes) -> bytes:
    return body.replace(b"\xff\xff\xfd", b"\xff\xff\xfd\xfd")


def unstuff(body: bytes) -> bytes:
    return body.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def encode(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """One packet (instruction, or status when `instruction` is STATUS and params start with ERR)."""
    body = stuff(bytes([instruction]) + params)
    head = HEADER + struct.pack("<BH", servo_id, len(body) + 2)
    packet = head + body
    return packet + struct.pack("<H", crc16(packet))


def encode_status(servo_id: int, error: int, params: bytes = b"") -> bytes:
    return encode(servo_id, STATUS, bytes([error]) + params)


class Parser(FramedParser):
    """Instruction packets out of a byte stream; garbage between packets is skipped."""

    header = HEADER
    sized_by = 7  # header, ID, LEN_L, LEN_H

    def size(self, buf: bytearray) -> int:
        length = buf[5] | buf[6] << 8
        return 0 if length < 3 or length + 7 > MAX_PACKET_BYTES else 7 + length

    def request(self, packet: bytes, t_first_s: float) -> Request:
        ok = crc16(packet[:-2]) == struct.unpack_from("<H", packet, len(packet) - 2)[0]
        return Request(packet[4], packet[7], unstuff(packet[8:-2]), len(packet), t_first_s, ok)


def _error(servo: Servo, number: int) -> int:
    return number | (ALERT if servo.hardware_error_bits else 0)


class DynamixelCodec:
    checksum_size = 2
    # Instructions that change nothing: a servo sharing an id can be asked them in the
    # company of the others, so a read chain reaches it (see `BusServer._serve`).
    read_only = frozenset({PING, READ, SYNC_READ, FAST_SYNC_READ, BULK_READ, FAST_BULK_READ})

    def parser(self) -> Parser:
        return Parser()

    def handle(self, req: Request, servos: dict[int, Servo], now_s: float) -> list[Segment]:
        unicast = req.servo_id != BROADCAST_ID
        target = servos.get(req.servo_id)
        if unicast and target is None:
            return []
        if not req.checksum_ok:
            return [self._status(target, sv.CRC_ERROR)] if unicast else []
        handler = _HANDLERS.get(req.instruction)
        if handler is None:
            return [self._status(target, sv.INSTRUCTION_ERROR)] if unicast else []
        return handler(self, req, servos, target, now_s)

    @staticmethod
    def _status(servo: Servo, error: int, params: bytes = b"", servo_id: int | None = None
                ) -> Segment:
        sid = servo.servo_id if servo_id is None else servo_id
        return Segment(sid, encode_status(sid, _error(servo, error), params), servo.return_delay_s)

    def _reply(self, servo: Servo, error: int, params: bytes = b"", level: int = 2,
               servo_id: int | None = None) -> list[Segment]:
        """Status unless Status Return Level says this instruction gets none."""
        if servo.get("status_return_level") < level:
            return []
        return [self._status(servo, error, params, servo_id)]

    # --- instructions ----------------------------------------------------------------------
    def _ping(self, req, servos, target, now_s):
        def info(s: Servo) -> bytes:
            return struct.pack("<HB", s.get("model_number"), s.get("firmware_version"))
        chosen = [target] if target else [servos[i] for i in sorted(servos)]
        return [self._status(s, sv.OK, info(s)) for s in chosen]

    def _read(self, req, servos, target, now_s):
        if target is None:
            return []
        if len(req.params) != 4:
            return self._reply(target, sv.DATA_LENGTH_ERROR, level=1)
        address, length = struct.unpack("<HH", req.params)
        target.refresh(now_s, address, length)
        error = target.read_error(address, length)
        data = b"" if error else target.read(address, length)
        return self._reply(target, error, data, level=1)

    def _write(self, req, servos, target, now_s, register: bool = False):
        if len(req.params) < 3:
            return self._reply(target, sv.DATA_LENGTH_ERROR) if target else []
        address = req.params[0] | req.params[1] << 8
        data = req.params[2:]
        error = sv.OK
        # A write to ID is acknowledged under the ID it was addressed to.
        old_id = req.servo_id
        for s in [target] if target else servos.values():
            error = s.write_error(address, data)
            if error:
                continue  # a refused write changes nothing
            if register:
                s.registered = (address, data)
                s.set("registered_instruction", 1)
            else:
                s.write(address, data, now_s)
        return self._reply(target, error, servo_id=old_id) if target else []

    def _reg_write(self, req, servos, target, now_s):
        return self._write(req, servos, target, now_s, register=True)

    def _action(self, req, servos, target, now_s):
        for s in [target] if target else servos.values():
            if s.registered is not None:
                address, data = s.registered
                s.registered = None
                s.set("registered_instruction", 0)
                s.write(address, data, now_s)
            elif target is not None:
                return self._reply(target, sv.INSTRUCTION_ERROR)
        return self._reply(target, sv.OK) if target else []

    def _factory_reset(self, req, servos, target, now_s):
        option = req.params[0] if len(req.params) == 1 else None
        keep = {0xFF: (), 0x01: ("id",), 0x02: ("id", "baud_rate")}.get(option)
        if target is None:
            # e-manual (Protocol 2.0, Factory Reset): a broadcast with option 0xFF is not
            # performed (firmware v42 on); 0x01 and 0x02 keep the IDs, so every servo obeys.
            if option in (0x01, 0x02):
                for s in list(servos.values()):
                    s.factory_reset(keep, now_s)
            return []
        if keep is None:
            return self._reply(target, sv.DATA_RANGE_ERROR)
        reply = self._reply(target, sv.OK)
        target.factory_reset(keep, now_s)
        return reply

    def _reboot(self, req, servos, target, now_s):
        replies = self._reply(target, sv.OK) if target else []
        for s in [target] if target else servos.values():
            s.reboot(now_s)
        return replies

    def _clear(self, req, servos, target, now_s):
        # e-manual (Protocol 2.0, Clear): multi-turn clear only while the horn is stopped
        # (Result Fail while moving, whatever the torque); broadcast clears every servo.
        if req.params != _CLEAR_MULTI_TURN:
            return self._reply(target, sv.DATA_RANGE_ERROR) if target else []
        for s in [target] if target else servos.values():
            s.refresh(now_s)
            if s.get("moving"):
                if target is not None:
                    return self._reply(target, sv.RESULT_FAIL)
                continue
            s.clear_multi_turn(now_s)
        return self._reply(target, sv.OK) if target else []

    def _backup(self, req, servos, target, now_s):
        # e-manual (Protocol 2.0, Control Table Backup 0x20): 0x01 "CTRL" stores the control
        # table, 0x02 "CTRL" restores it; Result Fail with torque on or nothing to restore.
        if req.params not in (_BACKUP_STORE, _BACKUP_RESTORE):
            return self._reply(target, sv.DATA_RANGE_ERROR) if target else []
        error = sv.OK
        for s in [target] if target else servos.values():
            if s.torque_on or (req.params == _BACKUP_RESTORE and s.backup is None):
                error = sv.RESULT_FAIL
            elif req.params == _BACKUP_STORE:
                s.store_backup()
            else:
                s.restore_backup(now_s)
        return self._reply(target, error) if target else []

    def _sync_read(self, req, servos, target, now_s, fast: bool = False):
        if target is not None or len(req.params) < 5:
            return []
        address, length = struct.unpack_from("<HH", req.params)
        return self._read_chain([(i, address, length) for i in req.params[4:]], servos, now_s, fast)

    def _fast_sync_read(self, req, servos, target, now_s):
        return self._sync_read(req, servos, target, now_s, fast=True)

    def _bulk_read(self, req, servos, target, now_s, fast: bool = False):
        if target is not None or not req.params or len(req.params) % 5:
            return []
        items = [struct.unpack_from("<BHH", req.params, k) for k in range(0, len(req.params), 5)]
        # e-manual (Bulk Read): an ID named more than once is processed only the first time.
        firsts = {}
        for item in items:
            firsts.setdefault(item[0], item)
        items = list(firsts.values())
        return self._read_chain(items, servos, now_s, fast)

    def _fast_bulk_read(self, req, servos, target, now_s):
        return self._bulk_read(req, servos, target, now_s, fast=True)

    def _read_chain(self, items, servos, now_s, fast):
        """Replies in request order; each servo waits for the one before it, so a silent
        servo stalls the rest of the chain, as on the real bus."""
        answers = []
        for servo_id, address, length in items:
            s = servos.get(servo_id)
            if s is None or s.get("status_return_level") < 1:
                break
            s.refresh(now_s, address, length)
            error = s.read_error(address, length)
            answers.append((s, error, b"" if error else s.read(address, length)))
        if not fast:
            return [self._status(s, error, data) for s, error, data in answers]
        return self._fast_packet(answers, items)

    @staticmethod
    def _fast_packet(answers, items):
        # LEN is announced for every requested servo; a missing one leaves the packet short.
        length = 1 + sum(4 + n for _, _, n in items)
        packet = bytearray(HEADER + struct.pack("<BHB", BROADCAST_ID, length, STATUS))
        segments, start = [], 0
        for s, error, data in answers:
            packet += bytes([_error(s, error), s.servo_id]) + data
            packet += struct.pack("<H", crc16(bytes(packet)))
            segments.append(Segment(s.servo_id, bytes(packet[start:]), s.return_delay_s))
            start = len(packet)
        return segments

    def _sync_write(self, req, servos, target, now_s):
        if target is not None or len(req.params) < 4:
            return []
        address, length = struct.unpack_from("<HH", req.params)
        blocks = req.params[4:]
        if length == 0 or len(blocks) % (length + 1):
            return []
        for k in range(0, len(blocks), length + 1):
            s = servos.get(blocks[k])
            data = blocks[k + 1:k + 1 + length]
            if s is not None and not s.write_error(address, data):
                s.write(address, data, now_s)
        return []

    def _bulk_write(self, req, servos, target, now_s):
        if target is not None:
            return []
        k, p = 0, req.params
        while k + 5 <= len(p):
            servo_id, address, length = struct.unpack_from("<BHH", p, k)
            data = p[k + 5:k + 5 + length]
            k += 5 + length
            s = servos.get(servo_id)
            if s is not None and len(data) == length and not s.write_error(address, data):
                s.write(address, data, now_s)
        return []


_HANDLERS = {
    PING: DynamixelCodec._ping,
    READ: DynamixelCodec._read,
    WRITE: DynamixelCodec._write,
    REG_WRITE: DynamixelCodec._reg_write,
    ACTION: DynamixelCodec._action,
    FACTORY_RESET: DynamixelCodec._factory_reset,
    REBOOT: DynamixelCodec._reboot,
    CLEAR: DynamixelCodec._clear,
    CONTROL_TABLE_BACKUP: DynamixelCodec._backup,
    SYNC_READ: DynamixelCodec._sync_read,
    FAST_SYNC_READ: DynamixelCodec._fast_sync_read,
    SYNC_WRITE: DynamixelCodec._sync_write,
    BULK_READ: DynamixelCodec._bulk_read,
    FAST_BULK_READ: DynamixelCodec._fast_bulk_read,
    BULK_WRITE: DynamixelCodec._bulk_write,
}

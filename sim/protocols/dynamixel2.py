"""Dynamixel Protocol 2.0, servo side: the codec (framing, CRC, byte stuffing, every
instruction) and the X-series firmware (`DynamixelServo`).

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

The firmware maps the encoder angle to the present position through Homing Offset and
the reverse bit of Drive Mode (``present = raw + offset``), and models time-based
profiles, the Bus Watchdog and indirect addressing.
"""

from __future__ import annotations

import struct

import anycrc

from sim import servo as sv
from sim.motion import Motion
from sim.servo import DATA_LIMIT_ERROR, DATA_RANGE_ERROR, OK, Servo
from sim.wire import FramedParser, ProtocolUnit, Request, Segment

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


_ID_LEN = struct.Struct("<BH")
_CRC_BYTES = struct.Struct("<H")


def encode(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """One packet (instruction, or status when `instruction` is STATUS and params start with ERR)."""
    return _packet(servo_id, stuff(bytes((instruction,)) + params))


def encode_status(servo_id: int, error: int, params: bytes = b"") -> bytes:
    return _packet(servo_id, stuff(bytes((STATUS, error)) + params))


def _packet(servo_id: int, body: bytes) -> bytes:
    """Header, ID, LEN, the (stuffed) `body` and the CRC."""
    packet = HEADER + _ID_LEN.pack(servo_id, len(body) + 2) + body
    return packet + _CRC_BYTES.pack(_CRC.calc(packet, 0))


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
    broadcast_id = BROADCAST_ID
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
        error, data = target.answer_read(now_s, address, length)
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
            answers.append((s, *s.answer_read(now_s, address, length)))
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

_RPM_PER_VELOCITY_UNIT = 0.229  # Dynamixel velocity unit
_RPM_PER_MIN_PER_ACCEL_UNIT = 214.577  # Dynamixel profile acceleration unit (rev/min²)
_SINGLE_TURN_MODES = (0, 1, 3, 16)  # Dynamixel modes whose position is read within one turn
_WATCHDOG_ERROR = 255  # Bus Watchdog reads -1 once it has fired
_TIME_BASED_PROFILE = 0x04  # Drive Mode bit 2
_TORQUE_ON_BY_GOAL_UPDATE = 0x08  # Drive Mode bit 3
_GOALS = ("goal_position", "goal_velocity", "goal_current", "goal_pwm")
_GOAL_LIMITS = {"goal_velocity": "velocity_limit", "goal_current": "current_limit",
                "goal_pwm": "pwm_limit"}


class DynamixelServo(Servo):
    """X-series (Protocol 2.0) firmware behaviour: operating modes, limits, shutdown,
    and the Bus Watchdog: with Bus Watchdog 1..127 (× 20 ms) and torque on, a silence on
    the bus longer than that stops the horn, sets Bus Watchdog to -1 (255) and refuses
    goal writes (data range error) until Bus Watchdog is written 0."""

    undefined_write_refused = True
    last_instruction_s = float("-inf")
    _timed_profile: tuple[float, float] | None = None  # (v_max, a_max) of a time-based move

    def __init__(self, model, servo_id, now_s=0.0, baudrate=None):
        # What every motion step and goal write reads, found once (one byte each, or a
        # reader of the field).
        table = model.table
        self._watchdog_at = table["bus_watchdog"].address
        self._mode_at = table["operating_mode"].address
        self._drive_mode_at = table["drive_mode"].address
        readers = table.readers
        self._goal_reader = readers["goal_position"]
        self._offset_reader = readers["homing_offset"]
        self._profile_v_reader = readers["profile_velocity"]
        self._profile_a_reader = readers["profile_acceleration"]
        self._min_position_reader = readers["min_position_limit"]
        self._max_position_reader = readers["max_position_limit"]
        super().__init__(model, servo_id, now_s, baudrate)

    def heard(self, now_s: float) -> None:
        """An instruction packet went by on the bus (any ID), which feeds the watchdog."""
        if 0 < self.regs[self._watchdog_at] <= 127:
            self.advance(now_s)
        self.last_instruction_s = now_s

    @property
    def _watchdog_tripped(self) -> bool:
        return self.regs[self._watchdog_at] == _WATCHDOG_ERROR

    def advance(self, now_s: float) -> None:
        watchdog = self.regs[self._watchdog_at]
        if 0 < watchdog <= 127 and self.torque_on:
            trip_s = self.last_instruction_s + watchdog * 0.020
            if trip_s < now_s:
                super().advance(trip_s)
                self.set("bus_watchdog", _WATCHDOG_ERROR)
        super().advance(now_s)

    def _present_from_encoder(self, encoder: float) -> float:
        regs = self.regs
        raw = self.model.ticks_per_rev - encoder if regs[self._drive_mode_at] & 1 else encoder
        return raw + self._offset_reader(regs)

    def _encoder_from_present(self, present: float) -> float:
        regs = self.regs
        raw = present - self._offset_reader(regs)
        return self.model.ticks_per_rev - raw if regs[self._drive_mode_at] & 1 else raw

    def _direction(self) -> int:
        return -1 if self.regs[self._drive_mode_at] & 1 else 1

    def _rpm_to_tps(self, rpm: float) -> float:
        return rpm * self.model.ticks_per_rev / 60.0

    def _drive(self):
        regs = self.regs
        mode = regs[self._mode_at]
        no_load = self.model.no_load_speed_tps
        accel_units = self._profile_a_reader(regs)
        a_max = (self._rpm_to_tps(accel_units * _RPM_PER_MIN_PER_ACCEL_UNIT) / 60.0
                 if accel_units else self.model.max_accel_tps2)
        if regs[self._watchdog_at] == _WATCHDOG_ERROR:  # brake to a stop and stay there, torque on
            return None, 0.0, no_load, a_max
        if mode in (3, 4, 5):
            goal = self._encoder_from_present(self._goal_reader(regs))
            if self._timed_profile is not None:
                return (goal, 0.0, *self._timed_profile)
            v_units = self._profile_v_reader(regs)
            v_max = min(no_load, self._rpm_to_tps(v_units * _RPM_PER_VELOCITY_UNIT)) if v_units else no_load
            return goal, 0.0, v_max, a_max
        if mode == 1:
            v = self._rpm_to_tps(self.get("goal_velocity") * _RPM_PER_VELOCITY_UNIT)
        elif mode == 0:
            v = no_load * self.get("goal_current") / max(1, self.get("current_limit"))
        else:  # 16, PWM: open loop, speed roughly proportional to duty
            v = no_load * self.get("goal_pwm") / 885.0
        return None, self._direction() * v, no_load, a_max

    def _value_error(self, name: str, value: int) -> int:
        if name == "operating_mode" and value not in self.model.operating_modes:
            return DATA_RANGE_ERROR
        regs = self.regs
        if regs[self._watchdog_at] == _WATCHDOG_ERROR and name.startswith("goal_"):
            return DATA_RANGE_ERROR
        if name == "goal_position":
            if regs[self._mode_at] == 3:
                lo, hi = self._min_position_reader(regs), self._max_position_reader(regs)
                return DATA_LIMIT_ERROR if not lo <= value <= hi else OK
            return DATA_RANGE_ERROR if abs(value) > 1_048_575 else OK
        limit = _GOAL_LIMITS.get(name)
        if limit is not None and abs(value) > self.get(limit):
            return DATA_LIMIT_ERROR
        return OK

    def clear_multi_turn(self, now_s: float) -> None:
        """The CLEAR instruction: the encoder's turn count is dropped, and the goal drops the
        same whole turns, so a horn holding with torque on stays where it is (ROBOTIS's
        clear_multi_turn sample clears with torque on and reads the folded position)."""
        self.advance(now_s)
        tpr = self.model.ticks_per_rev
        dropped = int(self.motion.position // tpr) * tpr
        self.motion = Motion(self.motion.position - dropped, 0.0)
        if dropped:
            self.set("goal_position", self.get("goal_position") - self._direction() * dropped)
        self._fresh.clear()

    def _after_write(self, name: str, old: int) -> None:
        if (name in _GOALS and self.regs[self._drive_mode_at] & _TORQUE_ON_BY_GOAL_UPDATE
                and not self.torque_on and not self.shutdown_bits):
            # e-manual, Drive Mode (10) bit 3, Torque On by Goal Update: a goal written with
            # torque off turns the torque on and the horn heads for that goal.
            self.set("torque_enable", 1)
        if name == "operating_mode" and self.regs[self._mode_at] in _SINGLE_TURN_MODES:
            self.clear_multi_turn(self.t_s)  # leaving multi-turn folds back into one turn
        super()._after_write(name, old)
        if name in ("goal_position", "torque_enable", "drive_mode"):
            self._timed_profile = (self._plan_timed_profile()
                                   if self.regs[self._drive_mode_at] & _TIME_BASED_PROFILE else None)

    def _plan_timed_profile(self) -> tuple[float, float] | None:
        """Drive Mode bit 2 (time-based profile): Profile Velocity is the move's duration and
        Profile Acceleration its ramp time, both in ms, fixed when the goal is written."""
        if not self.regs[self._drive_mode_at] & _TIME_BASED_PROFILE:
            return None
        total_ms = self.get("profile_velocity")
        if not total_ms:
            return None
        distance = abs(self._encoder_from_present(self.get("goal_position")) - self.motion.position)
        ramp_s = min(self.get("profile_acceleration"), total_ms / 2) / 1000
        cruise_s = total_ms / 1000 - ramp_s
        v = min(distance / cruise_s, self.model.no_load_speed_tps) if distance else 1.0
        return v, (v / ramp_s if ramp_s else self.model.max_accel_tps2)

    def _boot(self) -> None:
        if self.get("operating_mode") in _SINGLE_TURN_MODES:
            self.motion = Motion(self.motion.position % self.model.ticks_per_rev, 0.0)
        self._timed_profile = None
        super()._boot()

    def _make_publishers(self):
        tpr = self.model.ticks_per_rev

        def present() -> int:
            return round(self._present_from_encoder(self.motion.position))

        def velocity_units() -> int:
            return round(self._direction() * self.motion.velocity * 60.0 / tpr
                         / _RPM_PER_VELOCITY_UNIT)

        def effort() -> float:
            return self._direction() * self.effort()

        def moving() -> int:
            threshold = self._rpm_to_tps(self.get("moving_threshold") * _RPM_PER_VELOCITY_UNIT)
            return int(abs(self.motion.velocity) > threshold)

        def moving_status() -> int:
            in_position = self.torque_on and abs(self.get("goal_position") - present()) <= 1
            return int(in_position) | moving() << 1

        def present_pwm() -> int:
            if not self.torque_on:
                return 0
            if self.get("operating_mode") == 16:  # PWM mode: the duty is the goal
                return self.get("goal_pwm")
            return round(885 * effort())

        if self.model.load_field == "present_load":  # 0.1 % of stall torque
            load = ("present_load", lambda: round(1000 * effort()))
        else:
            amps = self.model.stall_current_ma / self.model.current_unit_ma
            load = ("present_current", lambda: round(effort() * amps))
        return {
            "present_position": present, "position_trajectory": present,
            "present_velocity": velocity_units, "velocity_trajectory": velocity_units,
            "present_pwm": present_pwm, load[0]: load[1],
            "present_temperature": lambda: round(self.temperature_c),
            "present_input_voltage": lambda: round(10 * self._voltage_v(0.4)),
            "realtime_tick": lambda: int(self.t_s * 1000) % 32768,
            "moving": moving, "moving_status": moving_status,
            "backup_ready": lambda: int(self.backup is not None),
        }


PROTOCOL = ProtocolUnit("dynamixel2", codec=DynamixelCodec, servo=DynamixelServo)

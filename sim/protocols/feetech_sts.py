"""Feetech SMS/STS protocol, servo side: the codec and the STS firmware (`FeetechServo`).

Packet: ``FF FF | ID | LEN | INST | params | CHK``, where LEN counts INST,
params and CHK and CHK is the inverted low byte of the sum of ID..params.
A status packet carries the servo's error bits (the Status register:
voltage, angle sensor, overheat, over-current, overload) in place of INST.
Words are little-endian (the STS series; ``SCS_SETEND(0)``); position and
speed are sign-magnitude at bit 15 (see `sim.tables`).

A packet with a bad checksum is dropped without a reply (there is no
checksum-error status in this protocol), as is an unknown instruction.
Writes the servo refuses (read-only field, value out of range) are ignored.
The firmware maps the encoder angle to the present position through Homing Offset
(``present = raw - offset``).
"""

from __future__ import annotations

from sim.servo import DATA_LENGTH_ERROR, DATA_RANGE_ERROR, OK, Servo
from sim.wire import FramedParser, ProtocolUnit, Request, Segment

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
    broadcast_id = BROADCAST_ID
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
            error, data = target.answer_read(now_s, address, length)
            return [] if error else self._reply(target, data, always=True)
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
            error, data = s.answer_read(now_s, address, length)
            if error:
                break
            replies.append(self._status(s, data))
        return replies


_MIDPOINT_CALIBRATION = 128  # Feetech Torque Enable value


class FeetechServo(Servo):
    """SMS/STS firmware behaviour: position, wheel (speed) and step modes."""

    eeprom_needs_torque_off = False
    _error_field = "status"
    _temperature_limit_field = "max_temperature_limit"
    _shutdown_field = "unloading_condition"

    def __init__(self, model, servo_id, now_s=0.0, baudrate=None):
        # What every motion step reads, found once (None where the SCS has no such field).
        readers = model.table.readers
        self._mode_reader = readers.get("operating_mode")
        self._offset_reader = readers.get("homing_offset")
        self._goal_reader = readers["goal_position"]
        self._min_angle_reader = readers["min_angle_limit"]
        self._max_angle_reader = readers["max_angle_limit"]
        self._speed_reader = readers["goal_speed"]
        self._accel_at = model.table["acceleration"].address  # one byte
        super().__init__(model, servo_id, now_s, baudrate)

    def _overload_after_s(self) -> float:
        return self.get("protection_time") * 0.010  # Protection Time, 10 ms units
    _step_target: float | None = None  # step mode: where the last relative move ends

    # The memory a READ reaches: one address byte; what no field holds reads 0.
    _MEMORY_BYTES = 256

    def read_error(self, address: int, length: int) -> int:
        if length <= 0 or address + length > self._MEMORY_BYTES:
            return DATA_LENGTH_ERROR
        return OK

    def read(self, address: int, length: int) -> bytes:
        inside = super().read(address, max(0, min(length, self.table.size - address)))
        return inside + bytes(length - len(inside))

    def _value_error(self, name: str, value: int) -> int:
        if name == "torque_enable" and value not in (0, 1, _MIDPOINT_CALIBRATION):
            return DATA_RANGE_ERROR
        return OK

    def _calibrate_midpoint(self, old_torque: int) -> None:
        """Torque Enable 128 (FTServo's CalibrationOfs, LeRobot's half-turn homing): the
        Homing Offset is set so the present position reads 2048, kept in EEPROM unless Lock
        is on; the torque stays as it was."""
        raw = self.motion.position % self.model.ticks_per_rev
        offset = max(-2047, min(2047, round(raw) - 2048))
        self.set("torque_enable", old_torque)
        self.set("homing_offset", offset)
        self._persisted = self._persisted_after_write()
        self.set("goal_position", self._hold_goal())
        self._fresh.clear()

    def _multi_turn(self) -> bool:
        # Both angle limits 0 select multi-turn position on the STS series.
        regs = self.regs
        return self._min_angle_reader(regs) == 0 and self._max_angle_reader(regs) == 0

    def _present_from_encoder(self, encoder: float) -> float:
        present = encoder - self._offset_reader(self.regs)
        if self._mode_reader(self.regs) == 0 and not self._multi_turn():
            present %= self.model.ticks_per_rev
        return present

    def _encoder_from_present(self, present: float) -> float:
        return present + self._offset_reader(self.regs)

    def _hold_goal(self) -> int:
        return 0 if self.get("operating_mode") == 3 else super()._hold_goal()

    def _drive(self):
        regs = self.regs
        no_load = self.model.no_load_speed_tps
        accel = regs[self._accel_at]
        a_max = 100.0 * accel if accel else self.model.max_accel_tps2
        speed = self._speed_reader(regs)
        mode = self._mode_reader(regs)
        if mode == 1:
            return None, float(max(-no_load, min(no_load, speed))), no_load, a_max
        if mode == 2:  # PWM (open loop): no closed-loop target, coast
            return None, 0.0, no_load, a_max
        v_max = min(no_load, abs(speed)) if speed else no_load
        return self._target_encoder, 0.0, v_max, a_max

    @property
    def _target_encoder(self) -> float:
        if self._step_target is not None:
            return self._step_target
        if self._mode_reader(self.regs) == 3:  # step mode: only a goal write moves the horn
            return self.motion.position
        return self._position_target()

    def _position_target(self) -> float:
        regs = self.regs
        goal = self._goal_reader(regs)
        if self._mode_reader(regs) == 0 and not self._multi_turn():
            goal = max(self._min_angle_reader(regs), min(self._max_angle_reader(regs), goal))
            # Single-turn: the goal is an absolute angle within the present turn.
            position = self.motion.position
            return position - (position - self._offset_reader(regs)) % 4096 + goal
        return self._encoder_from_present(goal)

    def _after_write(self, name: str, old: int) -> None:
        if name == "torque_enable" and self.get("torque_enable") == _MIDPOINT_CALIBRATION:
            self._calibrate_midpoint(old)
            return
        if name == "goal_position" and self.get("operating_mode") == 3:
            # Step mode: the goal is a relative move from where the horn is now.
            self._step_target = self.motion.position + self.get("goal_position")
        elif name in ("operating_mode", "torque_enable"):
            # Step mode holds where the horn is (not Goal Position, a relative move) until
            # the next goal write; the other modes forget the last step.
            self._step_target = self.motion.position if self.get("operating_mode") == 3 else None
        super()._after_write(name, old)

    def _boot(self) -> None:
        self._step_target = None
        super()._boot()

    def _persisted_after_write(self) -> bytes:
        # With Lock = 1 EEPROM writes take effect but are not kept through a power cycle.
        if self.get("lock"):
            return self._persisted
        return super()._persisted_after_write()

    def _make_publishers(self):
        amps = self.model.stall_current_ma / self.model.current_unit_ma
        return {
            "present_position": lambda: round(self._present_from_encoder(self.motion.position)),
            "present_speed": lambda: round(self.motion.velocity),
            "present_load": lambda: round(1000 * self.effort()),
            "present_current": lambda: round(self.effort() * amps),
            "present_voltage": lambda: round(10 * self._voltage_v(0.3)),
            "present_temperature": lambda: round(self.temperature_c),
            "moving": lambda: int(abs(self.motion.velocity) > 1.0),
        }


PROTOCOL = ProtocolUnit("feetech-sts", codec=FeetechCodec, servo=FeetechServo)

"""Dynamixel Protocol 1.0, servo side (AX and MX series in 1.0 mode): the codec and the
firmware (`Dynamixel1Servo`).

Packet: ``FF FF | ID | LEN | INST | params | CHK``, LEN counting INST, params and
CHK, CHK the inverted low byte of the sum of ID..params (the e-manual's Protocol
1.0 page); a status packet carries the error byte in place of INST. The framing
is Feetech's (which copied it), so the parser is `sim.protocols.feetech_sts`'s.

Unlike Protocol 2.0 the error byte is a bit field, and it carries both what went
wrong with the instruction and the servo's latched hardware errors: bit 0 input
voltage, 1 angle limit, 2 overheating, 3 range, 4 checksum, 5 overload, 6
instruction. Instructions: PING, READ, WRITE, REG_WRITE, ACTION, RESET,
SYNC_WRITE (0x83), and BULK_READ (0x92) on the MX only; there is no SYNC_READ,
REBOOT or CLEAR. Status Return Level 0 answers PING only, 1 PING and READ.
"""

from __future__ import annotations

import math

from sim import servo as sv
from sim.protocols import feetech_sts as feetech
from sim.servo import ACCESS_ERROR, ANGLE_LIMIT_ERROR, HARDWARE_ERROR_BITS, OK, Servo
from sim.wire import ProtocolUnit, Request, Segment

BROADCAST_ID = 0xFE
PING, READ, WRITE, REG_WRITE, ACTION, RESET = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
SYNC_WRITE, BULK_READ = 0x83, 0x92

ANGLE_LIMIT, RANGE, CHECKSUM, INSTRUCTION = 0x02, 0x08, 0x10, 0x40
# The simulator's error numbers (Protocol 2.0's, see `sim.servo`) as Protocol 1.0 bits.
_BITS = {sv.OK: 0, sv.RESULT_FAIL: RANGE, sv.INSTRUCTION_ERROR: INSTRUCTION,
         sv.CRC_ERROR: CHECKSUM, sv.DATA_RANGE_ERROR: RANGE, sv.DATA_LENGTH_ERROR: RANGE,
         sv.DATA_LIMIT_ERROR: RANGE, sv.ACCESS_ERROR: RANGE, sv.ANGLE_LIMIT_ERROR: ANGLE_LIMIT}

checksum = feetech.checksum
encode = feetech.encode  # (id, instruction or error byte, params)


class Dynamixel1Codec:
    checksum_size = 1
    broadcast_id = BROADCAST_ID
    read_only = frozenset({PING, READ, BULK_READ})  # see `DynamixelCodec.read_only`

    def parser(self) -> feetech.Parser:
        return feetech.Parser()

    def handle(self, req: Request, servos: dict[int, Servo], now_s: float) -> list[Segment]:
        broadcast = req.servo_id == BROADCAST_ID
        target = servos.get(req.servo_id)
        if target is None and not broadcast:
            return []
        if not req.checksum_ok:
            return self._reply(target, CHECKSUM, level=0) if target else []
        inst, p = req.instruction, req.params
        chosen = [target] if target else list(servos.values())
        if inst == PING:
            # A broadcast PING is answered by every servo, each its own Return Delay Time
            # after the request, with no reply slot per id as in 2.0: the replies overlap
            # on the wire and collide (`sim.server`).
            return [self._status(s, 0)._replace(at_once=broadcast) for s in chosen]
        if inst == READ:
            if target is None:
                return []
            if len(p) != 2:
                return self._reply(target, INSTRUCTION, level=1)
            address, length = p
            error, data = target.answer_read(now_s, address, length)
            return self._reply(target, _BITS[error], data, level=1)
        if inst in (WRITE, REG_WRITE):
            if len(p) < 2:
                return self._reply(target, INSTRUCTION) if target else []
            error = 0
            for s in chosen:
                error = s.write_error(p[0], p[1:])
                if error:
                    continue
                if inst == WRITE:
                    s.write(p[0], p[1:], now_s)
                else:
                    s.registered = (p[0], p[1:])
                    s.set("registered", 1)
            # A write to ID is acknowledged under the ID it was addressed to.
            return self._reply(target, _BITS[error], servo_id=req.servo_id) if target else []
        if inst == ACTION:
            for s in chosen:
                if s.registered is None:
                    if target is not None:
                        return self._reply(target, INSTRUCTION)
                    continue
                address, data = s.registered
                s.registered = None
                s.set("registered", 0)
                s.write(address, data, now_s)
            return self._reply(target, 0) if target else []
        if inst == RESET:
            if target is None:
                return []
            reply = self._reply(target, 0)
            target.factory_reset((), now_s)  # every field, the ID too (back to 1)
            return reply
        if inst == SYNC_WRITE and broadcast:
            self._sync_write(p, servos, now_s)
            return []
        if inst == BULK_READ and broadcast:
            return self._bulk_read(p, servos, now_s)
        return self._reply(target, INSTRUCTION) if target else []

    @staticmethod
    def _status(s: Servo, error: int, params: bytes = b"", servo_id: int | None = None
                ) -> Segment:
        sid = s.servo_id if servo_id is None else servo_id
        return Segment(sid, encode(sid, error | s.hardware_error_bits, params), s.return_delay_s)

    def _reply(self, s: Servo, error: int, params: bytes = b"", level: int = 2,
               servo_id: int | None = None) -> list[Segment]:
        if s.get("status_return_level") < level:
            return []
        return [self._status(s, error, params, servo_id)]

    @staticmethod
    def _sync_write(p: bytes, servos: dict[int, Servo], now_s: float) -> None:
        if len(p) < 2:
            return
        address, length, blocks = p[0], p[1], p[2:]
        if not length or len(blocks) % (length + 1):
            return
        for k in range(0, len(blocks), length + 1):
            s = servos.get(blocks[k])
            data = blocks[k + 1:k + 1 + length]
            if s is not None and not s.write_error(address, data):
                s.write(address, data, now_s)

    def _bulk_read(self, p: bytes, servos: dict[int, Servo], now_s: float) -> list[Segment]:
        """``00 | (LEN ID ADDR)*``: replies in request order, each servo after the one before
        it, so one that cannot answer (absent, or an AX, which has no BULK_READ) stalls the
        rest of the chain, as on the real bus."""
        if not p or p[0] != 0 or (len(p) - 1) % 3:
            return []
        replies = []
        for k in range(1, len(p), 3):
            length, servo_id, address = p[k], p[k + 1], p[k + 2]
            s = servos.get(servo_id)
            if s is None or not s.model.bulk_read or s.get("status_return_level") < 1:
                break
            error, data = s.answer_read(now_s, address, length)
            replies.append(self._status(s, _BITS[error], data))
        return replies


class Dynamixel1Servo(Servo):
    """AX / MX firmware in Protocol 1.0: joint mode within CW..CCW Angle Limit, wheel mode
    when both are 0 (Moving Speed 0..1023 CCW, 1024..2047 CW), multi-turn on the MX when
    both are 4095. The AX stops within its Compliance Margin of the goal (on the side it
    comes from); an MX with P Gain 0 has no holding torque. No Hardware Error Status
    register: the latched bits are the status packets' error byte, kept here, and as on
    the real servo only a power cycle (brownout) clears them (Protocol 1.0 has no REBOOT).
    EEPROM takes writes with torque on; Lock = 1 refuses them until a power cycle."""

    eeprom_needs_torque_off = False
    _temperature_limit_field = "temperature_limit"
    _shutdown_field = "alarm_shutdown"
    _latched = 0

    def __init__(self, model, servo_id, now_s=0.0, baudrate=None):
        # What every motion step and goal write reads, found once: a field's reader, or
        # the address of a one-byte one (None where the AX or the MX has no such field).
        table = model.table
        readers = table.readers
        self._cw_reader = readers["cw_angle_limit"]
        self._ccw_reader = readers["ccw_angle_limit"]
        self._speed_reader = readers["moving_speed"]
        self._goal_reader = readers["goal_position"]

        def at(name: str) -> int | None:
            return table.by_name[name].address if name in table.by_name else None
        self._lock_at = table["lock"].address
        self._p_gain_at = at("p_gain")
        self._goal_accel_at = at("goal_acceleration")
        self._margin_at = {True: at("ccw_compliance_margin"), False: at("cw_compliance_margin")}
        super().__init__(model, servo_id, now_s, baudrate)

    @property
    def hardware_error_bits(self) -> int:
        return self._latched

    def latch_hardware_error(self, kind: str) -> None:
        if kind not in HARDWARE_ERROR_BITS:
            super().latch_hardware_error(kind)  # the error naming the kinds
        self._latched |= HARDWARE_ERROR_BITS[kind]
        self.set("torque_enable", 0)
        if kind == "overheating":
            self.temperature_c = float(self.get(self._temperature_limit_field) + 3)
        self._fresh.clear()

    def _raise_error(self, kind: str) -> None:
        # The error byte is kept here (no register); Alarm Shutdown decides the torque.
        self._latched |= HARDWARE_ERROR_BITS[kind]
        if self.shutdown_bits:
            self.set("torque_enable", 0)
        self._fresh.clear()

    def brownout(self, now_s: float) -> None:
        self._latched = 0
        super().brownout(now_s)

    def _boot(self) -> None:
        super()._boot()
        self.set("torque_limit", self.get("max_torque"))  # Max Torque is loaded at power-on

    def _wheel(self) -> bool:
        return self._cw_reader(self.regs) == 0 and self._ccw_reader(self.regs) == 0

    def _multi_turn(self) -> bool:
        top = self.model.position_ticks - 1
        return self._cw_reader(self.regs) == top and self._ccw_reader(self.regs) == top

    def _present_from_encoder(self, encoder: float) -> float:
        if self._multi_turn():
            return encoder
        return max(0.0, min(self.model.position_ticks - 1.0, encoder))

    def _encoder_from_present(self, present: float) -> float:
        return present

    def _speed_tps(self, units: int) -> float:
        return units * self.model.velocity_unit_rpm * self.model.ticks_per_rev / 60.0

    def _drive(self):
        regs = self.regs
        no_load = self.model.no_load_speed_tps
        a_max = self.model.max_accel_tps2
        if self._goal_accel_at is not None and regs[self._goal_accel_at]:
            # 8.583 deg/s² a unit (MX e-manual)
            a_max = regs[self._goal_accel_at] * 8.583 * self.model.ticks_per_rev / 360.0
        speed = self._speed_reader(regs)
        if self._wheel():
            v = min(no_load, self._speed_tps(speed & 0x3FF))
            return None, (-v if speed & 0x400 else v), no_load, a_max
        if self._p_gain_at is not None and not regs[self._p_gain_at]:
            return self.motion.position, 0.0, 0.0, a_max  # no stiffness: nothing drives it
        goal = float(self._goal_reader(regs))
        position = self.motion.position
        margin_at = self._margin_at[goal > position]  # CCW Compliance Margin when it rises
        if margin_at is not None:
            # The controller gives up within the margin: the horn stops short of the goal.
            margin = regs[margin_at]
            if abs(goal - position) <= margin:
                goal = position
            else:
                goal -= math.copysign(margin, goal - position)
        v_max = min(no_load, self._speed_tps(speed)) if speed else no_load
        return goal, 0.0, v_max, a_max

    def _value_error(self, name: str, value: int) -> int:
        if name == "goal_position":
            cw, ccw = self._cw_reader(self.regs), self._ccw_reader(self.regs)
            top = self.model.position_ticks - 1
            wheel, multi_turn = cw == ccw == 0, cw == ccw == top  # `_wheel`, `_multi_turn`
            if not wheel and not multi_turn and not cw <= value <= ccw:
                return ANGLE_LIMIT_ERROR
        return OK

    def _direct_write_error(self, address: int, data: bytes) -> int:
        if self.regs[self._lock_at] and address < self.table.eeprom_end:
            return ACCESS_ERROR
        return super()._direct_write_error(address, data)

    def _make_publishers(self):
        def sign_magnitude_10(value: float) -> int:
            # Protocol 1.0 speed and load: 0..1023 CCW, 1024..2047 CW.
            magnitude = min(1023, round(abs(value)))
            return magnitude | (0x400 if value < 0 and magnitude else 0)

        publishers = {
            "present_position": lambda: round(self._present_from_encoder(self.motion.position)),
            "present_speed": lambda: sign_magnitude_10(
                self.motion.velocity * 60.0 / self.model.ticks_per_rev
                / self.model.velocity_unit_rpm),
            "present_load": lambda: sign_magnitude_10(1023 * self.effort()),
            "present_voltage": lambda: round(10 * self._voltage_v(0.4)),
            "present_temperature": lambda: round(self.temperature_c),
            "moving": lambda: int(abs(self.motion.velocity) > 1.0),
        }
        if "realtime_tick" in self.table.by_name:  # the MX: as the X series counts it
            publishers["realtime_tick"] = lambda: int(self.t_s * 1000) % 32768
        if "current" in self.table.by_name:  # MX-64/106: 4.5 mA a unit about 2048
            publishers["current"] = lambda: 2048 + round(
                self.effort() * self.model.stall_current_ma / 4.5)
        return publishers


PROTOCOL = ProtocolUnit("dynamixel1", codec=Dynamixel1Codec, servo=Dynamixel1Servo)

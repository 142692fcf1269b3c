"""Feetech SCS protocol, servo side: the STS packets (`sim.protocols.feetech_sts`) with
every word high byte first and no SYNC_READ, and the SCS firmware (`ScsServo`).
"""

from __future__ import annotations

from sim.protocols.feetech_sts import PING, READ, SYNC_READ, FeetechCodec, FeetechServo
from sim.servo import Servo
from sim.wire import ProtocolUnit, Request, Segment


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


class ScsServo(FeetechServo):
    """Feetech SCS firmware (SCS0009, SCS15): position mode within the angle limits, PWM
    (wheel) mode when both are 0, driven open loop by Goal Time; 10 bit positions, no
    offset, no step or multi-turn mode."""

    def _multi_turn(self) -> bool:
        return False

    def _pwm(self) -> bool:
        return self._min_angle_reader(self.regs) == 0 and self._max_angle_reader(self.regs) == 0

    def _present_from_encoder(self, encoder: float) -> float:
        return max(0.0, min(self.model.position_ticks - 1.0, encoder))

    def _encoder_from_present(self, present: float) -> float:
        return present

    def _hold_goal(self) -> int:
        return round(self._present_from_encoder(self.motion.position))

    def _drive(self):
        regs = self.regs
        no_load = self.model.no_load_speed_tps
        accel = regs[self._accel_at]
        a_max = 100.0 * accel if accel else self.model.max_accel_tps2
        if self._pwm():
            duty = self.get("goal_time")
            v = no_load * (duty & 0x3FF) / 1000.0
            return None, (-v if duty & 0x400 else v), no_load, a_max
        goal = max(self._min_angle_reader(regs), min(self._max_angle_reader(regs),
                                                     self._goal_reader(regs)))
        speed = self._speed_reader(regs)
        v_max = min(no_load, float(speed)) if speed else no_load
        return float(goal), 0.0, v_max, a_max

    def _after_write(self, name: str, old: int) -> None:
        Servo._after_write(self, name, old)  # no step mode to track

    def _make_publishers(self):
        publishers = super()._make_publishers()
        del publishers["present_current"]  # the SCS has no current sensing
        return publishers


PROTOCOL = ProtocolUnit("feetech-scs", codec=ScsCodec, servo=ScsServo)

"""The real scservo_sdk against the simulated STS3215 bus, through a real pty."""

from __future__ import annotations

import pytest
import scservo_sdk as scs

from sim import SimulatedBus
from sim.protocols import feetech_sts as feetech
from tests.sim.helpers import wait_for

TORQUE, GOAL, PRESENT, MIN_ANGLE, MAX_ANGLE = 40, 42, 56, 9, 11


class Sts:
    def __init__(self, bus):
        self.bus = bus
        self.port = scs.PortHandler(bus.port)
        assert self.port.openPort()
        self.ph = scs.PacketHandler(0)


@pytest.fixture
def sts():
    with SimulatedBus("feetech-sts", {1: "STS3215", 2: "STS3215", 3: "STS3215"}) as bus:
        client = Sts(bus)
        yield client
        client.port.closePort()



def test_ping_reads_the_model_number(sts):
    assert sts.ph.ping(sts.port, 2) == (777, scs.COMM_SUCCESS, 0)
    assert sts.ph.ping(sts.port, 9)[1] == scs.COMM_RX_TIMEOUT


def test_read_write_and_motion(sts):
    ph, port = sts.ph, sts.port
    assert ph.read2ByteTxRx(port, 1, PRESENT) == (2048, scs.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1) == (scs.COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 1, GOAL, 3000) == (scs.COMM_SUCCESS, 0)
    assert wait_for(lambda: ph.read2ByteTxRx(port, 1, PRESENT)[0] == 3000
                     and sts.bus.peek(1, "moving") == 0)


def test_goal_outside_angle_limits_is_held_at_the_limit(sts):
    ph, port = sts.ph, sts.port
    ph.write2ByteTxRx(port, 1, MAX_ANGLE, 2500)
    ph.write1ByteTxRx(port, 1, TORQUE, 1)
    ph.write2ByteTxRx(port, 1, GOAL, 4000)
    assert wait_for(lambda: ph.read2ByteTxRx(port, 1, PRESENT)[0] == 2500)


def test_negative_positions_are_sign_magnitude(sts):
    ph, port = sts.ph, sts.port
    # Both angle limits 0: multi-turn position, where positions can go negative.
    ph.write2ByteTxRx(port, 2, MIN_ANGLE, 0)
    ph.write2ByteTxRx(port, 2, MAX_ANGLE, 0)
    ph.write1ByteTxRx(port, 2, TORQUE, 1)
    assert ph.write2ByteTxRx(port, 2, GOAL, scs.SCS_TOSCS(-1000, 15)) == (scs.COMM_SUCCESS, 0)
    assert sts.bus.peek(2, "goal_position") == -1000
    assert wait_for(lambda: ph.read2ByteTxRx(port, 2, PRESENT)[0] == (1000 | 0x8000), 8.0)
    assert sts.bus.peek(2, "present_position") == -1000


def test_sync_write_and_sync_read(sts):
    ph, port = sts.ph, sts.port
    for i in (1, 2, 3):
        ph.write1ByteTxRx(port, i, TORQUE, 1)
    writer = scs.GroupSyncWrite(port, ph, GOAL, 2)
    goals = {1: 1000, 2: 2000, 3: 3000}
    for i, g in goals.items():
        assert writer.addParam(i, [scs.SCS_LOBYTE(g), scs.SCS_HIBYTE(g)])
    assert writer.txPacket() == scs.COMM_SUCCESS
    reader = scs.GroupSyncRead(port, ph, PRESENT, 2)
    for i in goals:
        reader.addParam(i)

    def arrived():
        return reader.txRxPacket() == scs.COMM_SUCCESS and all(
            reader.getData(i, PRESENT, 2) == g for i, g in goals.items())
    assert wait_for(arrived)


def test_wheel_mode_turns_at_goal_speed(sts):
    ph, port = sts.ph, sts.port
    ph.write1ByteTxRx(port, 3, 33, 1)  # operating mode: wheel
    ph.write1ByteTxRx(port, 3, TORQUE, 1)
    ph.write2ByteTxRx(port, 3, 46, scs.SCS_TOSCS(-800, 15))  # goal speed, steps/s
    assert wait_for(lambda: sts.bus.peek(3, "present_speed") == -800)
    assert ph.read2ByteTxRx(port, 3, 58)[0] == (800 | 0x8000)


def test_step_mode_moves_relative(sts):
    ph, port = sts.ph, sts.port
    ph.write1ByteTxRx(port, 1, 33, 3)  # operating mode: step
    ph.write1ByteTxRx(port, 1, TORQUE, 1)
    start = sts.bus.peek(1, "present_position")
    ph.write2ByteTxRx(port, 1, GOAL, scs.SCS_TOSCS(-300, 15))
    assert wait_for(lambda: sts.bus.peek(1, "present_position") == start - 300)


def test_golden_ping_packet():
    # FF FF ID LEN INST CHK, CHK = ~(1 + 2 + 1) for a ping of ID 1.
    assert feetech.encode(1, feetech.PING) == bytes.fromhex("FF FF 01 02 01 FB")


def test_bad_checksum_gets_no_reply_and_garbage_is_skipped(sts):
    good = feetech.encode(1, feetech.READ, bytes([PRESENT, 2]))
    sts.port.writePort(good[:-1] + bytes([good[-1] ^ 0xFF]))
    sts.port.setPacketTimeout(8)
    assert sts.ph.rxPacket(sts.port)[1] == scs.COMM_RX_TIMEOUT
    assert sts.bus.stats()["checksum_errors"] == 1
    sts.port.writePort(bytes.fromhex("00 FF 13 FF"))
    assert sts.ph.read2ByteTxRx(sts.port, 1, PRESENT) == (2048, scs.COMM_SUCCESS, 0)


def test_reg_write_waits_for_action(sts):
    ph, port = sts.ph, sts.port
    assert ph.regWriteTxRx(port, 2, 48, 2, [100, 0]) == (scs.COMM_SUCCESS, 0)  # torque limit
    assert ph.read2ByteTxRx(port, 2, 48)[0] == 1000
    assert ph.action(port, scs.BROADCAST_ID) == scs.COMM_SUCCESS
    assert wait_for(lambda: ph.read2ByteTxRx(port, 2, 48)[0] == 100)


def test_response_status_level_zero_answers_only_reads_and_pings(sts):
    ph, port = sts.ph, sts.port
    # Level 0 applies at once: not even this write is acknowledged.
    assert ph.write1ByteTxRx(port, 3, 8, 0)[0] == scs.COMM_RX_TIMEOUT
    assert ph.write1ByteTxRx(port, 3, 40, 1)[0] == scs.COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 3, 40) == (1, scs.COMM_SUCCESS, 0)


def test_sync_read_stops_at_a_silent_servo(sts):
    sts.bus.inject("absent", 2)
    reader = scs.GroupSyncRead(sts.port, sts.ph, PRESENT, 2)
    for i in (1, 2, 3):
        reader.addParam(i)
    assert reader.txRxPacket() == scs.COMM_RX_TIMEOUT


def test_id_change_is_acknowledged_then_the_servo_answers_to_the_new_id(sts):
    ph, port = sts.ph, sts.port
    assert ph.write1ByteTxRx(port, 3, 5, 9) == (scs.COMM_SUCCESS, 0)
    assert ph.ping(port, 9)[:2] == (777, scs.COMM_SUCCESS)
    assert ph.ping(port, 3)[1] == scs.COMM_RX_TIMEOUT


def test_torque_enable_128_makes_the_present_position_the_middle(sts):
    # Feetech STS memory table, Torque Enable (40): writing 128 calibrates the present
    # position to the middle, 2048, through the Homing Offset (31) (FTServo's CalibrationOfs;
    # LeRobot's half-turn homing); the torque is left as it was.
    ph, port, bus = sts.ph, sts.port, sts.bus
    bus.hand_move(1, 3000)
    assert ph.write1ByteTxRx(port, 1, TORQUE, 128) == (scs.COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 1, PRESENT) == (2048, scs.COMM_SUCCESS, 0)
    assert bus.peek(1, "homing_offset") == 952
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 0
    bus.inject("brownout", 1)  # kept in EEPROM (Lock 0)
    assert ph.read2ByteTxRx(port, 1, PRESENT)[0] == 2048
    assert ph.write1ByteTxRx(port, 1, TORQUE, 7)[0] == scs.COMM_SUCCESS  # other values: ignored
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 0


def test_reads_past_address_70_are_answered(sts):
    # Feetech STS memory table: the factory area lies past Present Current (69); a read
    # there is answered like any other (LeRobot reads Maximum_Acceleration at 85).
    ph, port = sts.ph, sts.port
    assert ph.read1ByteTxRx(port, 1, 85) == (254, scs.COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 1, 71)[1:] == (scs.COMM_SUCCESS, 0)
    assert ph.readTxRx(port, 1, 56, 40)[1] == scs.COMM_SUCCESS  # 56..95 in one read

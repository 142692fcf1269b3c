"""The real scservo_sdk, with the SCS byte order (PacketHandler(1): SCS_END = 1), against
the simulated SCS0009 / SCS15 bus through a real pty."""

from __future__ import annotations

import pytest
import scservo_sdk as scs

from sim import SimulatedBus
from sim.protocols import feetech_sts as feetech
from sim.server import BusServer
from tests.sim.helpers import wait_for

MIN_ANGLE, MAX_ANGLE, TORQUE, GOAL, GOAL_TIME, LOCK, PRESENT = 9, 11, 40, 42, 44, 48, 56


@pytest.fixture
def client():
    with SimulatedBus("feetech-scs", {1: "SCS0009", 2: "SCS15", 3: "SCS0009"}) as bus:
        port = scs.PortHandler(bus.port)
        assert port.openPort()
        ph = scs.PacketHandler(1)  # SCS: words high byte first, for every handler
        yield bus, port, ph
        port.closePort()
        scs.PacketHandler(0)  # the module-global byte order back to the STS's


def test_ping_and_words_are_high_byte_first(client):
    _, port, ph = client
    assert ph.ping(port, 1) == (1284, scs.COMM_SUCCESS, 0)
    assert ph.ping(port, 2) == (1285, scs.COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 1, PRESENT) == (512, scs.COMM_SUCCESS, 0)
    data, _, _ = ph.readTxRx(port, 1, PRESENT, 2)
    assert data == [0x02, 0x00]  # 512, big-endian


def test_position_mode_moves_within_the_angle_limits(client):
    bus, port, ph = client
    assert ph.write2ByteTxRx(port, 1, MAX_ANGLE, 700) == (scs.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1) == (scs.COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 1, GOAL, 900) == (scs.COMM_SUCCESS, 0)
    assert wait_for(lambda: ph.read2ByteTxRx(port, 1, PRESENT)[0] == 700)
    ph.write2ByteTxRx(port, 1, GOAL, 300)
    assert wait_for(lambda: bus.peek(1, "present_position") == 300)


def test_angle_limits_0_0_are_pwm_mode_driven_by_goal_time(client):
    bus, port, ph = client
    ph.write2ByteTxRx(port, 2, MIN_ANGLE, 0)
    ph.write2ByteTxRx(port, 2, MAX_ANGLE, 0)
    ph.write1ByteTxRx(port, 2, TORQUE, 1)
    ph.write2ByteTxRx(port, 2, GOAL_TIME, 500)
    assert wait_for(lambda: bus.peek(2, "present_position") > 600)


def test_sync_write_moves_several_but_sync_read_gets_no_answer(client):
    bus, port, ph = client
    for i in (1, 3):
        ph.write1ByteTxRx(port, i, TORQUE, 1)
    writer = scs.GroupSyncWrite(port, ph, GOAL, 2)
    writer.addParam(1, [0x01, 0x90])  # 400
    writer.addParam(3, [0x02, 0x58])  # 600
    assert writer.txPacket() == scs.COMM_SUCCESS
    assert wait_for(lambda: (bus.peek(1, "present_position"),
                             bus.peek(3, "present_position")) == (400, 600))
    assert ph.syncReadTx(port, PRESENT, 2, [1, 3], 2) == scs.COMM_SUCCESS
    assert ph.rxPacket(port)[1] == scs.COMM_RX_TIMEOUT


def test_lock_keeps_eeprom_writes_out_of_a_power_cycle(client):
    bus, port, ph = client
    ph.write1ByteTxRx(port, 1, LOCK, 1)
    ph.write2ByteTxRx(port, 1, MAX_ANGLE, 800)
    assert bus.peek(1, "max_angle_limit") == 800
    bus.inject("brownout", 1)
    assert bus.peek(1, "max_angle_limit") == 1023


def test_an_overload_is_in_every_status_byte(client):
    bus, port, ph = client
    ph.write1ByteTxRx(port, 3, TORQUE, 1)
    bus.inject("overload", 3)
    assert ph.read1ByteTxRx(port, 3, TORQUE) == (0, scs.COMM_SUCCESS, 0x20)


def test_golden_write_is_big_endian_on_the_wire():
    # Goal Position 1000 (0x03E8) to ID 1: FF FF 01 05 03 2A 03 E8 E1, high byte first.
    packet = feetech.encode(1, feetech.WRITE, bytes([GOAL, 0x03, 0xE8]))
    assert packet == bytes.fromhex("FFFF0105032A03E8E1")
    server = BusServer("feetech-scs", {1: "SCS0009"}, 1_000_000, clock=lambda: 0.0)
    server.receive(packet, 0.0)
    assert server.servo(1).get("goal_position") == 1000

"""Injected faults, seen through the real SDKs as they would be on hardware."""

from __future__ import annotations

import termios
import time

import pytest
import scservo_sdk as scs
import serial
from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, GroupSyncRead

from sim import SimulatedBus
from sim.protocols.dynamixel2 import ALERT
from tests.sim.helpers import wait_for

TORQUE, GOAL, PRESENT = 64, 116, 132
STS_PRESENT = 56


def test_absent_servo_times_out_until_cleared(dxl_bus):
    dxl_bus.bus.inject("absent", 2)
    assert dxl_bus.ph.ping(dxl_bus.port, 2)[1] == COMM_RX_TIMEOUT
    assert dxl_bus.ph.ping(dxl_bus.port, 1)[1] == COMM_SUCCESS
    dxl_bus.bus.clear_faults(2)
    assert dxl_bus.ph.ping(dxl_bus.port, 2)[1] == COMM_SUCCESS


def test_absent_servo_breaks_a_sync_read(dxl_bus):
    dxl_bus.bus.inject("absent", 2)
    reader = GroupSyncRead(dxl_bus.port, dxl_bus.ph, PRESENT, 4)
    for i in (1, 2, 3):
        reader.addParam(i)
    assert reader.txRxPacket() == COMM_RX_TIMEOUT


def test_whole_bus_absent(dxl_bus):
    dxl_bus.bus.inject("absent")
    found, result = dxl_bus.ph.broadcastPing(dxl_bus.port)
    assert (found, result) == ({}, COMM_RX_TIMEOUT)


def test_corrupt_reply_is_a_corrupt_packet(dxl_bus):
    dxl_bus.bus.inject("corrupt_reply", 1)
    assert dxl_bus.ph.read4ByteTxRx(dxl_bus.port, 1, PRESENT)[1] == COMM_RX_CORRUPT


def test_delayed_reply_is_late_or_a_timeout(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    dxl_bus.bus.inject("delay_reply", 1, delay_s=0.01)
    start = time.perf_counter()
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    assert time.perf_counter() - start >= 0.01
    # Beyond the SDK's packet timeout (202 ms here, see conftest) the reply is too late.
    dxl_bus.bus.inject("delay_reply", 1, delay_s=0.4)
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT


def test_hardware_error_latches_alert_and_drops_torque_until_reboot(dxl_bus):
    ph, port, bus = dxl_bus.ph, dxl_bus.port, dxl_bus.bus
    ph.write1ByteTxRx(port, 1, TORQUE, 1)
    bus.inject("hardware_error", 1, kind="overload")
    value, result, error = ph.read1ByteTxRx(port, 1, 70)
    assert (value, result, error) == (0x20, COMM_SUCCESS, ALERT)
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 0
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, ALERT)
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 0  # shutdown holds
    bus.clear_faults(1)
    assert bus.peek(1, "hardware_error_status") == 0x20  # only a reboot clears it
    assert ph.reboot(port, 1)[0] == COMM_SUCCESS
    # Silent while it restarts (sim.servo.REBOOT_S), as a real servo is.
    assert ph.ping(port, 1)[1] != COMM_SUCCESS
    assert wait_for(lambda: ph.read1ByteTxRx(port, 1, 70) == (0, COMM_SUCCESS, 0))


@pytest.mark.parametrize(("kind", "field", "check"), [
    ("overheating", "present_temperature", lambda value, s: value > s["temperature_limit"]),
    ("input_voltage", "present_input_voltage", lambda value, s: value < s["min_voltage_limit"]),
])
def test_hardware_error_shows_in_the_sensors(dxl_bus, kind, field, check):
    bus = dxl_bus.bus
    bus.inject("hardware_error", 2, kind=kind)
    limits = {name: bus.peek(2, name) for name in ("temperature_limit", "min_voltage_limit")}
    assert check(bus.peek(2, field), limits)


def test_brownout_resets_ram_and_keeps_eeprom(dxl_bus):
    ph, port, bus = dxl_bus.ph, dxl_bus.port, dxl_bus.bus
    ph.write1ByteTxRx(port, 1, 9, 0)  # return delay (EEPROM)
    ph.write1ByteTxRx(port, 1, 65, 1)  # LED (RAM)
    ph.write1ByteTxRx(port, 1, TORQUE, 1)
    ph.write4ByteTxRx(port, 1, GOAL, 2500)
    time.sleep(0.05)
    bus.inject("brownout", 1)
    assert ph.read1ByteTxRx(port, 1, 9)[0] == 0
    assert ph.read1ByteTxRx(port, 1, 65)[0] == 0
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 0
    present = ph.read4ByteTxRx(port, 1, PRESENT)[0]
    assert ph.read4ByteTxRx(port, 1, GOAL)[0] == present  # boots holding where it is


def test_vanished_port_errors_out_in_the_sdk(dxl_bus):
    dxl_bus.bus.inject("vanish_port")
    with pytest.raises((termios.error, serial.SerialException, OSError)):
        dxl_bus.ph.ping(dxl_bus.port, 1)


def test_fault_arguments_are_checked(dxl_bus):
    with pytest.raises(ValueError, match="unknown fault 'melt'"):
        dxl_bus.bus.inject("melt", 1)
    with pytest.raises(ValueError, match="takes parameters"):
        dxl_bus.bus.inject("hardware_error", 1)
    with pytest.raises(ValueError, match="unknown hardware error kind 'fire'"):
        dxl_bus.bus.inject("hardware_error", 1, kind="fire")
    with pytest.raises(KeyError, match="no simulated servo with id 9"):
        dxl_bus.bus.inject("absent", 9)
    with pytest.raises(ValueError, match="whole bus"):
        dxl_bus.bus.inject("vanish_port", 1)


def test_feetech_faults_show_in_the_error_byte_and_as_timeouts():
    with SimulatedBus("feetech-sts", {1: "STS3215", 2: "STS3215"}) as bus:
        port = scs.PortHandler(bus.port)
        assert port.openPort()
        ph = scs.PacketHandler(0)
        bus.inject("hardware_error", 1, kind="overheating")
        assert ph.read2ByteTxRx(port, 1, STS_PRESENT)[2] == 0x04  # the error byte
        bus.inject("absent", 2)
        assert ph.ping(port, 2)[1] == scs.COMM_RX_TIMEOUT
        bus.clear_faults()
        bus.inject("corrupt_reply", 2)
        assert ph.read2ByteTxRx(port, 2, STS_PRESENT)[1] == scs.COMM_RX_CORRUPT
        port.closePort()


def test_blocked_servo_reports_full_load(dxl_bus):
    ph, port, bus = dxl_bus.ph, dxl_bus.port, dxl_bus.bus
    ph.write1ByteTxRx(port, 1, TORQUE, 1)
    bus.inject("blocked", 1)
    ph.write4ByteTxRx(port, 1, GOAL, 1000)
    time.sleep(0.1)
    load = ph.read2ByteTxRx(port, 1, 126)[0]  # present load, two's complement
    assert load == (-1000) & 0xFFFF
    assert ph.read4ByteTxRx(port, 1, PRESENT)[0] == 2048
    bus.clear_faults(1)
    assert wait_for(lambda: ph.read4ByteTxRx(port, 1, PRESENT)[0] == 1000)



def test_two_servos_on_one_id_collide_like_on_a_real_bus(dxl_bus):
    ph, port, bus = dxl_bus.ph, dxl_bus.port, dxl_bus.bus
    assert ph.write1ByteTxRx(port, 3, 7, 1) == (COMM_SUCCESS, 0)  # servo 3 becomes a second 1
    assert ph.ping(port, 1)[1] != COMM_SUCCESS  # both answer at once: garbage
    assert ph.ping(port, 2)[1] == COMM_SUCCESS
    with pytest.raises(ValueError, match="2 simulated servos share id 1"):
        bus.peek(1, "id")

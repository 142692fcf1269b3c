"""Status error bytes, instruction edge cases and framing, as the real SDK sees them."""

from __future__ import annotations

import struct
import time

import pytest
from dynamixel_sdk import COMM_SUCCESS

from sim import servo as sv
from sim.protocols import dynamixel2 as dx
from tests.sim.helpers import wait_for

TORQUE, GOAL, PRESENT = 64, 116, 132


def _raw_exchange(client, packet: bytes):
    """Send hand-made bytes, then let the SDK receive and check the status packet."""
    client.port.clearPort()
    client.port.writePort(packet)
    client.port.setPacketTimeout(11)
    return client.ph.rxPacket(client.port, False)


@pytest.mark.parametrize(("packet", "golden"), [
    # Protocol 2.0 e-manual examples: ping, its status, read present position, write goal 512.
    (dx.encode(1, dx.PING), "FF FF FD 00 01 03 00 01 19 4E"),
    (dx.encode_status(1, 0, bytes.fromhex("06 04 26")), "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D"),
    (dx.encode(1, dx.READ, struct.pack("<HH", 132, 4)), "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"),
    (dx.encode(1, dx.WRITE, bytes.fromhex("74 00 00 02 00 00")),
     "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89"),
    # ROBOTIS forum: torque on, for ID 1 and broadcast.
    (dx.encode(1, dx.WRITE, bytes.fromhex("40 00 01")), "FF FF FD 00 01 06 00 03 40 00 01 DB 66"),
    (dx.encode(0xFE, dx.WRITE, bytes.fromhex("40 00 01")), "FF FF FD 00 FE 06 00 03 40 00 01 2B 96"),
])
def test_golden_packets(packet, golden):
    assert packet == bytes.fromhex(golden)


def test_parser_reads_the_golden_ping_and_skips_garbage():
    parser = dx.Parser()
    found = parser.feed(bytes.fromhex("00 FF 12 FF FF FD 00 01 03 00 01 19 4E"), 0.0)
    assert [(r.servo_id, r.instruction, r.params, r.checksum_ok) for r in found] == [
        (1, dx.PING, b"", True)]
    assert parser.garbage_bytes == 3


def test_stuffing_round_trip():
    params = bytes.fromhex("14 00 FF FF FD FF")
    packet = dx.encode(1, dx.WRITE, params)
    assert b"\xff\xff\xfd\xfd" in packet
    (request,) = dx.Parser().feed(packet, 0.0)
    assert request.params == params and request.checksum_ok


def test_parameter_containing_header_bytes_is_stuffed_both_ways(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    # Homing offset -131073 is FF FF FD FF little-endian: stuffed in the write and the reply.
    assert ph.write4ByteTxRx(port, 1, 20, -131073 & 0xFFFFFFFF) == (COMM_SUCCESS, 0)
    assert dxl_bus.bus.peek(1, "homing_offset") == -131073
    value, result, error = ph.read4ByteTxRx(port, 1, 20)
    assert (value, result, error) == (-131073 & 0xFFFFFFFF, COMM_SUCCESS, 0)


def test_write_to_read_only_field_is_access_error(dxl_bus):
    assert dxl_bus.ph.write4ByteTxRx(dxl_bus.port, 1, PRESENT, 5) == (COMM_SUCCESS, sv.ACCESS_ERROR)


def test_eeprom_write_with_torque_on_is_access_error(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    ph.write1ByteTxRx(port, 1, TORQUE, 1)
    assert ph.write1ByteTxRx(port, 1, 11, 1) == (COMM_SUCCESS, sv.ACCESS_ERROR)
    assert dxl_bus.bus.peek(1, "operating_mode") == 3
    ph.write1ByteTxRx(port, 1, TORQUE, 0)
    assert ph.write1ByteTxRx(port, 1, 11, 1) == (COMM_SUCCESS, 0)


def test_value_out_of_range_is_data_range_error(dxl_bus):
    assert dxl_bus.ph.write1ByteTxRx(dxl_bus.port, 1, TORQUE, 2) == (COMM_SUCCESS,
                                                                      sv.DATA_RANGE_ERROR)
    # XL430 has no current-based modes.
    assert dxl_bus.ph.write1ByteTxRx(dxl_bus.port, 1, 11, 5) == (COMM_SUCCESS, sv.DATA_RANGE_ERROR)


def test_goal_beyond_position_limits_is_data_limit_error(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    ph.write4ByteTxRx(port, 1, 48, 3000)  # max position limit
    assert ph.write4ByteTxRx(port, 1, GOAL, 3500) == (COMM_SUCCESS, sv.DATA_LIMIT_ERROR)
    assert dxl_bus.bus.peek(1, "goal_position") == 2048


def test_partial_field_write_is_data_length_error(dxl_bus):
    assert dxl_bus.ph.write2ByteTxRx(dxl_bus.port, 1, GOAL, 100) == (COMM_SUCCESS,
                                                                      sv.DATA_LENGTH_ERROR)


def test_unknown_instruction_is_instruction_error(dxl_bus):
    packet, result = _raw_exchange(dxl_bus, dx.encode(2, 0x77))
    assert result == COMM_SUCCESS and packet[8] == sv.INSTRUCTION_ERROR


def test_action_without_reg_write_is_instruction_error(dxl_bus):
    packet, result = _raw_exchange(dxl_bus, dx.encode(2, dx.ACTION))
    assert result == COMM_SUCCESS and packet[8] == sv.INSTRUCTION_ERROR


def test_bad_crc_is_answered_with_crc_error(dxl_bus):
    good = dx.encode(1, dx.READ, struct.pack("<HH", PRESENT, 4))
    packet, result = _raw_exchange(dxl_bus, good[:-1] + bytes([good[-1] ^ 0xFF]))
    assert result == COMM_SUCCESS and packet[8] == sv.CRC_ERROR
    assert dxl_bus.bus.stats()["checksum_errors"] == 1


def test_garbage_between_packets_is_skipped(dxl_bus):
    dxl_bus.port.writePort(bytes.fromhex("FF FF 00 13 37 FF FD"))
    number, result, error = dxl_bus.ph.ping(dxl_bus.port, 1)
    assert (number, result, error) == (1060, COMM_SUCCESS, 0)


def test_truncated_packet_is_forgotten_after_an_idle_gap(dxl_bus):
    dxl_bus.port.writePort(dx.encode(1, dx.PING)[:6])
    time.sleep(0.05)
    assert dxl_bus.ph.ping(dxl_bus.port, 1)[1] == COMM_SUCCESS


def test_reg_write_waits_for_action(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    assert ph.regWriteTxRx(port, 2, 65, 1, [1]) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 65)[0] == 0
    assert ph.read1ByteTxRx(port, 2, 69)[0] == 1  # registered instruction
    assert ph.action(port, 254) == COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 2, 65)[0] == 1
    assert ph.read1ByteTxRx(port, 2, 69)[0] == 0


def test_status_return_level_zero_answers_only_ping(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    ph.write1ByteTxRx(port, 3, 68, 0)
    assert ph.read1ByteTxRx(port, 3, 65)[1] != COMM_SUCCESS
    assert ph.ping(port, 3)[1] == COMM_SUCCESS
    assert dxl_bus.bus.peek(3, "status_return_level") == 0


def test_factory_reset_keeps_id_and_baud_with_option_2(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    ph.write1ByteTxRx(port, 2, 9, 0)  # return delay time
    assert ph.factoryReset(port, 2, 0x02) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 9) == (250, COMM_SUCCESS, 0)


def test_factory_reset_option_1_returns_to_the_default_57600_baud(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    assert ph.factoryReset(port, 2, 0x01) == (COMM_SUCCESS, 0)
    assert ph.ping(port, 2)[1] != COMM_SUCCESS
    assert port.setBaudRate(57_600)
    assert ph.ping(port, 2)[:2] == (1020, COMM_SUCCESS)


def test_write_to_id_readdresses_the_servo(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    assert ph.write1ByteTxRx(port, 3, 7, 9) == (COMM_SUCCESS, 0)
    assert ph.ping(port, 9)[0] == 1200
    assert ph.ping(port, 3)[1] != COMM_SUCCESS


def test_drive_mode_reverse_and_homing_offset_map_positions(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    ph.write4ByteTxRx(port, 2, 20, 100)  # homing offset: present = raw + 100
    assert ph.read4ByteTxRx(port, 2, PRESENT)[0] == 2148
    ph.write1ByteTxRx(port, 2, 10, 1)  # reverse: raw = 4096 - encoder
    assert ph.read4ByteTxRx(port, 2, PRESENT)[0] == 2148
    dxl_bus.bus.hand_move(2, 2248)  # one hundred ticks "up" in the reversed frame
    ph.write1ByteTxRx(port, 2, 10, 0)
    assert ph.read4ByteTxRx(port, 2, PRESENT)[0] == 2048


def test_servo_answers_only_at_its_own_baud_rate(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    assert port.setBaudRate(57_600)
    assert ph.ping(port, 1)[1] != COMM_SUCCESS  # the bus runs at 1 Mbps
    assert port.setBaudRate(1_000_000)
    assert ph.write1ByteTxRx(port, 1, 8, 4) == (COMM_SUCCESS, 0)  # servo 1 → 2 Mbps
    assert ph.ping(port, 1)[1] != COMM_SUCCESS
    assert port.setBaudRate(2_000_000)
    assert ph.ping(port, 1)[:2] == (1060, COMM_SUCCESS)
    assert ph.ping(port, 2)[1] != COMM_SUCCESS


def test_clear_multi_turn_folds_the_position_into_one_turn(dxl_bus):
    # e-manual, Protocol 2.0 Clear (0x10): the multi-turn clear works only while the horn
    # is stopped (Result Fail while moving); torque on or off does not matter. The goal
    # drops the same turns, so the horn holding with torque on does not head back to 9000.
    ph, port, bus = dxl_bus.ph, dxl_bus.port, dxl_bus.bus
    ph.write1ByteTxRx(port, 2, 11, 4)  # extended position
    bus.hand_move(2, 9000)
    ph.write1ByteTxRx(port, 2, TORQUE, 1)
    assert ph.write4ByteTxRx(port, 2, GOAL, 20000) == (COMM_SUCCESS, 0)
    assert wait_for(lambda: ph.read1ByteTxRx(port, 2, 122)[0] == 1)
    assert ph.clearMultiTurn(port, 2) == (COMM_SUCCESS, sv.RESULT_FAIL)  # not while moving
    assert ph.write4ByteTxRx(port, 2, GOAL, 9000) == (COMM_SUCCESS, 0)
    assert wait_for(lambda: ph.read4ByteTxRx(port, 2, PRESENT)[0] == 9000)
    assert wait_for(lambda: ph.read1ByteTxRx(port, 2, 122)[0] == 0)
    assert ph.clearMultiTurn(port, 2) == (COMM_SUCCESS, 0)  # holding still, torque on
    assert ph.read4ByteTxRx(port, 2, PRESENT)[0] == 9000 % 4096
    assert ph.read4ByteTxRx(port, 2, GOAL)[0] == 9000 % 4096
    time.sleep(0.2)  # the old goal would have had it a turn and more away by now
    assert ph.read4ByteTxRx(port, 2, PRESENT)[0] == 9000 % 4096


def test_broadcast_clear_clears_every_stopped_servo(dxl_bus):
    ph, port, bus = dxl_bus.ph, dxl_bus.port, dxl_bus.bus
    for sid in (1, 2):
        ph.write1ByteTxRx(port, sid, 11, 4)
        bus.hand_move(sid, 9000 + sid)
    dxl_bus.port.writePort(dx.encode(dx.BROADCAST_ID, dx.CLEAR, dx._CLEAR_MULTI_TURN))
    assert wait_for(lambda: bus.peek(1, "present_position") == 9001 % 4096)
    assert bus.peek(2, "present_position") == 9002 % 4096


def test_bus_watchdog_fires_on_a_silent_bus(dxl_bus):
    ph, port = dxl_bus.ph, dxl_bus.port
    ph.write1ByteTxRx(port, 1, TORQUE, 1)
    assert ph.write1ByteTxRx(port, 1, 98, 2) == (COMM_SUCCESS, 0)  # 40 ms
    time.sleep(0.2)
    assert ph.read1ByteTxRx(port, 1, 98) == (255, COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, GOAL, 2100) == (COMM_SUCCESS, sv.DATA_RANGE_ERROR)

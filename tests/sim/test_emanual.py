"""Behaviours the ROBOTIS e-manual (Protocol 2.0 instructions; XL430-W250, XM430-W350 and
XL330-M288 control tables) and Feetech's STS memory table describe, each test citing the
rule it follows. Through the real SDK over the pty where the SDK has the instruction; raw
bytes into an in-process `BusServer` (its clock injected, so minutes cost nothing) where it
does not."""

from __future__ import annotations

import struct

import pytest
from dynamixel_sdk import COMM_SUCCESS

from sim import servo as sv
from sim.protocols import dynamixel2 as dx
from sim.server import BusServer
from sim.tables import MODELS
from tests.sim.helpers import wait_for

TORQUE, GOAL, PRESENT = 64, 116, 132


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def dxl_server(servos=None) -> tuple[BusServer, Clock]:
    clock = Clock()
    servos = servos or {1: "XL430-W250", 2: "XM430-W350", 3: "XL330-M288"}
    return BusServer("dynamixel2", servos, 1_000_000, clock=clock), clock


def exchange(server: BusServer, clock: Clock, packet: bytes, wait_s: float = 0.01
             ) -> list[tuple[int, int, bytes]]:
    """Send `packet` at the clock's time; the status packets due within `wait_s`, as
    (id, error, params)."""
    server.receive(packet, clock.t)
    clock.t += wait_s
    data = b"".join(server.due(clock.t))
    out = []
    while data:
        k = data.index(dx.HEADER)
        length = data[k + 5] | data[k + 6] << 8
        packet, data = data[k:k + 7 + length], data[k + 7 + length:]
        assert dx.crc16(packet[:-2]) == struct.unpack("<H", packet[-2:])[0]
        out.append((packet[4], packet[8], dx.unstuff(packet[9:-2])))
    return out


def write(server, clock, sid, address, data: bytes):
    return exchange(server, clock, dx.encode(sid, dx.WRITE, struct.pack("<H", address) + data))


def read(server, clock, sid, address, length):
    return exchange(server, clock, dx.encode(sid, dx.READ, struct.pack("<HH", address, length)))


# --- 1. Control Table Backup (0x20) and Backup Ready (147) ----------------------------------
def test_control_table_backup_stores_and_restores():
    # e-manual, Protocol 2.0 "Control Table Backup (0x20)": parameter 0x01 + "CTRL" stores,
    # 0x02 + "CTRL" restores; Backup Ready (147) reads 1 once a backup is stored.
    server, clock = dxl_server()
    assert read(server, clock, 1, 147, 1) == [(1, 0, b"\x00")]
    assert write(server, clock, 1, 9, b"\x05") == [(1, 0, b"")]  # Return Delay Time 5
    assert exchange(server, clock, dx.encode(1, dx.CONTROL_TABLE_BACKUP, b"\x01CTRL")) == [
        (1, 0, b"")]
    assert read(server, clock, 1, 147, 1) == [(1, 0, b"\x01")]
    assert write(server, clock, 1, 9, b"\x64") == [(1, 0, b"")]
    assert exchange(server, clock, dx.encode(1, dx.CONTROL_TABLE_BACKUP, b"\x02CTRL")) == [
        (1, 0, b"")]
    assert server.servo(1).get("return_delay_time") == 5
    server.servo(1).reboot(clock.t)  # the backup survives a reboot
    clock.t += sv.REBOOT_S
    assert read(server, clock, 1, 147, 1) == [(1, 0, b"\x01")]


def test_control_table_backup_refused_with_torque_on_or_a_bad_key():
    server, clock = dxl_server()
    write(server, clock, 1, TORQUE, b"\x01")
    assert exchange(server, clock, dx.encode(1, dx.CONTROL_TABLE_BACKUP, b"\x01CTRL")) == [
        (1, sv.RESULT_FAIL, b"")]
    assert exchange(server, clock, dx.encode(2, dx.CONTROL_TABLE_BACKUP, b"\x02CTRL")) == [
        (2, sv.RESULT_FAIL, b"")]  # nothing stored yet
    assert exchange(server, clock, dx.encode(2, dx.CONTROL_TABLE_BACKUP, b"\x01CTRX")) == [
        (2, sv.DATA_RANGE_ERROR, b"")]


# --- 3. broadcast Factory Reset --------------------------------------------------------------
@pytest.mark.parametrize(("option", "reset"), [(0x01, True), (0x02, True), (0xFF, False)])
def test_broadcast_factory_reset(option, reset):
    # e-manual, Protocol 2.0 "Factory Reset (0x06)": with the broadcast ID and option 0xFF
    # the reset is not performed; 0x01 (keep ID) and 0x02 (keep ID and baud) are, silently.
    server, clock = dxl_server()
    for sid in (1, 2):
        write(server, clock, sid, 9, b"\x07")
    assert exchange(server, clock, dx.encode(dx.BROADCAST_ID, dx.FACTORY_RESET,
                                             bytes([option]))) == []
    for sid in (1, 2):
        assert server.servo(sid).get("return_delay_time") == (250 if reset else 7)


# --- 2. broadcast Clear ----------------------------------------------------------------------
def test_broadcast_clear_gets_no_reply_and_clears():
    server, clock = dxl_server()
    for sid in (1, 2):
        write(server, clock, sid, 11, b"\x04")
        server.servo(sid).hand_move(5000, clock.t)
    assert exchange(server, clock, dx.encode(dx.BROADCAST_ID, dx.CLEAR,
                                             dx._CLEAR_MULTI_TURN)) == []
    assert read(server, clock, 2, PRESENT, 4) == [(2, 0, struct.pack("<i", 5000 - 4096))]


# --- 4. undefined addresses ------------------------------------------------------------------
@pytest.mark.parametrize("address", [14, 16, 28, 56, 66, 72, 92, 148, 160])
def test_write_to_an_undefined_address_is_an_access_error(dxl_bus, address):
    # e-manual control tables: these addresses hold no field on the XL430-W250; the
    # firmware answers Access Error (0x07) and stores nothing.
    ph, port = dxl_bus.ph, dxl_bus.port
    assert ph.write1ByteTxRx(port, 1, address, 9) == (COMM_SUCCESS, sv.ACCESS_ERROR)
    assert ph.read1ByteTxRx(port, 1, address) == (0, COMM_SUCCESS, 0)


def test_a_field_one_model_lacks_is_not_ram_on_it(dxl_bus):
    # Goal Current (102) is on the XM430-W350 and XL330-M288, not the XL430-W250.
    ph, port = dxl_bus.ph, dxl_bus.port
    assert ph.write2ByteTxRx(port, 1, 102, 100) == (COMM_SUCCESS, sv.ACCESS_ERROR)
    assert ph.write2ByteTxRx(port, 2, 102, 100) == (COMM_SUCCESS, 0)


# --- 5. defaults -----------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "gains"), [
    # e-manual RAM tables: Velocity I, Velocity P, Position D, Position I, Position P.
    ("XL430-W250", (1000, 100, 4000, 0, 640)),
    ("XM430-W350", (1920, 100, 0, 0, 800)),
    ("XL330-M288", (1600, 180, 0, 0, 400)),
])
def test_gain_defaults_follow_the_e_manual(name, gains):
    table = MODELS[name].table
    assert tuple(table[f].default for f in ("velocity_i_gain", "velocity_p_gain",
                                            "position_d_gain", "position_i_gain",
                                            "position_p_gain")) == gains


def test_xl430_position_d_gain_reads_4000(dxl_bus):
    assert dxl_bus.ph.read2ByteTxRx(dxl_bus.port, 1, 80) == (4000, COMM_SUCCESS, 0)


# --- 6. Secondary ID -------------------------------------------------------------------------
def test_secondary_id_range_is_0_to_252(dxl_bus):
    # e-manual, Secondary(Shadow) ID (12): range 0 ~ 252, initial 255 (off).
    ph, port = dxl_bus.ph, dxl_bus.port
    assert ph.read1ByteTxRx(port, 1, 12) == (255, COMM_SUCCESS, 0)
    for value in (253, 254, 255):
        assert ph.write1ByteTxRx(port, 1, 12, value) == (COMM_SUCCESS, sv.DATA_RANGE_ERROR)
    assert ph.write1ByteTxRx(port, 1, 12, 252) == (COMM_SUCCESS, 0)


# --- 12. Bulk Read naming an id twice --------------------------------------------------------
def test_bulk_read_processes_only_the_first_of_a_repeated_id():
    # e-manual, Protocol 2.0 Bulk Read: an ID designated more than once is processed only
    # for its first parameters.
    server, clock = dxl_server()
    params = struct.pack("<BHH", 1, PRESENT, 4) + struct.pack("<BHH", 2, 7, 1)
    params += struct.pack("<BHH", 1, 7, 1)
    replies = exchange(server, clock, dx.encode(dx.BROADCAST_ID, dx.BULK_READ, params))
    assert [(sid, len(data)) for sid, _, data in replies] == [(1, 4), (2, 1)]


# --- 7. Drive Mode bit 3 ---------------------------------------------------------------------
def test_torque_on_by_goal_update(dxl_bus):
    # e-manual, Drive Mode (10) bit 3 "Torque On by Goal Update": with it set, writing a
    # goal while Torque Enable is 0 turns the torque on and the horn moves to the goal.
    ph, port = dxl_bus.ph, dxl_bus.port
    assert ph.write4ByteTxRx(port, 1, GOAL, 1000) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 0  # bit 3 clear: nothing happens
    assert ph.write1ByteTxRx(port, 1, 10, 0x08) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, GOAL, 1000) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 1
    assert wait_for(lambda: ph.read4ByteTxRx(port, 1, PRESENT)[0] == 1000)


# --- 8. Present PWM in PWM mode --------------------------------------------------------------
def test_present_pwm_follows_goal_pwm_in_pwm_mode(dxl_bus):
    # e-manual, Present PWM (124): the PWM applied; in PWM Control Mode (16) that is Goal PWM.
    ph, port = dxl_bus.ph, dxl_bus.port
    assert ph.write1ByteTxRx(port, 2, 11, 16) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 2, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 2, 100, -300 & 0xFFFF) == (COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 2, 124)[0] == -300 & 0xFFFF
    assert ph.write1ByteTxRx(port, 2, TORQUE, 0) == (COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 2, 124)[0] == 0


# --- 9. the Shutdown mask --------------------------------------------------------------------
def test_an_error_outside_the_shutdown_mask_reports_but_keeps_torque(dxl_bus):
    # e-manual, Shutdown (63): only the errors whose bit is set there turn the torque off;
    # the XL430-W250's default 52 leaves Input Voltage Error (bit 0) out.
    ph, port, bus = dxl_bus.ph, dxl_bus.port, dxl_bus.bus
    ph.write1ByteTxRx(port, 1, TORQUE, 1)
    bus.inject("input_voltage", 1)
    assert ph.read1ByteTxRx(port, 1, 70)[0] == 0x01
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 1
    bus.inject("overload", 1)
    assert ph.read1ByteTxRx(port, 1, 70)[0] == 0x21
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 0
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1)[0] == COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 0  # held off until a reboot


# --- 10. heat ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["XL430-W250", "XM430-W350", "XL330-M288"])
def test_a_blocked_horn_overheats_within_minutes_and_reboot_does_not_cool_it(name):
    server, clock = dxl_server({1: name})
    s = server.servo(1)
    s.set("shutdown", s.get("shutdown") & ~0x20)  # no overload shutdown: it keeps pushing
    write(server, clock, 1, TORQUE, b"\x01")
    s.blocked = True
    write(server, clock, 1, GOAL, struct.pack("<i", 3000))
    limit = s.get("temperature_limit")
    for _ in range(60):  # ten minutes, 10 s at a time
        clock.t += 10.0
        s.refresh(clock.t)
        if s.hardware_error_bits & 0x04:
            break
    assert s.hardware_error_bits & 0x04 and not s.torque_on
    assert 60.0 <= clock.t <= 300.0  # within plausible minutes
    assert s.get("present_temperature") <= limit + 1
    # REBOOT at once: still too hot, so the overheat holds.
    assert exchange(server, clock, dx.encode(1, dx.REBOOT)) == [(1, dx.ALERT, b"")]
    clock.t += sv.REBOOT_S
    assert read(server, clock, 1, 70, 1) == [(1, dx.ALERT, b"\x04")]
    clock.t += 600.0  # cooled down
    exchange(server, clock, dx.encode(1, dx.REBOOT))
    clock.t += sv.REBOOT_S
    assert read(server, clock, 1, 70, 1) == [(1, 0, b"\x00")]


# --- 11. reboot time ------------------------------------------------------------------------
def test_reboot_answers_then_is_silent_while_it_restarts():
    server, clock = dxl_server()
    assert exchange(server, clock, dx.encode(1, dx.REBOOT)) == [(1, 0, b"")]
    assert sv.REBOOT_S >= 0.1
    assert exchange(server, clock, dx.encode(1, dx.PING)) == []
    assert exchange(server, clock, dx.encode(2, dx.PING)) != []  # the others answer
    clock.t += sv.REBOOT_S
    assert exchange(server, clock, dx.encode(1, dx.PING))[0][:2] == (1, 0)


# --- faults: corrupted request, supply sag, line noise ----------------------------------------
def test_corrupted_request_gets_a_crc_error_or_nothing(dxl_bus):
    # e-manual, Protocol 2.0 Status Packet error 0x03 "CRC Error": the CRC of the packet
    # received does not match; a broadcast (no reply) is simply dropped.
    ph, port, bus = dxl_bus.ph, dxl_bus.port, dxl_bus.bus
    bus.inject("corrupt_request", 1)
    assert ph.write4ByteTxRx(port, 1, GOAL, 1000) == (COMM_SUCCESS, sv.CRC_ERROR)
    assert bus.peek(1, "goal_position") != 1000  # the damaged write did nothing
    assert ph.ping(port, 2)[1:] == (COMM_SUCCESS, 0)  # the others hear it whole
    bus.clear_faults(1)
    assert ph.write4ByteTxRx(port, 1, GOAL, 1000) == (COMM_SUCCESS, 0)


def test_corrupted_request_to_a_feetech_servo_is_not_answered():
    # Feetech protocol: a packet whose checksum fails is dropped without a reply.
    import scservo_sdk as scs

    from sim import SimulatedBus
    with SimulatedBus("feetech-sts", {1: "STS3215"}) as bus:
        port = scs.PortHandler(bus.port)
        assert port.openPort()
        ph = scs.PacketHandler(0)
        bus.inject("corrupt_request", 1)
        assert ph.ping(port, 1)[1] == scs.COMM_RX_TIMEOUT
        bus.clear_faults()
        assert ph.ping(port, 1)[1] == scs.COMM_SUCCESS
        port.closePort()


def test_supply_sag_ramps_the_voltage_down_to_an_input_voltage_error():
    # e-manual, Min Voltage Limit (34) and Hardware Error Status bit 0 (Input Voltage Error):
    # raised when the input voltage leaves the limits; Shutdown (default 52) leaves it out
    # on the XL430-W250, so the torque stays on.
    server, clock = dxl_server({1: "XL430-W250"})
    write(server, clock, 1, TORQUE, b"\x01")
    server.control("inject", {"fault": "supply_sag", "servo_id": 1, "to_v": 5.0,
                              "volts_per_s": 1.0})
    volts = []
    for _ in range(7):
        clock.t += 1.0
        (_, _, data), = read(server, clock, 1, 144, 2)
        volts.append(struct.unpack("<H", data)[0])
    assert volts == sorted(volts, reverse=True) and volts[0] <= 101 and volts[-1] == 50
    s = server.servo(1)
    assert s.hardware_error_bits == 0x01 and s.torque_on
    with pytest.raises(ValueError, match="volts_per_s > 0"):
        server.control("inject", {"fault": "supply_sag", "servo_id": 1, "to_v": 5.0,
                                  "volts_per_s": 0})


def test_line_noise_flips_bits_both_ways_at_the_set_rate():
    server, clock = dxl_server()
    with pytest.raises(ValueError, match="whole bus"):
        server.control("inject", {"fault": "line_noise", "servo_id": 1, "bit_error_rate": 0.1})
    server.control("inject", {"fault": "line_noise", "bit_error_rate": 1e-3})
    data = bytes(100_000)
    flipped = sum(bin(b).count("1") for b in server._flip_bits(data))
    assert 600 <= flipped <= 1000  # 800 expected
    # On the wire: some requests and replies arrive damaged, most whole.
    def whole_reply() -> bool:
        server.receive(dx.encode(1, dx.READ, struct.pack("<HH", PRESENT, 4)), clock.t)
        clock.t += 0.01
        data = b"".join(server.due(clock.t))
        return len(data) == 15 and dx.crc16(data[:-2]) == struct.unpack("<H", data[-2:])[0]

    good = sum(whole_reply() for _ in range(300))  # 14 + 15 bytes: about 79 % whole
    assert 180 < good < 290
    assert server.counters["checksum_errors"] > 0
    server.control("clear_faults", {})
    assert all(read(server, clock, 1, PRESENT, 4) for _ in range(50))

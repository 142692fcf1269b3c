"""The real dynamixel_sdk, Protocol 1.0 handler, against the simulated AX / MX bus through
a real pty; and golden packets from the ROBOTIS e-manual's Protocol 1.0 page."""

from __future__ import annotations

import dynamixel_sdk as dxl
import pytest

from sim import SimulatedBus
from sim.protocols import dynamixel1
from sim.server import BusServer
from tests.sim.helpers import fresh, wait_for

CW_LIMIT, CCW_LIMIT, TORQUE, GOAL, SPEED, PRESENT, LOAD, TEMP = 6, 8, 24, 30, 32, 36, 40, 43
REGISTERED, LOCK, REALTIME_TICK, FIRMWARE = 44, 47, 50, 2


class Client:
    def __init__(self, bus):
        self.bus = bus
        self.port = dxl.PortHandler(bus.port)
        assert self.port.openPort()
        assert self.port.setBaudRate(1_000_000)
        self.ph = dxl.PacketHandler(1.0)

    def retry(self, fn, *args):
        """The bare SDK allows a reply ~34 ms: on a loaded machine, ask again."""
        for _ in range(5):
            result = fn(self.port, *args)
            comm = result[-2] if len(result) == 3 else result[0]
            if comm == dxl.COMM_SUCCESS:
                return result
        return result


@pytest.fixture(scope="module")
def five_servos():
    with SimulatedBus("dynamixel1", {1: "AX-12A", 2: "AX-18A", 3: "MX-28", 4: "MX-64",
                                     5: "MX-106"}) as bus:
        yield bus


@pytest.fixture
def client(five_servos):
    """A client on the module's bus of five, its servos fresh (`SimulatedBus.reset`)."""
    fresh([five_servos])
    c = Client(five_servos)
    yield c
    c.port.closePort()


def test_ping_reads_each_model_number(client):
    got = {i: client.retry(client.ph.ping, i)[:2] for i in range(1, 6)}
    assert got == {1: (12, 0), 2: (18, 0), 3: (29, 0), 4: (310, 0), 5: (320, 0)}
    assert client.ph.ping(client.port, 9)[1] == dxl.COMM_RX_TIMEOUT


def test_positions_are_10_bit_on_the_ax_and_12_bit_on_the_mx(client):
    ph = client.ph
    assert client.retry(ph.read2ByteTxRx, 1, PRESENT)[0] == 512
    assert client.retry(ph.read2ByteTxRx, 3, PRESENT)[0] == 2048
    # Past the AX's 10 bits: refused with the range bit, nothing changes.
    assert client.retry(ph.write2ByteTxRx, 1, GOAL, 2000) == (dxl.COMM_SUCCESS,
                                                               dynamixel1.RANGE)
    for servo_id, goal in ((1, 800), (3, 3000)):
        assert client.retry(ph.write1ByteTxRx, servo_id, TORQUE, 1) == (dxl.COMM_SUCCESS, 0)
        assert client.retry(ph.write2ByteTxRx, servo_id, GOAL, goal) == (dxl.COMM_SUCCESS, 0)
    # The AX stops within its Compliance Margin (1) of the goal, on the side it came from.
    assert wait_for(lambda: client.bus.peek(1, "present_position") == 799
                    and client.bus.peek(3, "present_position") == 3000)


def test_a_goal_outside_the_angle_limits_sets_the_angle_limit_bit(client):
    ph = client.ph
    assert client.retry(ph.write2ByteTxRx, 3, CCW_LIMIT, 2500) == (dxl.COMM_SUCCESS, 0)
    assert client.retry(ph.write2ByteTxRx, 3, GOAL, 2600) == (dxl.COMM_SUCCESS,
                                                               dynamixel1.ANGLE_LIMIT)
    assert client.bus.peek(3, "goal_position") == 2048


def test_angle_limits_0_0_are_wheel_mode(client):
    ph = client.ph
    for address in (CW_LIMIT, CCW_LIMIT):
        client.retry(ph.write2ByteTxRx, 2, address, 0)
    client.retry(ph.write1ByteTxRx, 2, TORQUE, 1)
    client.retry(ph.write2ByteTxRx, 2, SPEED, 1024 + 300)  # CW at 300 units
    start = client.bus.peek(2, "present_position")
    assert wait_for(lambda: client.bus.peek(2, "present_position") < start - 100)
    speed = client.retry(ph.read2ByteTxRx, 2, 38)[0]
    assert speed & 0x400 and abs((speed & 0x3FF) - 300) <= 2


def test_sync_write_moves_several_and_reg_write_waits_for_action(client):
    ph, port = client.ph, client.port
    for i in (3, 4):
        client.retry(ph.write1ByteTxRx, i, TORQUE, 1)
    writer = dxl.GroupSyncWrite(port, ph, GOAL, 2)
    writer.addParam(3, [0x00, 0x0A])  # 2560
    writer.addParam(4, [0x00, 0x06])  # 1536
    assert writer.txPacket() == dxl.COMM_SUCCESS
    assert wait_for(lambda: (client.bus.peek(3, "present_position"),
                             client.bus.peek(4, "present_position")) == (2560, 1536))
    assert client.retry(ph.regWriteTxRx, 3, GOAL, 2, [0x00, 0x08]) == (dxl.COMM_SUCCESS, 0)
    assert client.bus.peek(3, "registered") == 1
    assert client.bus.peek(3, "goal_position") == 2560
    assert ph.action(port, dxl.BROADCAST_ID) == dxl.COMM_SUCCESS
    assert wait_for(lambda: client.bus.peek(3, "present_position") == 2048)
    assert client.bus.peek(3, "registered") == 0


def test_bulk_read_answers_on_the_mx_only(client):
    # dynamixel_sdk 4.1's GroupBulkRead cannot send a 1.0 BULK_READ (it passes its
    # bulkReadTx an argument too many), so the handler's own bulkReadTx and readRx.
    ph, port = client.ph, client.port
    param = [b for i in (3, 4, 5) for b in (2, i, PRESENT)]  # LEN, ID, ADDR each
    assert ph.bulkReadTx(port, param, len(param)) == dxl.COMM_SUCCESS
    assert [ph.readRx(port, i, 2)[:2] for i in (3, 4, 5)] == [
        ([0x00, 0x08], dxl.COMM_SUCCESS)] * 3
    assert ph.bulkReadTx(port, [2, 1, PRESENT], 3) == dxl.COMM_SUCCESS  # an AX: none
    assert ph.readRx(port, 1, 2)[1] == dxl.COMM_RX_TIMEOUT


def test_hardware_errors_ride_in_every_status_packet_until_a_power_cycle(client):
    ph = client.ph
    client.retry(ph.write1ByteTxRx, 1, TORQUE, 1)
    client.bus.inject("overload", 1)
    value, comm, error = client.retry(ph.read1ByteTxRx, 1, TORQUE)
    assert (value, comm, error) == (0, dxl.COMM_SUCCESS, 0x20)
    assert "Overload" in ph.getRxPacketError(error)
    client.bus.inject("brownout", 1)
    assert client.retry(ph.read1ByteTxRx, 1, TORQUE) == (0, dxl.COMM_SUCCESS, 0)


def test_lock_refuses_eeprom_writes_until_a_power_cycle(client):
    ph = client.ph
    client.retry(ph.write1ByteTxRx, 1, LOCK, 1)
    assert client.retry(ph.write1ByteTxRx, 1, 5, 0)[1] == dynamixel1.RANGE
    client.bus.inject("brownout", 1)
    assert client.retry(ph.write1ByteTxRx, 1, 5, 0) == (dxl.COMM_SUCCESS, 0)


def test_reset_restores_the_factory_table_id_included(client):
    ph = client.ph
    client.retry(ph.write2ByteTxRx, 4, CCW_LIMIT, 3000)
    assert client.retry(ph.factoryReset, 4)[0] == dxl.COMM_SUCCESS
    assert client.bus.ids()[3] == 1  # the ID too goes back to 1


def test_the_mx_counts_realtime_tick_in_milliseconds(client):
    # The e-manual's MX-28 / MX-64 / MX-106 (Protocol 1.0) tables: Realtime Tick (50), 2
    # bytes, read-only, 1 ms a unit, 0 ~ 32 767 and back to 0, from firmware v40.
    import time

    ph = client.ph
    for servo_id in (3, 4, 5):
        assert client.retry(ph.read1ByteTxRx, servo_id, FIRMWARE)[0] >= 40

    def tick(servo_id: int) -> tuple[int, float, float]:
        before_s = time.perf_counter()  # the simulator's clock
        value, comm, error = client.retry(ph.read2ByteTxRx, servo_id, REALTIME_TICK)
        after_s = time.perf_counter()
        assert (comm, error) == (dxl.COMM_SUCCESS, 0) and 0 <= value <= 32_767
        return value, before_s, after_s

    for servo_id in (3, 4, 5):
        first, first_before_s, first_after_s = tick(servo_id)
        time.sleep(0.3)
        second, second_before_s, second_after_s = tick(servo_id)
        elapsed_ms = (second - first) % 32_768  # across a wrap too
        # Each count was taken while its read was out: a busy machine widens the bracket
        # (the reads' own time), not the error. 2 ms for the whole-ms counts and the clock.
        low_ms = (second_before_s - first_after_s) * 1000 - 2
        high_ms = (second_after_s - first_before_s) * 1000 + 2
        assert low_ms <= elapsed_ms <= high_ms, (
            servo_id, first, second, low_ms, high_ms)
    # Read-only: a write is refused as one to Present Position is.
    assert client.retry(ph.write2ByteTxRx, 3, REALTIME_TICK, 0) == (dxl.COMM_SUCCESS,
                                                                      dynamixel1.RANGE)


def test_status_return_level_0_answers_ping_only(client):
    ph = client.ph
    client.retry(ph.write1ByteTxRx, 3, 16, 0)
    # The SDK's ping() reads the model number after the PING: send the bare PING.
    assert client.retry(ph.txRxPacket, [0xFF, 0xFF, 3, 2, dynamixel1.PING, 0])[1] == (
        dxl.COMM_SUCCESS)
    assert ph.read1ByteTxRx(client.port, 3, TORQUE)[1] == dxl.COMM_RX_TIMEOUT


# --- golden packets: the e-manual's Protocol 1.0 examples, byte for byte -------------------

def _server(servos):
    return BusServer("dynamixel1", servos, 1_000_000, clock=lambda: 0.0)


def _answers(server, packet: bytes) -> list[bytes]:
    server.receive(packet, 0.0)
    return [data for _, data in server.outbox]


def test_golden_ping():
    # e-manual, PING example: ID 1 → FF FF 01 02 01 FB; its status FF FF 01 02 00 FC.
    assert dynamixel1.encode(1, dynamixel1.PING) == bytes.fromhex("FFFF010201FB")
    assert _answers(_server({1: "AX-12A"}), bytes.fromhex("FFFF010201FB")) == [
        bytes.fromhex("FFFF010200FC")]


def test_golden_read_of_the_internal_temperature():
    # e-manual, READ example: ID 1, address 43, 1 byte → FF FF 01 04 02 2B 01 CC;
    # status with 32 °C: FF FF 01 03 00 20 DB.
    server = _server({1: "AX-12A"})
    server.servo(1).temperature_c = 32.0
    assert _answers(server, bytes.fromhex("FFFF0104022B01CC")) == [bytes.fromhex("FFFF01030020DB")]


def test_golden_write_of_the_id():
    # e-manual, WRITE example: broadcast, ID (3) := 1 → FF FF FE 04 03 03 01 F6; no status.
    assert dynamixel1.encode(0xFE, dynamixel1.WRITE, bytes([3, 1])) == bytes.fromhex(
        "FFFFFE040303 01F6".replace(" ", ""))
    server = _server({7: "AX-12A"})
    assert _answers(server, bytes.fromhex("FFFFFE04030301F6")) == []
    assert [s.servo_id for s in server._servos] == [1]


def test_golden_sync_write():
    # e-manual, SYNC_WRITE example: Goal Position and Moving Speed of IDs 0..3:
    # FF FF FE 18 83 1E 04 00 10 00 50 01 01 20 02 60 03 02 30 00 70 01 03 20 02 80 03 12
    packet = bytes.fromhex("FFFFFE18831E040010005001012002600302300070010320028003" "12")
    assert dynamixel1.checksum(packet[2:-1]) == 0x12
    server = _server({0: "MX-28", 1: "MX-28", 2: "MX-28", 3: "MX-28"})
    assert _answers(server, packet) == []
    got = [(s.get("goal_position"), s.get("moving_speed")) for s in server._servos]
    assert got == [(0x010, 0x150), (0x220, 0x360), (0x030, 0x170), (0x220, 0x380)]


def test_golden_bulk_read():
    # e-manual, BULK_READ example: 2 bytes at 30 of ID 1, 2 bytes at 36 of ID 2:
    # FF FF FE 09 92 00 02 01 1E 02 02 24 1D
    packet = bytes.fromhex("FFFFFE099200020 11E0202241D".replace(" ", ""))
    assert dynamixel1.checksum(packet[2:-1]) == 0x1D
    replies = _answers(_server({1: "MX-28", 2: "MX-28"}), packet)
    assert [r[2] for r in replies] == [1, 2]
    assert replies[1][5:7] == (2048).to_bytes(2, "little")


def test_golden_checksum_error_bit():
    # A corrupted checksum: the servo answers with bit 4 (Checksum Error) set.
    replies = _answers(_server({1: "AX-12A"}), bytes.fromhex("FFFF010201FA"))
    assert replies == [dynamixel1.encode(1, dynamixel1.CHECKSUM)]


# --- broadcast PING: every servo answers at once ---------------------------------------------
# The e-manual's Protocol 1.0 page: the Broadcast ID (0xFE) "makes all connected devices
# execute the Instruction Packet", and PING is answered whatever the Status Return Level
# (the RX-28 manual: "Regardless of whether the Broadcasting ID is used"). Each servo sends
# its status Return Delay Time (5) after the request (the AX-12A / MX-28 control tables:
# 2 µs a unit, 250 = 500 µs at the factory), with no reply slot per id as in Protocol 2.0,
# so on one line the replies overlap, and "packet will collide".

BROADCAST_PING = bytes.fromhex("FFFFFE0201FE")
STATUS_BYTES, BIT_S = 6, 1e-6  # a PING's status packet; one bit at 1 Mbps


def _broadcast_ping(delays: dict[int, int]) -> list[tuple[float, bytes]]:
    server = _server({1: "AX-12A", 2: "AX-18A", 3: "MX-28"})
    for servo_id, delay in delays.items():
        server.servo(servo_id).set("return_delay_time", delay)
    assert dynamixel1.encode(dynamixel1.BROADCAST_ID, dynamixel1.PING) == BROADCAST_PING
    server.receive(BROADCAST_PING, 0.0)
    return list(server.outbox)


def _status(servo_id: int) -> bytes:
    return dynamixel1.encode(servo_id, 0)


def test_broadcast_ping_replies_at_the_same_return_delay_collide():
    # Factory Return Delay Time on all three: the replies start together (each servo's
    # clock a bit apart) and the line carries the AND of them, one stretch of garbage.
    (due_s, heard), = _broadcast_ping({1: 250, 2: 250, 3: 250})
    assert not any(_status(i) in heard for i in (1, 2, 3))
    request_s = len(BROADCAST_PING) * 10 * BIT_S
    # Due when the last of them (2 bits behind the first) has its last byte in.
    assert due_s == pytest.approx(request_s + 500e-6 + (10 * STATUS_BYTES + 2) * BIT_S)


def test_broadcast_ping_replies_that_overlap_in_part_collide():
    # 20 µs apart, and a reply takes 60 µs at 1 Mbps: each still runs into the next.
    (due_s, heard), = _broadcast_ping({1: 0, 2: 10, 3: 20})
    assert not any(_status(i) in heard for i in (2, 3))
    assert due_s == pytest.approx((60 + 40 + 60) * BIT_S)


def test_broadcast_ping_replies_whose_return_delays_keep_them_apart_come_through():
    # 200 µs apart, more than a reply's 60 µs: one after another on the line, intact, in
    # the order of their delays (not of their ids), all heard by the last one's end.
    (due_s, heard), = _broadcast_ping({1: 200, 2: 0, 3: 100})
    assert heard == _status(2) + _status(3) + _status(1)
    assert due_s == pytest.approx((60 + 400 + 60) * BIT_S)


def test_broadcast_ping_through_the_sdk_collides_unless_the_delays_are_apart():
    # dynamixel_sdk's 1.0 broadcastPing is "not available": send the PING with txPacket and
    # take what comes with rxPacket, as a bring-up tool would.
    with SimulatedBus("dynamixel1", {1: "AX-12A", 2: "AX-18A", 3: "MX-28"}) as bus:
        c = Client(bus)
        ph, port = c.ph, c.port
        assert ph.broadcastPing(port)[1] == dxl.COMM_NOT_AVAILABLE

        def ping_all() -> list[tuple[int, int]]:
            port.clearPort()
            assert ph.txPacket(port, list(BROADCAST_PING)) == dxl.COMM_SUCCESS
            got = []
            for _ in range(3):
                port.setPacketTimeoutMillis(50)
                packet, result = ph.rxPacket(port)
                if result != dxl.COMM_RX_TIMEOUT:
                    got.append((packet[2] if result == dxl.COMM_SUCCESS else None, result))
            return got

        # All at the factory 500 µs: nothing a servo sent comes through.
        got = ping_all()
        assert got and all(result != dxl.COMM_SUCCESS for _, result in got)
        for servo_id, delay in ((1, 0), (2, 100), (3, 200)):
            assert c.retry(ph.write1ByteTxRx, servo_id, 5, delay) == (dxl.COMM_SUCCESS, 0)
        assert ping_all() == [(1, dxl.COMM_SUCCESS), (2, dxl.COMM_SUCCESS),
                              (3, dxl.COMM_SUCCESS)]
        port.closePort()


# --- the MX's Baud Rate codes past the formula -------------------------------------------------
# The e-manual's MX-28 / MX-64 / MX-106 pages, Baud Rate (4): "For BPS over 250 values",
# 250 is 2 250 000, 251 2 500 000 and 252 3 000 000 bps. The AX pages have no such codes.

def test_the_mx_runs_at_2_5m_and_3m_through_the_sdk_and_the_ax_does_not():
    with SimulatedBus("dynamixel1", [(1, "MX-28"), (2, "AX-12A")], 57_600) as bus:
        c = Client(bus)
        ph, port = c.ph, c.port
        assert port.setBaudRate(57_600)
        for code, bps in ((251, 2_500_000), (252, 3_000_000)):
            # Acknowledged at the rate it was asked at; the next packet is at the new one.
            assert c.retry(ph.write1ByteTxRx, 1, 4, code) == (dxl.COMM_SUCCESS, 0)
            assert bus.state()[0]["baudrate"] == bps
            assert port.setBaudRate(bps)
            assert c.retry(ph.ping, 1)[:2] == (29, dxl.COMM_SUCCESS)
            assert ph.ping(port, 2)[1] == dxl.COMM_RX_TIMEOUT  # the AX, still at 57 600
        port.closePort()
        with pytest.raises(ValueError, match="AX-12A cannot run at 3000000 baud"):
            SimulatedBus("dynamixel1", [(1, "AX-12A", 3_000_000)])


def _serial_ping(line, servo_id: int, tries: int = 5) -> bytes:
    for _ in range(tries):  # a loaded machine may be slow to run the simulator
        line.reset_input_buffer()
        line.write(dynamixel1.encode(servo_id, dynamixel1.PING))
        reply = line.read(6)
        if reply:
            return reply
    return b""


def test_the_mx_at_2_25m_answers_pyserial_which_sets_it_where_the_sdk_cannot():
    # dynamixel_sdk's PortHandler knows no 2 250 000 (its setBaudRate says False); pyserial
    # sets it on Linux as BOTHER with the rate in termios2, which the simulator reads back,
    # so a client at 2.25M reaches the MX there and not the AX left at the bus's 57 600.
    import serial

    with SimulatedBus("dynamixel1", [(1, "MX-28", 2_250_000), (2, "AX-12A")], 57_600) as bus:
        sdk_port = dxl.PortHandler(bus.port)
        assert sdk_port.openPort()
        assert sdk_port.setBaudRate(2_250_000) is False
        sdk_port.closePort()
        with serial.Serial(bus.port, 2_250_000, timeout=0.2) as line:
            assert _serial_ping(line, 1) == dynamixel1.encode(1, 0)
            assert _serial_ping(line, 2) == b""


# --- a Baud Rate value off the e-manual's table: its rate by the formula ----------------------
# The e-manual (MX-106, Baud Rate (4)): any value 0 ~ 254, Baudrate(BPS) = 2,000,000 /
# (Value + 1); the table lists only the usual values. A servo at a value off the table
# listens at that rate, to the bit per second a client sets, and at no other.

def test_a_baud_rate_value_off_the_table_listens_at_the_formulas_rate_only():
    import serial

    from sim.tables import protocol1_bps

    # 250 on the AX is no MX-style 2.25M: 2 000 000 / 251, 7 968 bps; 200 on the MX 9 950.
    ax_bps, mx_bps = protocol1_bps(250), protocol1_bps(200)
    assert (ax_bps, mx_bps) == (round(2_000_000 / 251), round(2_000_000 / 201))
    with SimulatedBus("dynamixel1", [(1, "AX-12A"), (2, "MX-28")], 57_600) as bus:
        c = Client(bus)
        ph, port = c.ph, c.port
        assert port.setBaudRate(57_600)
        for servo_id, code in ((1, 250), (2, 200)):
            # Acknowledged at the rate it was asked at; from then on at the new one.
            assert c.retry(ph.write1ByteTxRx, servo_id, 4, code) == (dxl.COMM_SUCCESS, 0)
        assert [s["baudrate"] for s in bus.state()] == [ax_bps, mx_bps]
        # Every rate the SDK drives is another rate: neither servo hears it (they used to
        # hear a client at every rate).
        for bps in (9_600, 57_600, 115_200, 1_000_000):
            assert port.setBaudRate(bps)
            for servo_id in (1, 2):
                assert ph.ping(port, servo_id)[1] == dxl.COMM_RX_TIMEOUT, (bps, servo_id)
        port.closePort()
        # pyserial sets the rates the SDK cannot: each servo answers at its own only.
        for bps, answers in ((ax_bps, 1), (mx_bps, 2), (ax_bps + 1, None)):
            with serial.Serial(bus.port, bps, timeout=0.2) as line:
                for servo_id in (1, 2):
                    if servo_id == answers:
                        assert _serial_ping(line, servo_id) == dynamixel1.encode(servo_id, 0)
                    else:  # one try: at 7 968 bps a reply would be in within ~20 ms
                        assert _serial_ping(line, servo_id, tries=1) == b"", (bps, servo_id)

"""Servos at their factory state, sharing an id, renumbered and re-clocked over the wire,
judged by the real SDKs."""

from __future__ import annotations

import pytest
import scservo_sdk as scs
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    PacketHandler,
    PortHandler,
)

from sim import SimulatedBus
from sim.protocols.dynamixel2 import crc16, encode_status
from sim.server import collide, factory_baudrate

DXL_ID, DXL_BAUD, DXL_TORQUE = 7, 8, 64
STS_ID, STS_BAUD, STS_LOCK, STS_PRESENT = 5, 6, 55, 56
BAG = [(1, "XL430-W250"), (1, "XL430-W250"), (1, "XM430-W350")]


def _dxl(bus: SimulatedBus, baudrate: int):
    port = PortHandler(bus.port)
    assert port.openPort() and port.setBaudRate(baudrate)
    return port, PacketHandler(2.0)


def _sts(bus: SimulatedBus, baudrate: int = 1_000_000):
    port = scs.PortHandler(bus.port)
    assert port.openPort() and port.setBaudRate(baudrate)
    return port, scs.PacketHandler(0)


def test_factory_rates_are_the_makers():
    assert factory_baudrate("dynamixel2") == 57_600  # X series e-manual: Baud Rate 1
    assert factory_baudrate("feetech-sts") == 1_000_000  # STS: Baud Rate 0


def test_factory_dynamixel_answers_at_57600_with_factory_eeprom():
    with SimulatedBus("dynamixel2", [(1, "XL430-W250")], factory=True) as bus:
        assert bus.baudrate == 57_600
        port, ph = _dxl(bus, 1_000_000)
        assert ph.ping(port, 1)[1] != COMM_SUCCESS  # not at the usual rig rate
        assert port.setBaudRate(57_600)
        assert ph.ping(port, 1)[:2] == (1060, COMM_SUCCESS)
        assert ph.read1ByteTxRx(port, 1, 9)[0] == 250  # Return Delay Time: 500 µs
        assert ph.read1ByteTxRx(port, 1, DXL_BAUD)[0] == 1
        port.closePort()


def test_factory_servos_sharing_id_1_garble_every_reply():
    with SimulatedBus("dynamixel2", BAG, factory=True) as bus:
        port, ph = _dxl(bus, 57_600)
        assert ph.ping(port, 1)[1] == COMM_RX_CORRUPT
        assert ph.read4ByteTxRx(port, 1, 132)[1] == COMM_RX_CORRUPT
        # A broadcast ping finds nobody: the three answer in the same slot, as garbage.
        assert ph.broadcastPing(port) == ({}, COMM_RX_CORRUPT)
        assert bus.stats()["packets_out"] == 3  # one garbled reply per request on the wire
        port.closePort()


def test_a_broadcast_ping_finds_the_servos_whose_id_is_their_own():
    with SimulatedBus("dynamixel2", [(1, "XL430-W250"), (2, "XL430-W250"), (1, "XM430-W350"),
                                     (3, "XL330-M288")]) as bus:
        port, ph = _dxl(bus, 1_000_000)
        # (The simulated XL330 runs a firmware after v52: sim.tables.)
        assert ph.broadcastPing(port) == ({2: [1060, 48], 3: [1200, 53]}, COMM_SUCCESS)
        assert ph.ping(port, 2)[1] == COMM_SUCCESS
        assert ph.ping(port, 1)[1] == COMM_RX_CORRUPT
        port.closePort()


def test_feetech_servos_sharing_an_id_garble_their_replies():
    with SimulatedBus("feetech-sts", [(1, "STS3215"), (1, "STS3215")], factory=True) as bus:
        port, ph = _sts(bus)
        assert ph.ping(port, 1)[1] == scs.COMM_RX_CORRUPT
        assert ph.read2ByteTxRx(port, 1, STS_PRESENT)[1] == scs.COMM_RX_CORRUPT
        port.closePort()


def test_collision_of_two_identical_replies_is_garbage():
    reply = encode_status(1, 0, bytes([0x24, 0x04, 48]))
    heard = collide([reply, reply])
    assert heard != reply
    assert not heard.startswith(b"\xff\xff\xfd\x00")  # the header itself is smeared
    assert collide([reply]) == reply  # one transmitter: the line carries it intact
    body_ok = len(heard) >= 2 and crc16(heard[:-2]) == int.from_bytes(heard[-2:], "little")
    assert not body_ok


def test_renumbering_one_of_a_bag_then_the_rest():
    """Setup's job: with one servo connected give it an id, then the next. Here all three
    are on the line, so the renumbering write reaches all of them, as on hardware."""
    with SimulatedBus("dynamixel2", BAG, factory=True) as bus:
        port, ph = _dxl(bus, 57_600)
        ph.write1ByteTxOnly(port, 1, DXL_ID, 5)  # the acks collide; the write is obeyed
        assert bus.ids() == [5, 5, 5]
        assert ph.ping(port, 5)[1] == COMM_RX_CORRUPT
        port.closePort()


def test_dynamixel_id_change_takes_effect_after_its_status_reply():
    with SimulatedBus("dynamixel2", [(1, "XL430-W250")], factory=True) as bus:
        port, ph = _dxl(bus, 57_600)
        assert ph.write1ByteTxRx(port, 1, DXL_ID, 9) == (COMM_SUCCESS, 0)  # acked as id 1
        assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
        assert ph.ping(port, 9)[:2] == (1060, COMM_SUCCESS)
        # EEPROM: refused while torque is on, as the e-manual says.
        assert ph.write1ByteTxRx(port, 9, DXL_TORQUE, 1) == (COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, 9, DXL_ID, 4) == (COMM_SUCCESS, 7)  # access error
        assert ph.ping(port, 9)[1] == COMM_SUCCESS
        port.closePort()


def test_dynamixel_baud_change_takes_effect_after_its_status_reply():
    with SimulatedBus("dynamixel2", [(1, "XM430-W350")], factory=True) as bus:
        port, ph = _dxl(bus, 57_600)
        assert ph.write1ByteTxRx(port, 1, DXL_BAUD, 3) == (COMM_SUCCESS, 0)  # → 1 Mbps
        assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT  # no longer at 57 600
        assert port.setBaudRate(1_000_000)
        assert ph.ping(port, 1)[:2] == (1020, COMM_SUCCESS)
        assert bus.state()[0]["baudrate"] == 1_000_000
        port.closePort()


def test_feetech_id_and_baud_change_take_effect_at_once_and_lock_decides_if_they_last():
    with SimulatedBus("feetech-sts", [(1, "STS3215")], factory=True) as bus:
        port, ph = _sts(bus)
        assert ph.write1ByteTxRx(port, 1, STS_LOCK, 0)[0] == scs.COMM_SUCCESS  # unlock EEPROM
        assert ph.write1ByteTxRx(port, 1, STS_ID, 3)[0] == scs.COMM_SUCCESS
        assert ph.ping(port, 1)[1] == scs.COMM_RX_TIMEOUT
        assert ph.ping(port, 3)[:2] == (777, scs.COMM_SUCCESS)
        assert ph.write1ByteTxRx(port, 3, STS_BAUD, 1)[0] == scs.COMM_SUCCESS  # → 500 k
        assert ph.ping(port, 3)[1] == scs.COMM_RX_TIMEOUT
        assert port.setBaudRate(500_000)
        assert ph.ping(port, 3)[1] == scs.COMM_SUCCESS
        # Locked, an EEPROM write still takes effect but does not survive a power cycle.
        assert ph.write1ByteTxRx(port, 3, STS_LOCK, 1)[0] == scs.COMM_SUCCESS
        assert ph.write1ByteTxRx(port, 3, STS_ID, 4)[0] == scs.COMM_SUCCESS
        assert ph.ping(port, 4)[1] == scs.COMM_SUCCESS
        bus.inject("brownout")
        assert ph.ping(port, 3)[1] == scs.COMM_SUCCESS  # id 3 was kept (unlocked), 4 was not
        port.closePort()


def test_a_servo_may_run_at_its_own_baud_rate():
    with SimulatedBus("feetech-sts", [(1, "STS3215"), (2, "STS3215", 115_200)]) as bus:
        port, ph = _sts(bus)
        assert ph.ping(port, 1)[1] == scs.COMM_SUCCESS
        assert ph.ping(port, 2)[1] == scs.COMM_RX_TIMEOUT
        assert port.setBaudRate(115_200)
        assert ph.ping(port, 2)[1] == scs.COMM_SUCCESS
        port.closePort()


@pytest.mark.parametrize(("servos", "message"), [
    ([(1, "STS3215", 4_000_000)], "servo 1: STS3215 cannot run at 4000000 baud"),
    ([(1, "STS3215", 1, 2)], "expected \\(id, model\\) or \\(id, model, baudrate\\)"),
])
def test_bad_servo_specs_are_clear_errors(servos, message):
    with pytest.raises(ValueError, match=message):
        SimulatedBus("feetech-sts", servos)


def test_a_sync_read_reaches_a_shared_id_anywhere_in_its_chain():
    with SimulatedBus("dynamixel2", [(1, "XL430-W250"), (2, "XL430-W250"), (3, "XL430-W250"),
                                     (2, "XM430-W350")]) as bus:
        port, ph = _dxl(bus, 1_000_000)
        reader = GroupSyncRead(port, ph, 132, 4)
        for i in (1, 2, 3):
            reader.addParam(i)
        # Id 2's reply is garbage (one clean one would be a success); the SDK skips it and
        # id 3's packet, still waiting for an id 2, and times out.
        assert reader.txRxPacket() == COMM_RX_TIMEOUT
        reader.removeParam(2)
        assert reader.txRxPacket() == COMM_SUCCESS
        port.closePort()
    with SimulatedBus("feetech-sts", [(1, "STS3215"), (2, "STS3215"), (2, "STS3215")]) as bus:
        port, ph = _sts(bus)
        reader = scs.GroupSyncRead(port, ph, STS_PRESENT, 2)
        for i in (1, 2):
            reader.addParam(i)
        assert reader.txRxPacket() != scs.COMM_SUCCESS
        port.closePort()


def test_out_of_the_box_each_protocol_1_servo_is_at_its_own_models_rate():
    # e-manual Baud Rate defaults: AX-12A 1 (1 Mbps), MX-28 34 (57 142 bps, the 57 600 band).
    bus = SimulatedBus("dynamixel1", [(1, "AX-12A"), (1, "MX-28")], factory=True)
    assert bus.servos == [(1, "AX-12A", 1_000_000), (1, "MX-28", 57_600)]
    assert bus.baudrate == 1_000_000

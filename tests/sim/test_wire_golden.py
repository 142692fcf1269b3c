"""Golden packets from the vendors' manuals, written raw to the simulator's pty with pyserial.

No SDK in between: these catch a framing or CRC mistake that the SDK tests could hide if
the simulator and an SDK shared it. The CRCs are checked against dynamixel_sdk's own
`updateCRC` too, so the expected bytes are not just copied from our encoder.
"""

from __future__ import annotations

import random

import serial
from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler

from sim import SimulatedBus

# The e-manual's Protocol 2.0 PING of ID 1, and the status of an XL430-W250
# (model number 1060 = 0x0424, firmware 48 = 0x30).
DXL_PING = bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E")
DXL_PONG = bytes.fromhex("FF FF FD 00 01 07 00 55 00 24 04 30 BA DF")
# Feetech SMS/STS PING of ID 1 and a healthy servo's status (CHK = ~(ID + LEN + x) & 0xFF).
SCS_PING = bytes.fromhex("FF FF 01 02 01 FB")
SCS_PONG = bytes.fromhex("FF FF 01 02 00 FC")


def _exchange(bus: SimulatedBus, request: bytes, reply_bytes: int) -> bytes:
    with serial.Serial(bus.port, bus.baudrate, timeout=2.0) as port:
        port.reset_input_buffer()
        port.write(request)
        reply = port.read(reply_bytes)
        port.timeout = 0.05  # then anything extra the servo sent shows up too
        return reply + port.read(8)


def test_golden_packets_carry_the_sdks_crc():
    crc = Protocol2PacketHandler().updateCRC
    for packet in (DXL_PING, DXL_PONG):
        body = list(packet[:-2])
        assert crc(0, body, len(body)) == int.from_bytes(packet[-2:], "little")


def test_the_simulators_crc_is_the_sdks_on_any_bytes_and_carries_on():
    from sim.protocols import dynamixel2 as dx

    crc = Protocol2PacketHandler().updateCRC
    rng = random.Random(7)
    for n in (0, 1, 13, 114, 1040):
        data = rng.randbytes(n)
        assert dx.crc16(data) == crc(0, list(data), n)
        cut = n // 3  # the Fast Sync Read reply carries the CRC on block by block
        assert dx.crc16(data[cut:], dx.crc16(data[:cut])) == dx.crc16(data)
    assert dx.crc16(b"123456789") == 0xFEE8  # CRC-16/BUYPASS's catalogue check value


def test_dynamixel_ping_is_answered_byte_for_byte():
    with SimulatedBus("dynamixel2", {1: "XL430-W250"}) as bus:
        assert _exchange(bus, DXL_PING, len(DXL_PONG)) == DXL_PONG


def test_feetech_ping_is_answered_byte_for_byte():
    with SimulatedBus("feetech-sts", {1: "STS3215"}) as bus:
        assert _exchange(bus, SCS_PING, len(SCS_PONG)) == SCS_PONG

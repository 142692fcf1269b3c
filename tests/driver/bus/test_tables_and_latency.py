"""Register encodings, and the USB latency timer check, which reads sysfs."""

from __future__ import annotations

import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driver.bus import backend, latency_advice, latency_timer_ms
from driver.bus.sdkport import ACM_LATENCY_MS, SDK_LATENCY_MS, reply_latency_ms
from driver.errors import BusError
from driver.protocols import MODELS
from driver.protocols.dynamixel1.table import DYNAMIXEL_1
from driver.protocols.dynamixel2.table import DYNAMIXEL_X
from driver.protocols.feetech_scs.table import FEETECH_SCS
from driver.protocols.feetech_sts.table import FEETECH_STS


@settings(deadline=None)
@given(st.integers(-(2**31), 2**31 - 1))
def test_dynamixel_twos_complement_round_trip(value):
    data = DYNAMIXEL_X.encode("present_position", value)
    assert DYNAMIXEL_X.decode("present_position", data) == value


@settings(deadline=None)
@given(st.integers(-(2**15 - 1), 2**15 - 1))
def test_feetech_sign_magnitude_round_trip(value):
    data = FEETECH_STS.encode("present_position", value)
    assert FEETECH_STS.decode("present_position", data) == value
    if value < 0:
        assert data[1] & 0x80  # the sign is bit 15, not two's complement


def test_feedback_blocks_hold_torque_and_dynamixel_maps_them_small():
    # The direct blocks run from Torque Enable to the last present value.
    assert DYNAMIXEL_X.feedback_block() == (64, 83)
    assert FEETECH_STS.feedback_block() == (40, 26)
    # Through Indirect Address 1.. (168) the Dynamixel block is 9 bytes, one address per byte.
    layout = DYNAMIXEL_X.indirect_layout()
    assert layout.size == 9 and dict(layout.offsets) == {
        "torque_enable": 0, "hardware_error_status": 1, "present_load": 2,
        "present_position": 4, "present_temperature": 8}
    sources = DYNAMIXEL_X.indirect_sources()
    assert [int.from_bytes(sources[k:k + 2], "little") for k in range(0, 18, 2)] == [
        64, 70, 126, 127, 132, 133, 134, 135, 146]
    assert FEETECH_STS.fault_names(0b100001) == ("input_voltage", "overload")
    assert set(MODELS) == {"XL430-W250", "XM430-W350", "XL330-M288", "STS3215", "AX-12A",
                                 "AX-18A", "MX-28", "MX-64", "MX-106", "SCS0009", "SCS15"}
    # Protocol 1.0: Torque Enable (24) to Present Temperature (43); the SCS as the STS.
    assert DYNAMIXEL_1.feedback_block() == (24, 20)
    assert FEETECH_SCS.feedback_block() == (40, 26)
    # The SCS packs words high byte first; the rest low byte first.
    assert FEETECH_SCS.encode("goal_position", 1000) == b"\x03\xe8"
    assert FEETECH_SCS.decode("present_speed", b"\x80\x05") == -5
    assert DYNAMIXEL_1.decode("present_load", (1024 + 300).to_bytes(2, "little")) == -300


def test_latency_timer_is_read_from_sysfs_and_advice_gives_the_fix(tmp_path):
    node = tmp_path / "ttyUSB7"
    node.mkdir()
    (node / "latency_timer").write_text("16\n")
    assert latency_timer_ms("/dev/ttyUSB7", tmp_path) == 16
    advice = latency_advice("/dev/ttyUSB7", 16, tmp_path)
    assert "is 16 ms" in advice
    assert f"echo 1 | sudo tee {node / 'latency_timer'}" in advice
    assert 'ATTR{latency_timer}="1"' in advice
    (node / "latency_timer").write_text("1\n")
    assert latency_advice("/dev/ttyUSB7", latency_timer_ms("/dev/ttyUSB7", tmp_path)) is None
    assert latency_timer_ms("/dev/ttyACM0", tmp_path) is None  # CDC-ACM, pty: no such file


def test_a_missing_sdk_fails_only_the_backend_that_needs_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "scservo_sdk", None)  # as if not installed
    monkeypatch.delitem(sys.modules, "driver.protocols.feetech_sts.bus", raising=False)
    with pytest.raises(BusError, match="the feetech-sts backend needs a package that is not "
                                       "installed"):
        backend("feetech-sts")
    assert backend("dynamixel2").protocol == "dynamixel2"
    with pytest.raises(BusError, match="no bus backend for protocol 'can'; known: dynamixel1, "
                                       "dynamixel2, feetech-scs, feetech-sts"):
        backend("can")


def test_reply_latency_is_the_timer_else_small_for_cdc_acm_else_the_ftdi_default(tmp_path):
    # A CDC-ACM adapter (the SO-101's board) has no latency timer and no 16 ms buffering.
    assert reply_latency_ms("/dev/ttyACM0", None) == ACM_LATENCY_MS < 2.0
    assert reply_latency_ms("/dev/ttyUSB0", None) == SDK_LATENCY_MS == 16.0  # FTDI, unknown
    assert reply_latency_ms("/dev/ttyUSB0", 1) == 1.0
    assert reply_latency_ms("/dev/ttyUSB0", 0) == 0.0  # a timer at 0 is 0, not "unknown"
    link = tmp_path / "so101"  # udev-style symlinks are followed to the device's name
    link.symlink_to("/dev/ttyACM3")
    assert reply_latency_ms(str(link), None) == ACM_LATENCY_MS


def test_a_pty_has_no_adapter_latency():
    import os
    import pty

    master, slave = pty.openpty()
    try:
        assert reply_latency_ms(os.ttyname(slave), None) == 0.0
    finally:
        os.close(master)
        os.close(slave)


def _layouts(table):
    yield table.direct_layout()
    if table.indirect_feedback:
        yield table.indirect_layout()


@pytest.mark.parametrize("table", [DYNAMIXEL_X, FEETECH_STS, DYNAMIXEL_1, FEETECH_SCS],
                         ids=lambda t: t.protocol)
@settings(deadline=None, max_examples=60)
@given(data=st.data())
def test_feedback_unpacker_decodes_every_register_as_decode_does(table, data):
    """The feedback read's one-unpack decoder gives what `decode` gives, register by
    register, in the order asked, for every layout (direct, indirect), signed or not."""
    for layout in _layouts(table):
        names = data.draw(st.permutations(sorted(layout.offsets)))
        block = data.draw(st.binary(min_size=layout.size, max_size=layout.size))
        unpack = table.unpacker(layout, names)
        assert unpack(block) == tuple(table.decode(n, block, layout.offsets[n]) for n in names)

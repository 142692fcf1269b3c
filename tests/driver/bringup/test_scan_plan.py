"""What scan and setup search, per protocol: the rates, factory ones first, and what the
angle-limit pair says about a 1.0 or SCS servo's mode (no servo needed)."""

from __future__ import annotations

import pytest

from driver.bringup.scan import plan
from driver.bringup.setup import _factory_first
from driver.bus import backend
from driver.cli.scan import PROTOCOL_CHOICES
from driver.errors import BusError
from driver.protocols import MODELS, PROTOCOLS


def test_every_protocol_is_searched_and_offered_on_the_command_line():
    assert set(PROTOCOL_CHOICES) == set(PROTOCOLS)
    assert {p for p, _ in plan()} == set(PROTOCOLS)


@pytest.mark.parametrize("protocol", sorted(PROTOCOLS))
def test_each_rate_searched_is_one_the_servos_take_and_the_table_can_write(protocol):
    takes = {b for m in MODELS.values() if m.protocol == protocol for b in m.baudrates}
    codes = set(backend(protocol).table.baud_codes.values())
    spec = PROTOCOLS[protocol]
    assert set(spec.scan_bauds) <= takes and set(spec.scan_bauds) <= codes
    assert set(spec.factory_bauds) <= set(spec.scan_bauds)


def test_protocol_1_0_is_searched_at_both_factory_rates_first():
    # The e-manual's defaults: Baud Rate 1 (1 Mbps) on the AX, 34 (57 600) on the MX.
    assert plan(["dynamixel1"])[:2] == [("dynamixel1", 1_000_000), ("dynamixel1", 57_600)]
    mixed = _factory_first(plan(["feetech-scs", "dynamixel1"], [9600, 57_600, 1_000_000]))
    assert mixed == [("feetech-scs", 1_000_000), ("dynamixel1", 1_000_000),
                     ("dynamixel1", 57_600), ("feetech-scs", 57_600), ("dynamixel1", 9600)]


def test_a_rate_no_protocol_asked_for_uses_is_named():
    with pytest.raises(BusError, match="no feetech-scs servo runs at 2000000 baud"):
        plan(["feetech-scs"], [2_000_000])


@pytest.mark.parametrize("protocol, low, high, mode", [
    ("dynamixel1", 0, 1023, "joint"),
    ("dynamixel1", 0, 0, "wheel"),  # e-manual: CW and CCW Angle Limit both 0
    ("dynamixel1", 4095, 4095, "multi-turn"),  # the MX's multi-turn mode
    ("feetech-scs", 20, 1000, "position"),
    ("feetech-scs", 0, 0, "PWM"),  # SCSCL: both angle limits 0, Goal Time the duty
    ("feetech-scs", None, 1000, ""),  # not read
])
def test_the_angle_limit_pair_is_the_mode(protocol, low, high, mode):
    assert PROTOCOLS[protocol].mode_name(None, low, high) == mode


def test_scan_with_no_port_searches_usb_adapters_only_and_says_how_long(monkeypatch, capsys):
    # A motherboard UART (no USB ids, as /dev/ttyS0 lists) is left alone unless named; the
    # USB adapter is searched, and the time the search takes is said before it starts.
    from serial.tools import list_ports_common

    from driver.bringup.scan import estimate_s
    from driver.cli import main
    from sim import SimulatedBus

    with SimulatedBus("dynamixel2", {3: "XL430-W250"}, baudrate=57_600) as adapter:
        usb = list_ports_common.ListPortInfo(adapter.port, skip_link_detection=True)
        usb.vid, usb.pid = 0x0403, 0x6014  # an FTDI FT232H, as in a U2D2
        uart = list_ports_common.ListPortInfo("/dev/ttyS0", skip_link_detection=True)
        monkeypatch.setattr("serial.tools.list_ports.comports", lambda: [uart, usb])
        code = main(["scan", "--protocol", "dynamixel2", "--baud", "57600"])
        expected_s = estimate_s([adapter.port], ["dynamixel2"], [57_600])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "not searching /dev/ttyS0 (no USB serial adapter" in err
    assert f"searching {adapter.port} takes about {expected_s:.0f} s" in err
    assert f"{adapter.port}: 1 servo" in out and "/dev/ttyS0" not in out

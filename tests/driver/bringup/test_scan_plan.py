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

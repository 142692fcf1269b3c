"""driver.protocols and sim.tables keep servo model data twice (the simulator may not import
the driver); here they must agree, figure by figure, with the vendors' manuals.

Where one was wrong: the STS Baud Rate codes follow Feetech's own SMS_STS headers
(5 = 76 800, 6 = 57 600, 7 = 38 400); the XL430-W250's speed and torque are rated at
11.1 V (ROBOTIS e-manual), not 12 V.
"""

from __future__ import annotations

import pytest

from driver import protocols as drv
from sim import tables as sim

NAMES = sorted(drv.MODELS)


def test_both_know_the_same_models():
    assert set(drv.MODELS) == set(sim.MODELS)


@pytest.mark.parametrize("name", NAMES)
def test_protocol_and_model_number(name):
    d, s = drv.MODELS[name], sim.MODELS[name]
    assert (d.protocol, d.model_number) == (s.protocol, s.model_number)


@pytest.mark.parametrize("name", NAMES)
def test_ticks_and_position_range(name):
    d, s = drv.MODELS[name], sim.MODELS[name]
    assert d.ticks_per_rev == s.ticks_per_rev
    low, high = {"dynamixel2": ("min_position_limit", "max_position_limit"),
                 "dynamixel1": ("cw_angle_limit", "ccw_angle_limit")}.get(
        s.protocol, ("min_angle_limit", "max_angle_limit"))
    # The widest limits the servo accepts are the model's position range.
    assert (d.min_position_ticks, d.max_position_ticks) == (s.table[low].lo, s.table[high].hi)


@pytest.mark.parametrize("name", NAMES)
def test_baud_rates(name):
    d, s = drv.MODELS[name], sim.MODELS[name]
    supported = {bps for code, bps in s.baud_rates.items() if s.table["baud_rate"].in_range(code)}
    assert set(d.baudrates) == supported


@pytest.mark.parametrize("name", NAMES)
def test_no_load_speed(name):
    d, s = drv.MODELS[name], sim.MODELS[name]
    assert d.no_load_speed_dps == pytest.approx(s.no_load_speed_rpm * 6.0, rel=1e-3)


@pytest.mark.parametrize("name", NAMES)
def test_nominal_voltage(name):
    d, s = drv.MODELS[name], sim.MODELS[name]
    assert d.rated_voltage_v == pytest.approx(s.nominal_voltage_v)


@pytest.mark.parametrize("name", NAMES)
def test_position_ticks(name):
    d, s = drv.MODELS[name], sim.MODELS[name]
    assert d.max_position_ticks - d.min_position_ticks + 1 == s.position_ticks


@pytest.mark.parametrize("name", NAMES)
def test_the_simulated_servo_rests_inside_the_drivers_range(name):
    from sim.protocols import make_servo

    d = drv.MODELS[name]
    servo = make_servo(sim.MODELS[name], 1)
    servo.refresh(0.0)
    assert d.min_position_ticks <= servo.get("present_position") <= d.max_position_ticks


def test_protocol_1_baud_codes_are_2_mbps_over_value_plus_1():
    for code, bps in sim.BAUD_RATES["dynamixel1"].items():
        assert abs(2_000_000 / (code + 1) - bps) / bps < 0.03  # a UART's tolerance


@pytest.mark.parametrize("name", [n for n in NAMES if sim.MODELS[n].protocol == "dynamixel1"])
def test_protocol_1_codes_past_the_formula_are_the_mxs_alone(name):
    # The e-manual's MX-28, MX-64 and MX-106 pages, Baud Rate (4), "For BPS over 250
    # values": 250 = 2 250 000, 251 = 2 500 000, 252 = 3 000 000 bps; the AX pages have
    # none (on an AX, 2 000 000 / (250 + 1) is some 7 968 bps, no rate of the table).
    d, s = drv.MODELS[name], sim.MODELS[name]
    past = {code: s.baud_rates[code] for code in (250, 251, 252) if code in s.baud_rates}
    mx = name.startswith("MX-")
    assert past == ({250: 2_250_000, 251: 2_500_000, 252: 3_000_000} if mx else {})
    assert ({2_250_000, 2_500_000, 3_000_000} <= set(d.baudrates)) is mx


def test_sts_baud_codes_are_feetechs():
    assert dict(sim.BAUD_RATES["feetech-sts"]) == {
        0: 1_000_000, 1: 500_000, 2: 250_000, 3: 128_000, 4: 115_200, 5: 76_800, 6: 57_600,
        7: 38_400}

"""Connect-time settings checks on Protocol 1.0 (AX / MX) and Feetech SCS servos, which have
no operating mode register: wheel mode is the angle-limit pair 0/0. Real SDKs, simulated
servos, a real pty."""

from __future__ import annotations

import pytest

from driver.bus import ServoConfigError, open_bus
from driver.bus.servoconfig import REFUSE, changes
from driver.errors import BusError, ServoTimeoutError
from sim import SimulatedBus
from tests.bench_headlines import assert_headlines, quick_run
from tests.driver.bus.conftest import bus_spec, servo_specs

CASES = {
    "dynamixel1": ({1: "AX-12A", 2: "MX-28"}, 512, ("cw_angle_limit", "ccw_angle_limit"),
                   "alarm_shutdown", "wheel mode"),
    "feetech-scs": ({1: "SCS0009", 2: "SCS15"}, 512, ("min_angle_limit", "max_angle_limit"),
                    "unloading_condition", "PWM mode"),
}


def _fix(sim, protocol, models, zero):
    with open_bus(bus_spec(protocol, sim.port), servo_specs(models, zero=zero),
                  check_settings=False) as bus:
        settings = bus.read_settings()
        for servo_id, findings in bus.review_settings(settings).items():
            bus.write_settings(servo_id, {r: new for r, (_, new) in changes(findings).items()})


@pytest.mark.parametrize("protocol", sorted(CASES))
def test_wheel_mode_and_no_overload_protection_refuse_the_start_and_configure_fixes_them(
        protocol):
    models, zero, (low, high), protection, mode_words = CASES[protocol]
    with SimulatedBus(protocol, models) as sim:
        sim.poke(1, low, 0)
        sim.poke(1, high, 0)  # wheel (PWM) mode
        sim.poke(2, protection, 0x04)  # overheating only: a blocked horn would burn
        bus = open_bus(bus_spec(protocol, sim.port), servo_specs(models, zero=zero))
        with pytest.raises(ServoConfigError) as info:
            bus.connect()
        text = str(info.value)
        assert "servo 1 (body_1): " in text and f"both angle limits 0: {mode_words}" in text
        assert "servo 2 (body_2): " in text and "no overload bit" in text
        assert sim.peek(1, "torque_enable") == 0  # nothing was turned on
        refused = {f.register for r in info.value.reports for f in r.findings
                   if f.severity == REFUSE}
        assert {high, protection} <= refused
        _fix(sim, protocol, models, zero)
        lo_ticks, hi_ticks = sim.peek(1, low), sim.peek(1, high)
        assert lo_ticks < zero < hi_ticks  # exactly the profile's range
        assert sim.peek(2, protection) & 0x20
        with open_bus(bus_spec(protocol, sim.port), servo_specs(models, zero=zero)) as bus:
            assert {i: sim.peek(i, "return_delay_time") for i in models} == {1: 0, 2: 0}
            bus.set_torque(on=True)
            bus.write_goals({1: zero + 40, 2: zero - 40})
            assert set(bus.read_feedback()) == {1, 2}


def test_mx_multi_turn_is_refused_and_a_speed_cap_warns():
    with SimulatedBus("dynamixel1", {1: "MX-64"}) as sim:
        sim.poke(1, "cw_angle_limit", 4095)  # both 4095: multi-turn
        bus = open_bus(bus_spec("dynamixel1", sim.port), servo_specs({1: "MX-64"}))
        with pytest.raises(ServoConfigError, match=r"both angle limits 4095: multi-turn mode"):
            bus.connect()
        sim.poke(1, "cw_angle_limit", 0)
        sim.poke(1, "moving_speed", 100)  # 100 x 0.114 rpm = 68 deg/s, under the 300 asked
        with (pytest.warns(UserWarning, match=r"Moving Speed \(register 32\) is 100 \(68 deg/s\)"),
              open_bus(bus_spec("dynamixel1", sim.port), servo_specs({1: "MX-64"}))):
            pass


def test_protocols_bench_section_reads_every_protocol_and_says_its_wire_bytes():
    from driver.bench import protocols

    # The same quick run test_every_protocol checks per protocol: no timing asserted.
    figures = quick_run("protocols")
    over = [v for k, v in figures.items() if k.endswith(": over_wire")]
    assert len(over) == len(protocols.cases())
    # 6 servos: BULK_READ 7 + 3N + N(6 + 20); in turn N(8 + 6 + 20) (1.0), N(8 + 6 + 26) (SCS).
    assert figures["dynamixel1 MX-28: bytes"] == 7 + 18 + 6 * 26
    assert figures["dynamixel1 AX-12A (in turn): bytes"] == 6 * 34
    assert figures["feetech-scs SCS0009 (in turn): bytes"] == 6 * 40
    assert figures["ratio"] == max(over)
    (head,) = assert_headlines(protocols, figures)  # what `spatialkey bench` prints first
    assert [label for label, _ in head.details] == protocols.labels(figures)


def test_a_protocol_1_servo_at_status_return_level_0_is_named_not_called_silent():
    with SimulatedBus("dynamixel1", {1: "AX-12A", 2: "MX-28"}) as sim:
        sim.poke(2, "status_return_level", 0)  # PING answered, READ not
        bus = open_bus(bus_spec("dynamixel1", sim.port), servo_specs({1: "AX-12A", 2: "MX-28"},
                                                                      zero=512))
        with pytest.raises(BusError, match=r"bus 'body' servo 2: answers PING but no READ: its "
                                           r"Status Return Level \(register 16, EEPROM\) is 0"):
            bus.connect()
        sim.inject("absent", 2)
        with pytest.raises(ServoTimeoutError, match=r"servo\(s\) 2 \(body_2\) do not answer"):
            open_bus(bus_spec("dynamixel1", sim.port),
                     servo_specs({1: "AX-12A", 2: "MX-28"}, zero=512)).connect()


def test_a_protocol_1_servo_whose_read_reply_came_late_once_is_not_called_level_0():
    # A loaded host: servo 2's reply to the model READ comes 0.5 s late (the pty allows
    # ~27 ms), then it answers on time again. It answers the PING that follows, as a level-0
    # servo would; READ again, it answers that too, so connect goes on.
    from driver.protocols.dynamixel1.bus import Dynamixel1Bus

    models = {1: "AX-12A", 2: "MX-28"}

    class RepliesLateOnce(Dynamixel1Bus):
        bare_pings = 0

        def _answers_bare_ping(self, servo_id):
            self.bare_pings += 1
            sim.clear_faults(servo_id)  # the simulator sends the late reply first
            return super()._answers_bare_ping(servo_id)

    with SimulatedBus("dynamixel1", models) as sim:
        sim.inject("delay_reply", servo_id=2, delay_s=0.5)
        with RepliesLateOnce(bus_spec("dynamixel1", sim.port),
                             servo_specs(models, zero=512)) as bus:
            assert bus.bare_pings == 1  # servo 2's first READ missed, and only that
            assert bus.read_positions() == {i: sim.peek(i, "present_position") for i in models}

"""The servos' own settings, checked at connect and written by `write_settings`, on both
protocols: real SDKs against the simulator through its pty. Each bad setting a servo
can be left in refuses the start with its own message, with torque never turned on.
The module's single buses share one simulator process, each reset fresh for a test."""

from __future__ import annotations

import dataclasses
import re
import warnings
from typing import ClassVar

import pytest

from driver.bus import RigBus, ServoConfigError, ServoConfigWarning, backend, open_bus
from driver.bus.servoconfig import WIDE, changes
from driver.errors import BusError
from driver.protocols import PROTOCOLS
from sim import SimulatedBus
from sim import tables as sim_tables
from tests.driver.bus.conftest import bus_spec, servo_specs
from tests.driver.bus.test_rigbus import two_buses, two_sims  # noqa: F401 (fixtures)
from tests.sim.helpers import fresh_in, served_together

SLACK_MS = 250.0  # roomy reply timeouts: the CI machine is shared
# For the tests whose servo never answers a read or write (Status Return Level 0): each of
# its timeouts, and the quiet wait after it, is waited out whole (at SLACK_MS one such
# test took ~10 s). Still 3x the product's own margin on a pty; the servos that do answer
# are read again if a reply misses it.
SILENT_SLACK_MS = 75.0
# A wheel-mode servo also has a Goal Speed: its warning is not what those tests are about.
pytestmark = pytest.mark.filterwarnings("ignore::driver.bus.ServoConfigWarning")


def _bus_configs():
    """Every bus this module's tests run on: (protocol, {id: model})."""
    yield from ((c.PROTOCOL, c.MODELS) for c in (TestDynamixel, TestFeetech))
    yield from ((protocol, models) for protocol, (models, *_) in WIDE_CASES.items())
    yield from ((protocol, _noisy_models(model)) for protocol, (model, *_) in NOISY.items())


def _bus_key(protocol: str, models: dict[int, str]) -> tuple:
    return protocol, tuple(models.items())


@pytest.fixture(scope="module")
def module_sims():
    """Every bus of `_bus_configs`, each its own pty and servos, served by one simulator
    process for the module (`SimulatedBus.start_together`); tests take theirs through
    `fresh_sim`."""
    with served_together({_bus_key(protocol, models): SimulatedBus(protocol, models,
                                                                   name=f"{protocol}-{k}")
                          for k, (protocol, models) in enumerate(_bus_configs())}) as sims:
        yield sims


def fresh_sim(module_sims, protocol: str, models: dict[int, str]) -> SimulatedBus:
    """The module's bus of `models` on `protocol`, fresh for this test (`fresh`): every
    servo as it started, every fault cleared, every counter zero."""
    return fresh_in(module_sims, _bus_key(protocol, models))


class SettingsContract:
    PROTOCOL: str
    MODELS: ClassVar[dict[int, str]]
    CASES: ClassVar[list[tuple[dict, str]]]  # (pokes into servo 2, the message it refuses with)
    WARN: ClassVar[tuple[dict, str]]
    LEVEL: ClassVar[tuple[str, int]]

    @pytest.fixture
    def sim(self, module_sims):
        return fresh_sim(module_sims, self.PROTOCOL, self.MODELS)

    def open(self, sim, specs=None, *, slack_ms: float = SLACK_MS, **options):
        return open_bus(bus_spec(self.PROTOCOL, sim.port), specs or servo_specs(self.MODELS),
                        timeout_slack_ms=slack_ms, **options)

    def fix(self, sim, specs=None, *, slack_ms: float = SLACK_MS):
        """What `spatialkey configure` does, through the bus API: read, review, write."""
        with self.open(sim, specs, check_settings=False, slack_ms=slack_ms) as bus:
            settings = bus.read_settings()
            level, needed = self.LEVEL
            for servo_id, findings in bus.review_settings(settings).items():
                values = settings[servo_id]
                bus.write_settings(servo_id, {r: new for r, (_, new) in changes(findings).items()},
                                   replies=values is not None and values[level] >= needed)

    def test_factory_servos_connect_and_only_their_wide_limits_warn(self, sim):
        with self.open(sim) as bus:
            reviews = bus.review_settings(bus.read_settings())
            assert {(f.register, f.severity) for fs in reviews.values() for f in fs} == {
                (name, WIDE) for name in PROTOCOLS[self.PROTOCOL].limit_registers}

    @pytest.mark.parametrize("case", range(8))
    def test_each_bad_setting_refuses_the_start_with_its_message(self, sim, case):
        pokes, message = self.CASES[case]
        for field, value in pokes.items():
            sim.poke(2, field, value)
        before = sim.peek(2, "present_position")
        bus = self.open(sim)
        with pytest.raises(ServoConfigError, match=rf"\n  bus 'body' servo 2 \(body_2\): "
                                                   rf"{message}") as info:
            bus.connect()
        error = info.value
        assert "refusing to start: 1 servo is not set up the way the profile needs" in str(error)
        assert str(error).endswith("Fix: run `spatialkey configure PROFILE`: it shows every "
                                   "register it would change and asks before writing them "
                                   "(with torque off)")
        assert (error.bus, error.servo_id) == ("body", 2)
        assert [sim.peek(i, "torque_enable") for i in self.MODELS] == [0] * len(self.MODELS)
        assert sim.peek(2, "present_position") == before
        self.fix(sim)
        with self.open(sim) as bus:
            assert bus.ids == tuple(self.MODELS)

    def test_every_servo_and_register_is_named_in_one_error(self, sim):
        (first, m1), (second, m2) = self.CASES[:2]
        for field, value in {**first, **second}.items():
            sim.poke(3, field, value)
        for field, value in self.CASES[2][0].items():
            sim.poke(1, field, value)
        with pytest.raises(ServoConfigError) as info:
            self.open(sim).connect()
        lines = str(info.value).splitlines()
        assert lines[0].startswith("refusing to start: 2 servos are not set up")
        assert re.match(rf"  bus 'body' servo 1 \(body_1\): {self.CASES[2][1]}", lines[1])
        assert re.match(rf"  bus 'body' servo 3 \(body_3\): {m1}.*; {m2}", lines[2])
        assert [r.servo_id for r in info.value.reports] == [1, 3]

    def test_a_servo_found_with_torque_on_is_named_so_and_left_alone(self, sim):
        pokes, message = self.CASES[1]
        for field, value in pokes.items():
            sim.poke(2, field, value)
        sim.poke(2, "torque_enable", 1)
        with pytest.raises(ServoConfigError, match=rf"servo 2 \(body_2\): {message}.* \(its "
                                                   r"torque was already on before this start, "
                                                   r"and is left so\)\n"):
            self.open(sim).connect()
        assert [sim.peek(i, "torque_enable") for i in self.MODELS] == [0, 1, 0]

    def test_a_homing_offset_the_profile_declares_passes_and_another_refuses(self, sim):
        specs = [dataclasses.replace(s, homing_offset=120) if s.id == 2 else s
                 for s in servo_specs(self.MODELS)]
        with pytest.raises(ServoConfigError, match=r"servo 2 \(body_2\): Homing Offset "
                                                   r"\(register \d+\) is 0, needs 120 \(the "
                                                   r"profile's homing_offset\): every angle "
                                                   r"would be -10.5 deg off"):
            self.open(sim, specs).connect()
        sim.poke(2, "homing_offset", 120)
        with self.open(sim, specs) as bus:
            assert bus.ids == tuple(self.MODELS)

    def test_a_speed_cap_below_the_profile_only_warns(self, sim):
        pokes, message = self.WARN
        for field, value in pokes.items():
            sim.poke(1, field, value)
        bus = self.open(sim)
        with pytest.warns(ServoConfigWarning, match=rf"^bus 'body' servo 1 \(body_1\): {message}"
                                                    r".*; `spatialkey configure PROFILE` resets"):
            bus.connect()
        assert bus.warnings and bus.warnings[0].startswith("bus 'body' servo 1")
        bus.close()

    def test_what_write_settings_writes_lasts_a_power_cycle_and_torque_stays_off(self, sim):
        sim.poke(2, "torque_enable", 1)
        for pokes, _ in self.CASES:
            for field, value in pokes.items():
                if field in PROTOCOLS[self.PROTOCOL].settings_registers and field != self.LEVEL[0]:
                    sim.poke(2, field, value)
        self.fix(sim)
        assert sim.peek(2, "torque_enable") == 0
        sim.inject("brownout")
        with self.open(sim) as bus:  # connects: every setting survived
            low, high = bus.tick_limits(2)
        assert self.limits(sim, 2) == (low, high)  # exactly the profile's range

    @pytest.mark.slow
    def test_a_servo_that_does_not_confirm_writes_is_refused_and_fixed_blind(self, sim):
        level, needed = self.LEVEL
        sim.poke(2, level, 0)
        with pytest.raises(ServoConfigError, match=rf"servo 2 \(body_2\): .*\(register "
                                                   rf"{backend(self.PROTOCOL).table[level].address}"
                                                   r"\) is "):
            self.open(sim, slack_ms=SILENT_SLACK_MS).connect()
        self.fix(sim, slack_ms=SILENT_SLACK_MS)
        assert sim.peek(2, level) == needed
        self.open(sim).connect().close()


class TestDynamixel(SettingsContract):
    PROTOCOL = "dynamixel2"
    MODELS: ClassVar = {1: "XL430-W250", 2: "XM430-W350", 3: "XL330-M288"}
    LEVEL = ("status_return_level", 2)
    CASES: ClassVar = [
        ({"operating_mode": 1, "goal_velocity": 100},
         r"Operating Mode \(register 11\) is 1 \(velocity control\), needs 3 \(position "
         r"control\): goals are ignored and the servo drives its Goal Velocity instead, so it "
         r"may move as soon as torque is on"),
        ({"drive_mode": 1},
         r"Drive Mode \(register 10\) is 0x01 \(reverse bit set\), needs the reverse bit clear "
         r"\(the profile's drive_reverse = false\): every angle would be mirrored"),
        ({"max_position_limit": 2500},
         r"Max Position Limit \(register 48\) is 2500, needs at least 3072 \(the profile's 90 "
         r"deg\): the servo refuses goals past it, so the joint would stop short"),
        ({"min_position_limit": 1500},
         r"Min Position Limit \(register 52\) is 1500, needs at most 1024 \(the profile's -90 "
         r"deg\)"),
        ({"homing_offset": -100},
         r"Homing Offset \(register 20\) is -100, needs 0 \(the profile's homing_offset\): "
         r"every angle would be -8.8 deg off"),
        ({"operating_mode": 4},
         r"Operating Mode \(register 11\) is 4 \(extended position control\), needs 3 "
         r"\(position control\): positions count whole turns and the servo's own limits do not "
         r"apply"),
        ({"shutdown": 0x04},
         r"Shutdown \(register 63\) is 0x04 \(no overload bit\), needs the overload bit 0x20 "
         r"set: a blocked horn would push at full torque"),
        ({"pwm_limit": 0},
         r"PWM Limit \(register 36\) is 0, needs more than 0 \(885 is full power\): the motor "
         r"gets no power"),
    ]
    WARN = ({"profile_velocity": 20},
            r"Profile Velocity \(register 112\) is 20 \(27 deg/s\), needs 0 \(no cap\) or at "
            r"least the profile's max_speed_dps 300: it caps the servo at 27 deg/s")

    @staticmethod
    def limits(sim, servo_id):
        return sim.peek(servo_id, "min_position_limit"), sim.peek(servo_id, "max_position_limit")

    @pytest.mark.parametrize(("value", "message"), [
        (5, r"Bus Watchdog \(register 98\) is 5 \(100 ms\), needs 0 \(off\): a host pause "
            r"longer than that would freeze the figure"),
        (255, r"Bus Watchdog \(register 98\) is 255 \(tripped\), needs 0 \(off\): the servo "
              r"refuses every goal until it is written 0"),
    ])
    def test_an_armed_or_tripped_bus_watchdog_refuses(self, sim, value, message):
        sim.poke(2, "bus_watchdog", value)
        with pytest.raises(ServoConfigError, match=rf"servo 2 \(body_2\): {message}"):
            self.open(sim).connect()

    @pytest.mark.parametrize(("level", "message"), [
        (1, r"Status Return Level \(register 68\) is 1 \(replies to PING and READ only\), "
            r"needs 2 \(a reply to every instruction\): writes such as torque on would go "
            r"unconfirmed"),
        (0, r"Status Return Level \(register 68\) is unreadable \(the servo answers PING, not "
            r"READ\), needs 2"),
    ])
    def test_a_status_return_level_below_2_refuses(self, sim, level, message):
        sim.poke(2, "status_return_level", level)
        with pytest.raises(ServoConfigError, match=rf"servo 2 \(body_2\): {message}"):
            self.open(sim, slack_ms=SILENT_SLACK_MS).connect()

    def test_a_time_based_profile_warns(self, sim):
        sim.poke(1, "drive_mode", 4)
        sim.poke(1, "profile_velocity", 500)
        with pytest.warns(ServoConfigWarning, match=r"Profile Velocity \(register 112\) is 500 "
                                                    r"ms \(time-based profile, Drive Mode bit 2\)"
                                                    r".*a move lasting 500 ms"):
            self.open(sim).connect().close()

    def test_torque_on_by_goal_update_refuses_and_configure_clears_only_that_bit(self, sim):
        sim.poke(2, "drive_mode", 0x08)
        sim.poke(3, "drive_mode", 0x08 | 0x04)  # with a time-based profile, which stays
        with pytest.raises(ServoConfigError) as info:
            self.open(sim).connect()
        lines = str(info.value).splitlines()
        for line, value in zip(lines[1:3], ("0x08", "0x0c"), strict=True):
            assert (f"Drive Mode (register 10) is {value} (bit 3 set: Torque On by Goal "
                    "Update), needs bit 3 clear: a goal written to the servo while it is limp "
                    "would turn its torque on") in line, line
        assert [r.servo_id for r in info.value.reports] == [2, 3]
        assert [sim.peek(i, "torque_enable") for i in self.MODELS] == [0, 0, 0]
        self.fix(sim)
        assert [sim.peek(i, "drive_mode") for i in self.MODELS] == [0, 0, 0x04]
        with self.open(sim) as bus:
            bus.write_goals({2: 2100})  # limp, and stays so
            assert sim.peek(2, "torque_enable") == 0

    def test_torque_on_by_goal_update_and_a_wrong_reverse_bit_are_fixed_in_one_write(self, sim):
        specs = [dataclasses.replace(s, drive_reverse=True) for s in servo_specs(self.MODELS)]
        sim.poke(1, "drive_mode", 0x08)
        with pytest.raises(ServoConfigError, match=r"servo 1 \(body_1\): Drive Mode \(register "
                                                   r"10\) is 0x08 \(reverse bit clear\).*; Drive "
                                                   r"Mode \(register 10\) is 0x08 \(bit 3 set"):
            self.open(sim, specs).connect()
        self.fix(sim, specs)
        assert [sim.peek(i, "drive_mode") for i in self.MODELS] == [1, 1, 1]
        self.open(sim, specs).connect().close()

    def test_a_reverse_drive_the_profile_declares_passes(self, sim):
        specs = [dataclasses.replace(s, drive_reverse=True) for s in servo_specs(self.MODELS)]
        with pytest.raises(ServoConfigError, match=r"Drive Mode \(register 10\) is 0x00 "
                                                   r"\(reverse bit clear\), needs the reverse "
                                                   r"bit set"):
            self.open(sim, specs).connect()
        self.fix(sim, specs)
        assert [sim.peek(i, "drive_mode") for i in self.MODELS] == [1, 1, 1]
        self.open(sim, specs).connect().close()


class _Interrupted(dict):
    """Settings whose writing is interrupted (Ctrl-C) after the first register."""

    def items(self):
        yield next(iter(super().items()))
        raise KeyboardInterrupt


class TestFeetech(SettingsContract):
    PROTOCOL = "feetech-sts"
    MODELS: ClassVar = {1: "STS3215", 2: "STS3215", 3: "STS3215"}
    LEVEL = ("response_status_level", 1)
    CASES: ClassVar = [
        ({"operating_mode": 1, "goal_speed": 800},
         r"Operating Mode \(register 33\) is 1 \(wheel mode\), needs 0 \(position mode\): goals "
         r"are ignored and the servo spins at its Goal Speed as soon as torque is on"),
        ({"max_torque_limit": 0},
         r"Max Torque \(register 16\) is 0, needs more than 0 \(1000 is full torque\): the servo "
         r"has no torque at power-on, so the joint would hang limp"),
        ({"max_angle_limit": 2500},
         r"Max Angle Limit \(register 11\) is 2500, needs at least 3072 \(the profile's 90 "
         r"deg\): the servo refuses goals past it"),
        ({"min_angle_limit": 1500},
         r"Min Angle Limit \(register 9\) is 1500, needs at most 1024"),
        ({"homing_offset": 100},
         r"Homing Offset \(register 31\) is 100, needs 0 \(the profile's homing_offset\): every "
         r"angle would be \+8.8 deg off"),
        ({"operating_mode": 3},
         r"Operating Mode \(register 33\) is 3 \(step mode\), needs 0 \(position mode\): every "
         r"goal is a move relative to wherever the horn is"),
        ({"unloading_condition": 0x04},
         r"Unloading Condition \(register 19\) is 0x04 \(no overload bit\), needs the overload "
         r"bit 0x20 set"),
        ({"torque_limit": 0},
         r"Torque Limit \(register 48\) is 0, needs more than 0 \(Max Torque, 1000\): the servo "
         r"has no torque"),
    ]
    WARN = ({"goal_speed": 500},
            r"Goal Speed \(register 46\) is 500 ticks/s \(44 deg/s\), needs 0 \(no cap\) or at "
            r"least the profile's max_speed_dps 300")

    @staticmethod
    def limits(sim, servo_id):
        return sim.peek(servo_id, "min_angle_limit"), sim.peek(servo_id, "max_angle_limit")

    def test_both_angle_limits_0_is_multi_turn_and_refuses(self, sim):
        sim.poke(2, "min_angle_limit", 0)
        sim.poke(2, "max_angle_limit", 0)
        with pytest.raises(ServoConfigError, match=r"Max Angle Limit \(register 11\) is 0 \(both "
                                                   r"angle limits 0: multi-turn\), needs at least "
                                                   r"3072 \(the profile's 90 deg\): positions "
                                                   r"count whole turns and no limit applies"):
            self.open(sim).connect()

    def test_a_response_status_level_0_refuses(self, sim):
        sim.poke(2, "response_status_level", 0)
        with pytest.raises(ServoConfigError, match=r"Response Status Level \(register 8\) is 0 "
                                                   r"\(replies to PING and READ only\), needs 1"):
            self.open(sim).connect()

    def test_lock_is_closed_again_after_writing_even_when_interrupted(self, sim):
        sim.poke(2, "lock", 1)
        sim.poke(2, "torque_enable", 1)
        with self.open(sim, check_settings=False) as bus:
            with pytest.raises(KeyboardInterrupt):
                bus.write_settings(2, _Interrupted(operating_mode=0, homing_offset=0))
            assert (sim.peek(2, "lock"), sim.peek(2, "torque_enable")) == (1, 0)
            bus.write_settings(2, {"homing_offset": 33})
            assert (sim.peek(2, "lock"), sim.peek(2, "homing_offset")) == (1, 33)


@pytest.mark.parametrize("protocol", ["dynamixel2", "feetech-sts"])
def test_the_registers_read_agree_with_the_simulators_tables(protocol):
    table = backend(protocol).table
    model = next(m for m in sim_tables.MODELS.values() if m.protocol == protocol)
    for name in PROTOCOLS[protocol].settings_registers:
        field = model.table[name]
        assert (table[name].address, table[name].size) == (field.address, field.size), name
        signed = field.signed or field.sign_bit is not None
        assert (table[name].sign_bit is not None) == signed, name


@pytest.mark.parametrize("name", sorted(sim_tables.MODELS))
def test_the_homing_offset_range_agrees_with_the_simulators_tables(name):
    from driver.protocols import MODELS

    field = sim_tables.MODELS[name].table.by_name.get("homing_offset")
    if field is None:  # Protocol 1.0 and the SCS have none: a profile may expect none
        assert MODELS[name].max_homing_offset == 0
        return
    assert (field.lo, field.hi) == (-MODELS[name].max_homing_offset, MODELS[name].max_homing_offset)


def test_servos_on_every_bus_are_named_in_one_error_naming_the_profile(two_buses):  # noqa: F811
    profile, sims = two_buses
    sims["left"].poke(2, "operating_mode", 1)
    sims["right"].poke(1, "operating_mode", 1)
    with pytest.raises(ServoConfigError) as info:
        RigBus(profile, timeout_slack_ms=SLACK_MS).connect()
    lines = str(info.value).splitlines()
    assert lines[0].startswith("refusing to start: 2 servos are not set up")
    assert lines[1].startswith("  bus 'left' servo 2 (left_2): Operating Mode (register 11) is 1")
    assert lines[2].startswith("  bus 'right' servo 1 (right_1): Operating Mode (register 33) is "
                               "1 (wheel mode)")
    assert lines[3].startswith(f"Fix: run `spatialkey configure {profile.path}`: ")
    assert {s.peek(i, "torque_enable") for s in sims.values() for i in (1, 2)} == {0}


# (models, zero, the limits' label, their registers (low, high))
WIDE_CASES = {
    "dynamixel2": ({1: "XL430-W250", 2: "XM430-W350"}, 2048, "Min/Max Position Limit", (52, 48)),
    "feetech-sts": ({1: "STS3215", 2: "STS3215"}, 2048, "Min/Max Angle Limit", (9, 11)),
    "dynamixel1": ({1: "MX-28", 2: "MX-64"}, 2048, "CW/CCW Angle Limit", (6, 8)),
    "feetech-scs": ({1: "SCS0009", 2: "SCS15"}, 512, "Min/Max Angle Limit", (9, 11)),
}


@pytest.mark.parametrize("protocol", sorted(WIDE_CASES))
def test_own_limits_wider_than_the_profile_warn_once_per_bus_and_configure_narrows_them(
        module_sims, protocol):
    """A servo left at its factory range would obey a goal corrupted on the wire past the
    profile's range (a checksum misses some corruptions): connect says so, once for the bus,
    and configure sets the servo's own limits to exactly the profile's range."""
    models, zero, names, (low_at, high_at) = WIDE_CASES[protocol]
    specs = servo_specs(models, zero=zero)
    low, high = PROTOCOLS[protocol].limit_registers
    sim = fresh_sim(module_sims, protocol, models)
    sim.poke(2, high, specs[1].tick_limits[1])  # servo 2: only its low limit is wider
    factory = {i: (sim.peek(i, low), sim.peek(i, high)) for i in models}
    bus = open_bus(bus_spec(protocol, sim.port), specs, timeout_slack_ms=SLACK_MS)
    with pytest.warns(ServoConfigWarning) as record:
        bus.connect()
    limits = {i: bus.tick_limits(i) for i in models}
    bus.close()
    wide = [str(w.message) for w in record if "wider than the profile's range" in
            str(w.message)]
    (a, b), (c, d) = limits.values()
    assert wide == [
        f"bus 'body': 2 servos hold their own {names} (registers {low_at}, {high_at}) wider "
        f"than the profile's range, in ticks: 1 (body_1) {factory[1][0]}..{factory[1][1]} "
        f"for {a}..{b}, 2 (body_2) {factory[2][0]}..{factory[2][1]} for {c}..{d}; a servo's "
        "own limits are its last guard against a goal corrupted on the wire past the "
        "checksum. `spatialkey configure PROFILE` sets them to the profile's range"]
    with open_bus(bus_spec(protocol, sim.port), specs, check_settings=False) as bus:
        settings = bus.read_settings()
        for servo_id, findings in bus.review_settings(settings).items():
            bus.write_settings(servo_id, {r: new for r, (_, new) in changes(findings).items()})
    assert {i: (sim.peek(i, low), sim.peek(i, high)) for i in models} == limits
    with warnings.catch_warnings():
        warnings.simplefilter("error", ServoConfigWarning)
        open_bus(bus_spec(protocol, sim.port), specs).connect().close()


# Eight servos a bus, and a bit error rate at which about 2 settings reads in 5 come back
# corrupted on each protocol (Dynamixel X reads 107 bytes a servo, Protocol 1.0 31).
NOISY = {"dynamixel2": ("XL430-W250", 2048, 5e-4), "dynamixel1": ("MX-28", 2048, 1.4e-3),
         "feetech-sts": ("STS3215", 2048, 1e-3), "feetech-scs": ("SCS15", 512, 1e-3)}


def _noisy_models(model: str) -> dict[int, str]:
    return dict.fromkeys(range(1, 9), model)


@pytest.mark.parametrize("protocol", sorted(NOISY))
def test_settings_are_read_through_line_noise_and_corrupt_replies_are_named_as_noise(
        module_sims, protocol):
    """On a noisy line the settings are read again until a reply comes whole, rather than
    a servo being judged by a reply that never came (a Protocol 1.0 bus at a bit error rate
    of 7e-4 was refused as "Status Return Level unreadable"); a servo whose every reply
    is corrupt is named as noise, never as a setting configure would write blind."""
    model, zero, bit_error_rate = NOISY[protocol]
    models = _noisy_models(model)
    sim = fresh_sim(module_sims, protocol, models)
    with open_bus(bus_spec(protocol, sim.port), servo_specs(models, zero=zero),
                  check_settings=False) as bus:
        clean = bus.read_settings()
        sim.inject("line_noise", bit_error_rate=bit_error_rate)
        for _ in range(10):
            # Every servo read (a reply whose flips cancel out in the checksum may still
            # differ: that no checksum catches, which is why the servos' own limits matter).
            assert None not in bus.read_settings().values()
        assert bus.stats.corrupt + bus.stats.timeouts > 10  # the noise was there
        sim.clear_faults()
        sim.inject("corrupt_reply", servo_id=2)
        with pytest.raises(BusError, match=r"^bus 'body' servo 2: servo\(s\) 2 \(body_2\): no "
                                           r"read of their settings came whole in 11 tries: "
                                           r"corrupted replies \(noise on the line\?\); check "
                                           r"the cable"):
            bus.read_settings()
        sim.clear_faults()
        assert bus.read_settings() == clean

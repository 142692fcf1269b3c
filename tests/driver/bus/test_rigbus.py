"""RigBus over several buses, and `--sim`'s child-process simulator."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import pytest

from driver.bus import FeedbackTimeout, RigBus
from driver.errors import BusError, PortError, SafetyStop
from driver.profile import load_profile
from driver.simlaunch import simulated_ports
from sim import SimulatedBus
from tests.bench_headlines import assert_headlines
from tests.sim.helpers import fresh, start_all, wait_for

PROFILES = Path(__file__).resolve().parents[3] / "hw_profiles"

TWO_BUSES = """
name = "two_buses"

[buses.left]
protocol = "dynamixel2"
port = "/dev/ttyUSB0"
baudrate = 1000000

[buses.right]
protocol = "feetech-sts"
port = "/dev/ttyUSB1"
baudrate = 1000000
"""
SERVO = """
[servos.{name}]
bus = "{bus}"
id = {id}
model = "{model}"
zero = 2048
direction = 1
min_deg = -90.0
max_deg = 90.0
max_speed_dps = 200.0

[joints.{name}_joint]
axes = "z"
servos = ["{name}"]
"""
MODELS = {"left": "XL430-W250", "right": "STS3215"}


@pytest.fixture(scope="module")
def two_sims(tmp_path_factory):
    """The profile's file and the two buses' simulators (one process each), started
    together for the module; `two_buses` gives each test fresh servos on them."""
    path = tmp_path_factory.mktemp("two_buses") / "two_buses.toml"
    path.write_text(TWO_BUSES + "".join(
        SERVO.format(name=f"{bus}_{i}", bus=bus, id=i, model=model)
        for bus, model in MODELS.items() for i in (1, 2)))
    sims = {"left": SimulatedBus("dynamixel2", {1: MODELS["left"], 2: MODELS["left"]}),
            "right": SimulatedBus("feetech-sts", {1: MODELS["right"], 2: MODELS["right"]})}
    start_all(sims.values())
    try:
        yield load_profile(path), sims
    finally:
        for sim in sims.values():
            sim.stop()


@pytest.fixture
def two_buses(two_sims):
    """The two-bus profile on its simulators, every servo fresh and every fault cleared
    (`sim.SimulatedBus.reset`), and the simulators by bus."""
    profile, sims = two_sims
    fresh(sims.values())
    return profile.with_ports({b: s.port for b, s in sims.items()}), sims


def test_buses_are_worked_in_parallel_so_a_tick_costs_the_slowest(two_buses):
    profile, sims = two_buses
    # Generous reply timeouts: the delay below makes a slow servo, not a silent one.
    with RigBus(profile, timeout_slack_ms=5000) as rig:
        rig.set_torque(["left_1", "left_2", "right_1", "right_2"], on=True)
        goals = {"left_1": 2300, "left_2": 1800, "right_1": 2300, "right_2": 1800}
        rig.write_goals(goals)
        assert wait_for(lambda: rig.read_positions() == goals)
        delay_s = 1.0
        for sim in sims.values():
            sim.inject("delay_reply", servo_id=2, delay_s=delay_s)
        before = rig.stats
        start = time.monotonic()
        feedback = rig.read_feedback()
        elapsed_s = time.monotonic() - start
        assert {n: f.position_ticks for n, f in feedback.items()} == goals
        for name, after in rig.stats.items():  # one sync read each, waited for, not retried
            assert after.sync_reads == before[name].sync_reads + 1
            assert after.retries == before[name].retries
    # Each bus waited for its slow servo; one after the other would take 2 s.
    assert delay_s <= elapsed_s < 1.7 * delay_s


def test_a_goal_refused_on_one_bus_moves_no_bus(two_buses):
    profile, sims = two_buses
    with RigBus(profile) as rig:
        before = {b: s.stats()["packets_in"] for b, s in sims.items()}
        with pytest.raises(SafetyStop, match=r"bus 'right' servo 2 \(right_2\): goal 4000"):
            rig.write_goals({"left_1": 2100, "right_1": 2100, "right_2": 4000})
        assert {b: s.stats()["packets_in"] for b, s in sims.items()} == before


def test_a_servo_lost_on_one_bus_is_named_with_everything_else_read(two_buses):
    profile, sims = two_buses
    with RigBus(profile) as rig:
        sims["right"].inject("absent", servo_id=1)
        with pytest.raises(FeedbackTimeout,
                           match=r"bus 'right' servo 1: servo\(s\) 1 \(right_1\)") as info:
            rig.read_feedback()
        assert set(info.value.by_name) == {"left_1", "left_2", "right_2"}
        rig.set_torque(["left_1_joint"], on=True)  # by joint name; the rest still works
        assert [sims["left"].peek(i, "torque_enable") for i in (1, 2)] == [1, 0]


def test_feedback_in_two_halves_on_every_bus_by_name(two_buses):
    profile, sims = two_buses
    with RigBus(profile) as rig:
        rig.begin_feedback(["left_2", "right_1"])
        assert set(rig.finish_feedback()) == {"left_2", "right_1"}
        sims["right"].inject("absent", servo_id=1)
        rig.begin_feedback()
        with pytest.raises(FeedbackTimeout, match=r"bus 'right' servo 1") as info:
            rig.finish_feedback()
        assert set(info.value.by_name) == {"left_1", "left_2", "right_2"}


def test_torque_off_names_by_servo_what_it_could_not_reach_on_every_bus(two_buses):
    profile, sims = two_buses
    with RigBus(profile) as rig:
        rig.set_torque(on=True)
        sims["right"].inject("absent", servo_id=2)
        sims["left"].inject("vanish_port")
        with pytest.raises(BusError) as info:
            rig.set_torque(on=False)
        assert sorted(info.value.failures) == ["left_1", "left_2", "right_2"]
        assert isinstance(info.value.failures["left_1"], PortError)
        assert [sims["right"].peek(i, "torque_enable") for i in (1, 2)] == [0, 1]


@pytest.mark.parametrize("profile_name", ["dxl_figure.toml", "so101_follower.toml"])
def test_simulated_ports_runs_a_shipped_profile(profile_name):
    profile = load_profile(PROFILES / profile_name)
    with simulated_ports(profile) as simulated:
        assert [b.name for b in simulated.buses] == [b.name for b in profile.buses]
        assert all(b.port != o.port for b, o in zip(simulated.buses, profile.buses, strict=True))
        rig = RigBus(simulated).connect()
        assert set(rig.read_positions()) == {s.name for s in profile.servos}
    # The child is gone with its ptys: the still-open bus finds its port dead.
    with pytest.raises(PortError):
        rig.read_positions()
    rig.close()


def test_simulated_ports_reports_a_simulator_that_fails(tmp_path):
    profile = load_profile(PROFILES / "dxl_figure.toml")
    missing = dataclasses.replace(profile, path=tmp_path / "gone.toml")
    with (pytest.raises(PortError, match=r"simulator exited .*before reporting its ports; "
                                         r"it said: .*gone\.toml"),
          simulated_ports(missing)):
        pass


@pytest.mark.slow
def test_buses_bench_section_runs_two_and_four_simulated_buses():
    from driver.bench import buses

    figures = buses.run(quick=True)  # no timing asserted: the bench reports, tests don't
    heads = assert_headlines(buses, figures)  # what `spatialkey bench` prints first
    assert figures["servos_per_bus"] == 10
    assert figures["ratio"] == pytest.approx(
        figures["two_buses_sequential_ms"] / figures["two_buses_parallel_ms"])
    for layout in ("even", "uneven", "slow"):
        assert figures[f"{layout}_tick_vs_busiest"] == pytest.approx(
            figures[f"{layout}_tick_ms"] / figures[f"{layout}_busiest_tick_ms"])
        assert figures[f"{layout}_cpu_share"] > 0 and figures[f"{layout}_cpu_sims_ms"] > 0
    assert figures["even_procs_tick_vs_busiest"] > 0  # the same with a process per bus
    assert figures["loop_alone_vs_four"] == pytest.approx(
        figures["loop_alone_hz"] / figures["loop_four_hz"])
    assert figures["loop_four_hz"] > 0 and figures["loop_alone_hz"] > 0
    assert [h.ratio for h in heads] == [figures["even_tick_vs_busiest"],
                                        figures["uneven_tick_vs_busiest"],
                                        figures["slow_tick_vs_busiest"],
                                        figures["loop_alone_vs_four"],
                                        figures["parallel_vs_one"]]


@pytest.mark.parametrize("call", ["read_feedback", "read_positions", "set_torque", "connect"])
def test_a_closed_rig_refuses_work_with_a_bus_error(two_buses, call):
    profile, _ = two_buses
    rig = RigBus(profile).connect()
    rig.close()
    rig.close()  # idempotent
    with pytest.raises(BusError, match=r"closed; open a new RigBus"):
        getattr(rig, call)()
    with pytest.raises(BusError, match=r"closed"):
        rig.write_goals({"left_1": 2048, "right_1": 2048})

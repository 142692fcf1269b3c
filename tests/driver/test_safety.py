"""Safety: limits are never exceeded, the speed clamp holds for any goal sequence,
bumpless start ramps from the present position, the watchdog and torque policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driver.errors import SafetyStop
from driver.events import EVENTS
from driver.kinematics import joint_rotation
from driver.profile import load_profile
from driver.safety import (
    MAX_STEP_DT_S,
    START_TOLERANCE_DEG,
    Limits,
    RunningChecks,
    Watchdog,
    start,
    step,
)
from driver.tickmath import TickMath
from spatialkey import KeyframeSet

SHIPPED = Path(__file__).resolve().parents[2] / "hw_profiles"
FIGURE = load_profile(SHIPPED / "dxl_figure.toml")
LIMITS = Limits.from_profile(FIGURE)
N = len(FIGURE.servos)
CENTRE = np.rint((LIMITS.low_ticks + LIMITS.high_ticks) / 2)
# Rounding to whole ticks may add up to one tick to a ramp step.
QUANTUM = 1


def max_step(dt_s: float) -> np.ndarray:
    return LIMITS.max_speed_ticks_per_s * min(dt_s, MAX_STEP_DT_S)


def test_limits_come_from_the_profile():
    pan = FIGURE.servos[0]
    assert LIMITS.names[0] == pan.name == "neck_pan"
    assert (LIMITS.low_ticks[0], LIMITS.high_ticks[0]) == (1024, 3072)  # ±90 deg
    assert LIMITS.max_speed_ticks_per_s[0] == pytest.approx(300.0 * 4096 / 360)
    # r_elbow is mounted the other way round: its limits are mirrored in ticks.
    assert (LIMITS.low_ticks[-1], LIMITS.high_ticks[-1]) == (569, 2104)


goal_vectors = st.lists(st.floats(-1e5, 1e5, allow_nan=False), min_size=N, max_size=N)


@settings(max_examples=80, deadline=None)
@given(goals=st.lists(goal_vectors, min_size=1, max_size=25),
       dts=st.lists(st.floats(0.0, 1.0), min_size=25, max_size=25))
def test_never_outside_limits_never_faster_than_the_limit(goals, dts):
    state = start(LIMITS, CENTRE)
    previous = state.command_ticks
    for goal, dt in zip(goals, dts, strict=False):
        state = step(state, goal, dt)
        cmd = state.command_ticks
        assert np.all(cmd >= LIMITS.low_ticks) and np.all(cmd <= LIMITS.high_ticks)
        assert np.all(np.abs(cmd - previous) <= max_step(dt) + QUANTUM)
        previous = cmd


def test_bumpless_start_ramps_from_present_at_the_speed_limit():
    present = LIMITS.low_ticks + np.linspace(0.1, 0.4, N) * (LIMITS.high_ticks - LIMITS.low_ticks)
    state = start(LIMITS, present)
    np.testing.assert_array_equal(state.command_ticks, np.rint(present))
    goal = LIMITS.high_ticks - 10.0
    dt = 0.01
    trace = [state.command_ticks]
    for _ in range(200):
        state = step(state, goal, dt)
        trace.append(state.command_ticks)
    trace = np.array(trace, dtype=float)
    steps = np.diff(trace, axis=0)
    assert np.all(np.abs(steps) <= max_step(dt) + QUANTUM)
    # Monotone towards the goal, arriving exactly, in the time the speed limit allows.
    assert np.all(steps * np.sign(goal - present) >= 0)
    np.testing.assert_array_equal(trace[-1], goal)
    ticks_needed = np.ceil(np.abs(goal - present) / max_step(dt))
    first_arrival = np.argmax(trace == goal, axis=0)
    np.testing.assert_array_equal(first_arrival, ticks_needed)


@pytest.mark.parametrize("side", [-1, 1])
def test_a_servo_just_outside_starts_where_it_is_and_ramps_in_at_the_speed_limit(side):
    present = CENTRE.copy()
    edge = LIMITS.low_ticks[0] if side < 0 else LIMITS.high_ticks[0]
    present[0] = edge + side * 0.9 * START_TOLERANCE_DEG * LIMITS.ticks_per_deg[0]
    state = start(LIMITS, present)
    assert state.command_ticks[0] == round(present[0])  # no jump to the limit
    dt = 0.002  # a short tick: the way in takes several, each at the speed limit
    trace = [state.command_ticks[0]]
    for _ in range(20):
        state = step(state, np.full(N, edge + side * 100.0), dt)  # the goal pushes outwards
        trace.append(state.command_ticks[0])
    inward = -side * np.diff(trace)
    assert np.all(inward >= 0)  # never further outside than it was
    assert np.all(inward <= max_step(dt)[0] + QUANTUM)
    assert trace[-1] == edge  # inside, and held at the limit the goal pushes against
    assert len([t for t in trace if side * (t - edge) > 0]) > 2  # it took ticks, not a jump


def test_start_refuses_a_servo_far_outside():
    present = CENTRE.copy()
    present[0] = LIMITS.high_ticks[0] + 10 * LIMITS.ticks_per_deg[0]
    with pytest.raises(SafetyStop, match=r"servo 'neck_pan' is at tick 3186, outside its limits "
                                         r"1024\.\.3072 by 10\.0 deg; move it inside by hand") as e:
        start(LIMITS, present)
    assert e.value.reason == "out_of_limits"
    with pytest.raises(ValueError, match="Expected present ticks for 9 servos"):
        start(LIMITS, CENTRE[:3])
    with pytest.raises(ValueError, match="present ticks must be finite"):
        start(LIMITS, np.where(np.arange(N) == 4, np.nan, CENTRE))
    with pytest.raises(ValueError, match="Expected goal ticks for 9 servos"):
        step(start(LIMITS, CENTRE), CENTRE[:2], 0.01)


def test_a_late_tick_cannot_buy_a_big_step_and_nan_goals_hold():
    state = step(start(LIMITS, CENTRE), LIMITS.high_ticks, dt_s=10.0)
    assert np.all(np.abs(state.command_ticks - CENTRE) <= max_step(10.0) + QUANTUM)
    before = state.command_ticks
    goal = CENTRE.copy()
    goal[2] = np.nan
    after = step(state, goal, 0.01).command_ticks
    assert after[2] == before[2]
    assert after[0] != before[0]


def test_states_are_not_mutated():
    state = start(LIMITS, CENTRE)
    step(state, CENTRE + 100, 0.01)
    np.testing.assert_array_equal(state.command_ticks, CENTRE)
    with pytest.raises(ValueError):
        state.command_ticks[0] = 0


def test_scripted_cursor_jump_through_the_rig_is_speed_limited():
    neck = ("neck",)
    keys = (KeyframeSet(neck)
            .add("left", [-1, 0, 0], {"neck": joint_rotation("zy", [-80, -30])})
            .add("right", [1, 0, 0], {"neck": joint_rotation("zy", [80, 40])}))
    rig = TickMath(FIGURE, [keys])
    angles = rig.ticks_to_angles(CENTRE)
    state = start(LIMITS, CENTRE)
    dt = 0.008
    previous = state.command_ticks
    for i in range(300):
        cursor = [-1, 0, 0] if i < 100 else [1, 0, 0]  # the jump: one tick, end to end
        goal, angles = rig.goal_ticks(cursor, angles)
        state = step(state, goal, dt)
        assert np.all(np.abs(state.command_ticks - previous) <= max_step(dt) + QUANTUM)
        previous = state.command_ticks
    pan, tilt = FIGURE.servo("neck_pan"), FIGURE.servo("neck_tilt")
    assert previous[0] == round(pan.angle_to_ticks(80))
    assert previous[1] == round(tilt.angle_to_ticks(40))


class FakeClock:
    def __init__(self):
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def test_watchdog_reports_a_stall():
    clock = FakeClock()
    dog = Watchdog(FIGURE.safety.stall_timeout_s, clock)
    dog, dt = dog.tick()
    assert dt == 0.0
    for _ in range(5):
        clock.now_s += 0.2
        dog, dt = dog.tick()
        assert dt == pytest.approx(0.2)
    clock.now_s += 0.3
    with pytest.raises(SafetyStop, match="tick came 300 ms after the previous one, over the "
                                         "profile's stall_timeout_ms 250") as e:
        dog.tick()
    assert e.value.reason == "stall"
    assert FIGURE.safety.action_for(e.value.reason) == "hold"


def test_torque_policy_covers_every_event():
    policy = FIGURE.safety
    assert {event: policy.action_for(event) for event in EVENTS} == {
        "fault": "hold", "stall": "hold", "servo_late": "hold", "estop": "hold",
        "interrupt": "hold", "limit": "hold", "out_of_limits": "hold", "torque_lost": "hold",
        "tracking": "hold", "exit": "torque_off"}
    with pytest.raises(ValueError, match="unknown safety event 'reboot'; expected one of fault"):
        policy.action_for("reboot")


def test_watchdog_blames_the_bus_when_waiting_on_it_made_the_tick_late():
    clock = FakeClock()
    dog, _ = Watchdog(0.25, clock).tick()
    clock.now_s += 0.4
    # 0.3 s of the 0.4 s went waiting for replies: without it the tick was on time.
    with pytest.raises(SafetyStop, match=r"^tick came 400 ms after the previous one, over the "
                                         r"profile's stall_timeout_ms 250: 300 ms of it waiting "
                                         r"on the bus for servo 3, whose replies came late; the "
                                         r"host was on time$") as e:
        dog.tick(0.3, "servo 3, whose replies came late")
    assert e.value.reason == "servo_late"
    with pytest.raises(SafetyStop, match=r"and the host itself took 300 ms of it \(the bus 100 "
                                         r"ms\): check machine load$") as e:
        dog.tick(0.1)
    assert e.value.reason == "stall"


LABELS = tuple(f"bus 'body' servo {s.id} ({s.name})" for s in FIGURE.servos)


def _check(checks, present, command=None, torque=None, reset=None, t_s=0.0):
    present = np.asarray(present, dtype=float)
    command = present if command is None else np.asarray(command, dtype=float)
    error_deg = np.abs(present - command) / LIMITS.ticks_per_deg
    checks.check(0, present, error_deg, [True] * N if torque is None else torque,
                 [False] * N if reset is None else reset, t_s)


def test_running_checks_pass_a_servo_inside_its_limits_and_the_margin():
    checks = RunningChecks(LIMITS, FIGURE.safety, LABELS)
    _check(checks, CENTRE)
    # 4 deg past a limit is inside the default 5 deg margin.
    _check(checks, np.where(np.arange(N) == 0, LIMITS.high_ticks + 4 * LIMITS.ticks_per_deg,
                            CENTRE))


def test_running_checks_name_a_servo_that_lost_torque_and_say_if_it_was_reset():
    checks = RunningChecks(LIMITS, FIGURE.safety, LABELS)
    torque = [True] * N
    torque[5] = False
    with pytest.raises(SafetyStop, match=r"^torque is off on bus 'body' servo 6 \(l_elbow\), "
                                         r"though this run left it on: it was reset \(a brown-out, "
                                         r"a power cycle\) or another program") as e:
        _check(checks, CENTRE, torque=torque)
    assert e.value.reason == "torque_lost"
    with pytest.raises(SafetyStop, match=r"its RAM is back to its defaults, so it was reset"):
        _check(checks, CENTRE, torque=torque, reset=[i == 5 for i in range(N)])
    # Torque not read (a bus that cannot) is no finding.
    _check(checks, CENTRE, torque=[None] * N)


def test_running_checks_find_a_servo_outside_its_limits_by_more_than_the_margin():
    checks = RunningChecks(LIMITS, FIGURE.safety, LABELS)
    present = CENTRE.copy()
    present[2] = LIMITS.low_ticks[2] - 8 * LIMITS.ticks_per_deg[2]
    with pytest.raises(SafetyStop, match=r"^bus 'body' servo 3 \(jaw\) is at tick \d+, outside "
                                         r"its limits \d+\.\.\d+ by 8\.0 deg \(more than the "
                                         r"profile's limit_margin_deg 5\)") as e:
        _check(checks, present)
    assert e.value.reason == "out_of_limits" and e.value.servos == ("jaw",)
    # Every servo outside is named for the stop to switch off, the furthest first.
    present[6] = LIMITS.high_ticks[6] + 12 * LIMITS.ticks_per_deg[6]
    with pytest.raises(SafetyStop, match=r"^bus 'body' servo 7 ") as e:
        _check(checks, present)
    assert e.value.servos == (LIMITS.names[6], "jaw")


def test_running_checks_take_a_feedback_group_by_its_first_servo():
    checks = RunningChecks(LIMITS, FIGURE.safety, LABELS)
    present = CENTRE[3:6].copy()
    present[1] = LIMITS.high_ticks[4] + 10 * LIMITS.ticks_per_deg[4]
    with pytest.raises(SafetyStop, match=r"^bus 'body' servo 5 \(l_shoulder_roll\) is at tick"):
        checks.check(3, present, np.zeros(3), [True] * 3, [False] * 3, 0.0)
    with pytest.raises(SafetyStop, match=r"^torque is off on bus 'body' servo 6 \(l_elbow\),"):
        checks.check(3, CENTRE[3:6], np.zeros(3), [True, True, False], [False] * 3, 0.0)


def test_running_checks_find_a_servo_that_stays_off_its_goal_for_longer_than_the_timeout():
    checks = RunningChecks(LIMITS, FIGURE.safety, LABELS)  # 20 deg for 0.5 s
    command = CENTRE.copy()
    command[0] += 25 * LIMITS.ticks_per_deg[0]
    _check(checks, CENTRE, command, t_s=1.0)
    _check(checks, CENTRE, command, t_s=1.4)
    _check(checks, CENTRE, t_s=1.45)  # back on its goal: the clock starts again
    _check(checks, CENTRE, command, t_s=1.5)
    _check(checks, CENTRE, command, t_s=1.9)
    with pytest.raises(SafetyStop, match=r"^bus 'body' servo 1 \(neck_pan\) has stayed more "
                                         r"than 20 deg from its goal for 0\.60 s \(now 25\.0 deg; "
                                         r"the profile's tracking_error_deg 20, "
                                         r"tracking_timeout_ms 500\)") as e:
        _check(checks, CENTRE, command, t_s=2.1)
    assert e.value.reason == "tracking" and e.value.servos == ("neck_pan",)

"""The servo model on its own, with an injected clock: motion, modes, access rules."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim import servo as sv
from sim.motion import Motion, step_motion
from sim.protocols import make_servo
from sim.tables import MODELS


def dxl(name="XL430-W250", servo_id=1):
    return make_servo(MODELS[name], servo_id, now_s=0.0)


def write(servo, name, value, now_s=0.0):
    f = servo.table[name]
    data = f.encode(value)
    error = servo.write_error(f.address, data)
    if error == sv.OK:
        servo.write(f.address, data, now_s)
    return error


def present(servo, now_s, name="present_position"):
    servo.refresh(now_s)
    return servo.get(name)


@given(start=st.floats(-4000, 4000), goal=st.floats(-4000, 4000),
       v_max=st.floats(500, 5000), a_max=st.floats(500, 50000))
def test_step_motion_reaches_the_goal_within_limits(start, goal, v_max, a_max):
    m = Motion(start, 0.0)
    dt = 0.002
    for _ in range(20000):  # 40 s: more than the slowest trapezoid here needs
        nxt = step_motion(m, goal=goal, velocity_goal=0.0, v_max=v_max, a_max=a_max, dt=dt)
        assert abs(nxt.velocity) <= v_max + 1e-9
        if nxt.position != goal:
            assert abs(nxt.velocity - m.velocity) <= a_max * dt + 1e-9
        m = nxt
        if m.position == goal and m.velocity == 0.0:
            break
    assert (m.position, m.velocity) == (goal, 0.0)


def test_trapezoid_takes_the_textbook_time():
    s = dxl()
    write(s, "torque_enable", 1)
    write(s, "profile_velocity", 100)  # 22.9 rev/min
    write(s, "profile_acceleration", 50)  # 50 × 214.577 rev/min²
    write(s, "goal_position", 2048 + 2000)
    v = 100 * 0.229 * 4096 / 60
    a = 50 * 214.577 * 4096 / 3600
    expected_s = 2000 / v + v / a
    assert present(s, expected_s * 0.95) < 4048
    assert present(s, expected_s * 1.01) == 4048
    assert present(s, expected_s * 1.01, "moving") == 0


def test_velocity_and_load_are_consistent_with_motion():
    s = dxl("XM430-W350")
    write(s, "torque_enable", 1)
    write(s, "goal_position", 4000)
    velocity = present(s, 0.3, "present_velocity")
    no_load_units = round(46.0 / 0.229)
    assert 0 < velocity <= no_load_units
    assert present(s, 0.3, "moving") == 1
    assert present(s, 0.02, "present_current") != 0  # accelerating takes current
    assert present(s, 10.0, "present_velocity") == 0
    assert present(s, 10.0, "present_current") == 0


def test_torque_off_is_back_drivable_and_torque_on_holds():
    s = dxl()
    s.hand_move(1000, 0.1)
    assert present(s, 0.2) == 1000
    write(s, "torque_enable", 1, 0.3)
    assert s.get("goal_position") == 1000  # holds where the hand left it
    with pytest.raises(ValueError, match="servo 1 has torque on"):
        s.hand_move(2000, 0.4)


def test_velocity_mode_turns_at_goal_velocity():
    s = dxl()
    write(s, "operating_mode", 1)
    write(s, "torque_enable", 1)
    assert write(s, "goal_velocity", 500) == sv.DATA_LIMIT_ERROR  # beyond velocity_limit 265
    write(s, "goal_velocity", -100)
    p1, p2 = present(s, 1.0), present(s, 2.0)
    assert p2 - p1 == pytest.approx(-100 * 0.229 * 4096 / 60, abs=2)


def test_extended_position_goes_beyond_one_turn_and_folds_back_on_reboot():
    s = dxl("XM430-W350")
    write(s, "operating_mode", 4)
    write(s, "torque_enable", 1)
    assert write(s, "goal_position", 10_000) == sv.OK
    assert present(s, 10.0) == 10_000
    write(s, "torque_enable", 0, 10.0)
    write(s, "operating_mode", 3, 10.0)
    s.reboot(10.1)
    assert present(s, 10.2) == 10_000 % 4096


def test_current_based_position_limits_nothing_without_load():
    s = dxl("XL330-M288")
    write(s, "operating_mode", 5)
    write(s, "torque_enable", 1)
    write(s, "goal_current", 100)
    write(s, "goal_position", -3000)
    assert present(s, 5.0) == -3000


def test_eeprom_is_persisted_and_ram_is_not():
    s = dxl()
    write(s, "return_delay_time", 0)
    write(s, "led", 1)
    s.brownout(1.0)
    assert (s.get("return_delay_time"), s.get("led")) == (0, 0)


def test_feetech_lock_keeps_eeprom_writes_from_surviving_a_power_cycle():
    s = make_servo(MODELS["STS3215"], 1)
    write(s, "lock", 1)
    write(s, "return_delay_time", 10)
    assert s.get("return_delay_time") == 10
    s.brownout(1.0)
    assert s.get("return_delay_time") == 0


def test_feetech_homing_offset_shifts_present_position():
    s = make_servo(MODELS["STS3215"], 1)
    write(s, "homing_offset", -100)  # present = raw - offset
    assert present(s, 0.1) == 2148
    write(s, "homing_offset", 100)
    assert present(s, 0.2) == 1948


def test_thermal_model_warms_under_effort_and_stays_below_limit_at_rest():
    s = dxl("XM430-W350")
    write(s, "torque_enable", 1)
    start = present(s, 0.0, "present_temperature")
    t = 0.0
    for k in range(200):  # back and forth for a simulated minute
        write(s, "goal_position", 3500 if k % 2 else 500, t)
        t += 0.3
        s.refresh(t)
    assert present(s, t, "present_temperature") >= start
    assert present(s, t, "present_temperature") < s.get("temperature_limit")
    assert math.isfinite(s.temperature_c)


def test_bus_watchdog_stops_the_horn_after_a_silence_and_refuses_goals():
    s = dxl()
    s.heard(0.0)
    write(s, "torque_enable", 1)
    write(s, "bus_watchdog", 5)  # 100 ms
    write(s, "goal_position", 4000)
    s.heard(0.09)  # traffic keeps it fed
    assert present(s, 0.15, "bus_watchdog") == 5
    stopped_at = present(s, 0.5)
    assert present(s, 0.5, "bus_watchdog") == 255  # fired at 0.19 s: reads -1
    assert present(s, 2.0) == stopped_at < 4000  # stopped short, holding with torque on
    assert s.torque_on
    assert write(s, "goal_position", 3000, 2.0) == sv.DATA_RANGE_ERROR
    write(s, "bus_watchdog", 0, 2.0)
    assert write(s, "goal_position", 3000, 2.0) == sv.OK


def test_blocked_horn_pushes_at_full_load_then_trips_overload():
    s = dxl()  # XL430: Shutdown 52 includes overload
    write(s, "torque_enable", 1)
    write(s, "goal_position", 2500)
    s.refresh(0.05)
    s.blocked = True
    held = present(s, 0.1)
    assert present(s, 0.5) == held < 2500
    assert present(s, 0.5, "present_load") == 1000  # 100 % of max torque, toward the goal
    assert present(s, 0.5, "hardware_error_status") == 0
    assert present(s, 1.6, "hardware_error_status") == sv.HARDWARE_ERROR_BITS["overload"]
    assert not s.torque_on and present(s, 1.6, "present_load") == 0


def test_feetech_overload_follows_its_protection_time():
    s = make_servo(MODELS["STS3215"], 1)
    write(s, "torque_enable", 1)
    write(s, "goal_position", 1000)
    s.blocked = True
    assert present(s, 1.5, "status") == 0
    assert present(s, 2.5, "status") == sv.HARDWARE_ERROR_BITS["overload"]  # 200 × 10 ms


def test_time_based_profile_arrives_on_time():
    s = dxl("XM430-W350")
    write(s, "drive_mode", 4)  # time-based profile
    write(s, "torque_enable", 1)
    write(s, "profile_velocity", 800)  # the whole move takes 800 ms ...
    write(s, "profile_acceleration", 200)  # ... with 200 ms ramps
    write(s, "goal_position", 2048 + 1000)
    assert present(s, 0.4) == pytest.approx(2048 + 500, abs=2)  # half way at half time
    assert present(s, 0.77) < 3048  # arrives within 2 % of the 800 ms
    assert present(s, 0.81) == 3048


def follow_the_law(m, goal, v_max, a_max, t_s, h=1e-4):
    """The stop-on-goal law integrated numerically in small steps, as a reference for the
    closed form: accelerate at most `a_max` toward the fastest speed from which the horn can
    still stop on the goal (capped at `v_max`); crossing the goal stops it there."""
    p, v = m.position, m.velocity
    for _ in range(round(t_s / h)):
        err = goal - p
        if err == 0.0:
            return goal, 0.0
        v_des = math.copysign(min(v_max, math.sqrt(2.0 * a_max * abs(err))), err)
        v_new = v + max(-a_max * h, min(a_max * h, v_des - v))
        p_new = p + 0.5 * (v + v_new) * h
        if (goal - p_new) * err <= 0:
            return goal, 0.0
        p, v = p_new, v_new
    return p, v


@settings(max_examples=40, deadline=None)
@given(start=st.floats(-3000, 3000), goal=st.floats(-3000, 3000),
       speed=st.floats(-1.5, 1.5), v_max=st.floats(500, 5000), a_max=st.floats(2000, 50000),
       t_s=st.floats(0.001, 1.0))
def test_closed_form_motion_follows_the_stepped_law(start, goal, speed, v_max, a_max, t_s):
    """Any start, also moving away from the goal or faster than v_max (a profile velocity
    lowered mid-move): the closed form lands where the law, stepped finely, does.

    Stepped, the law brakes along sqrt(2·a·error) taken at each step's start, so it
    arrives early by about 1.4·sqrt(v·h/a) (h the step); the margins allow twice that."""
    h = 1e-4
    m = Motion(start, speed * v_max)
    got = step_motion(m, goal=goal, velocity_goal=0.0, v_max=v_max, a_max=a_max, dt=t_s)
    position, velocity = follow_the_law(m, goal, v_max, a_max, t_s, h)
    early_s = 3.0 * math.sqrt(max(v_max, abs(m.velocity)) * h / a_max)
    assert got.position == pytest.approx(position, abs=0.05 + a_max * early_s ** 2 / 2)
    assert got.velocity == pytest.approx(velocity, abs=a_max * (early_s + 2 * h))


@given(start=st.floats(-4000, 4000), goal=st.one_of(st.none(), st.floats(-4000, 4000)),
       speed=st.floats(-1.5, 1.5), v_max=st.floats(500, 5000), a_max=st.floats(500, 50000),
       cuts=st.lists(st.floats(0.0, 2.0), min_size=1, max_size=8))
def test_catching_up_in_one_step_or_many_lands_in_the_same_place(start, goal, speed, v_max,
                                                                  a_max, cuts):
    """A servo read often and one left alone for the same time agree: the horn's state does
    not depend on when the bus asked."""
    m0 = Motion(start, speed * v_max)
    kw = dict(goal=goal, velocity_goal=0.7 * v_max, v_max=v_max, a_max=a_max)
    m = m0
    for dt in cuts:
        m = step_motion(m, dt=dt, **kw)
    once = step_motion(m0, dt=sum(cuts), **kw)
    assert m.position == pytest.approx(once.position, abs=1e-6 * max(1.0, abs(start)) + 1e-6)
    assert m.velocity == pytest.approx(once.velocity, abs=1e-6 * v_max)


def test_motion_after_an_hour_costs_what_a_millisecond_does(monkeypatch):
    """Catching up is one closed-form step per advance, however long the servo was left."""
    calls = []
    real = sv.step_motion
    monkeypatch.setattr(sv, "step_motion", lambda *a, **k: calls.append(k["dt"]) or real(*a, **k))
    s = dxl()
    write(s, "torque_enable", 1)
    write(s, "goal_position", 4000)
    assert present(s, 0.001) < 2100
    assert present(s, 3600.0) == 4000
    write(s, "goal_position", 100, 3600.0)
    assert present(s, 7200.0) == 100
    assert calls == [0.001, 3600.0 - 0.001, 3600.0]


def test_feetech_step_mode_holds_until_a_goal_write_moves_it_relative():
    """Torque on in step mode holds the horn however long the next goal takes to come
    (Goal Position is a relative move there, not a place to go)."""
    s = make_servo(MODELS["STS3215"], 1)
    write(s, "operating_mode", 3)
    write(s, "torque_enable", 1)
    assert s.get("goal_position") == 0
    assert present(s, 2.0) == 2048
    write(s, "goal_position", -300, 2.0)
    assert present(s, 5.0) == 2048 - 300


def test_a_read_through_indirect_data_is_fresh_and_follows_a_remapping():
    # e-manual (X-series, Indirect Address / Data): each Indirect Data byte reads the byte its
    # Indirect Address points at. The servo caches where a read's bytes come from and what
    # it must publish for them; a moving horn and a new mapping must both show.
    s = dxl("XM430-W350")
    data = s.table["indirect_data_1"].address
    for k, target in enumerate([132, 133, 134, 135, 146]):  # Present Position, Temperature
        assert write(s, f"indirect_address_{k + 1}", target) == sv.OK
    assert write(s, "torque_enable", 1) == sv.OK
    assert write(s, "goal_position", 3000, now_s=0.0) == sv.OK
    seen = []
    for now_s in (0.05, 0.1, 0.2):
        s.refresh(now_s, data, 5)
        got = s.read(data, 5)
        seen.append(int.from_bytes(got[:4], "little", signed=True))
        assert got[4] == round(s.temperature_c)
        assert seen[-1] == round(s._present_from_encoder(s.motion.position))
    assert seen[0] < seen[1] < seen[2] <= 3000
    for k, target in enumerate([116, 117, 118, 119]):  # now Goal Position
        assert write(s, f"indirect_address_{k + 1}", target, now_s=0.2) == sv.OK
    s.refresh(0.3, data, 4)
    assert int.from_bytes(s.read(data, 4), "little") == 3000

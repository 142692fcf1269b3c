"""Safety end to end on the simulator: rig → safety → the real SDKs → simulated
servos. What reaches the servos' goal registers starts at the measured present
position and never steps faster than the speed limit, however the cursor jumps."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from driver.bus import RigBus
from driver.kinematics import joint_rotation
from driver.profile import load_profile
from driver.safety import Limits, start, step
from driver.tickmath import TickMath
from sim import SimulatedBus
from spatialkey import KeyframeSet

SHIPPED = Path(__file__).resolve().parents[2] / "hw_profiles"
DT_S = 0.01  # simulated tick: the test never sleeps on the clock
#: Reply timeout margin: what reaches the goal registers is checked here, not how late a
#: simulator may answer on a shared 2-core machine, where the product's 25 ms on a pty
#: (3 tries) ran out beside two other test runs. A servo that never answers still fails it.
SLACK_MS = 250.0


def keys_at_the_limits(profile) -> KeyframeSet:
    """Two keys, far apart in the cursor box, posing every servo near opposite limits."""
    joints = tuple(j.name for j in profile.joints)
    keys = KeyframeSet(joints)
    for name, cursor, side in (("low", [-1, 0, 0], 0.1), ("high", [1, 0, 0], 0.9)):
        rotations = {}
        for j in profile.joints:
            angles = [s.min_deg + side * (s.max_deg - s.min_deg) for s in map(profile.servo, j.servos)]
            rotations[j.name] = joint_rotation(j.axes, angles)
        keys = keys.add(name, cursor, rotations)
    return keys


@pytest.mark.parametrize("rig_file", ["dxl_figure.toml", "so101_follower.toml"])
def test_cursor_jump_on_the_wire_is_bumpless_and_speed_limited(rig_file):
    profile = load_profile(SHIPPED / rig_file)
    with ExitStack() as stack:
        sims = {b.name: stack.enter_context(SimulatedBus(
            b.protocol, {s.id: s.model for s in profile.servos_on(b.name)}, b.baudrate, b.name))
            for b in profile.buses}
        profile = profile.with_ports({name: sim.port for name, sim in sims.items()})
        bus = stack.enter_context(RigBus(profile, timeout_slack_ms=SLACK_MS))
        rig = TickMath(profile, [keys_at_the_limits(profile)])
        limits = Limits.from_profile(profile)
        # Someone left the figure posed by hand somewhere inside its limits.
        rng = np.random.default_rng(2)
        posed = np.rint(limits.low_ticks + rng.uniform(0.2, 0.8, len(limits.names))
                        * (limits.high_ticks - limits.low_ticks)).astype(int)
        # ... and one servo sags 1.5 deg past its lower limit: it starts there too.
        posed[0] = limits.low_ticks[0] - round(1.5 * limits.ticks_per_deg[0])
        for servo, ticks in zip(profile.servos, posed, strict=True):
            sims[servo.bus].hand_move(servo.id, int(ticks))
        present = bus.read_positions()
        state = start(limits, [present[name] for name in rig.servo_names])
        np.testing.assert_array_equal(state.command_ticks, posed)

        def write_and_read_back(commands):
            bus.write_goals(dict(zip(rig.servo_names, map(int, commands), strict=True)))
            return np.array([sims[s.bus].peek(s.id, "goal_position") for s in profile.servos])

        bus.set_torque(on=True)
        wire = [write_and_read_back(state.command_ticks)]
        angles = rig.ticks_to_angles(state.command_ticks)
        for i in range(130):
            cursor = [-1, 0, 0] if i < 20 else [1, 0, 0]
            goal, angles = rig.goal_ticks(cursor, angles)
            state = step(state, goal, DT_S)
            wire.append(write_and_read_back(state.command_ticks))
        wire = np.array(wire)
    np.testing.assert_array_equal(wire[0], posed)  # the first goal is where the servo was
    max_step = limits.max_speed_ticks_per_s * DT_S + 1  # + rounding to whole ticks
    assert np.all(np.abs(np.diff(wire, axis=0)) <= max_step)
    assert np.all(wire >= np.minimum(limits.low_ticks, posed))
    assert np.all(wire <= limits.high_ticks)
    assert np.all(np.diff(wire[:21, 0]) >= 0) and wire[3, 0] >= limits.low_ticks[0]  # in, quickly
    # It got there: the "high" key, at the speed limit.
    expected, _ = rig.goal_ticks([1, 0, 0], angles)
    np.testing.assert_allclose(wire[-1], expected, atol=1.0)

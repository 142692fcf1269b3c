"""The horn's motion model: a stop-on-goal trapezoid or velocity tracking, in closed form.

Motion is a trapezoidal profile: the horn accelerates toward the goal at most
at the acceleration limit, cruises at the profile velocity (or the model's
no-load speed), and brakes so it stops on the goal. `step_motion` is a pure
function of the state and dt, evaluated in closed form from wherever the horn
is, so a step costs the same after 1 ms or an hour. Units are encoder ticks and
seconds; the servo (`sim.servo`) says what drives it.
"""

from __future__ import annotations

import math
from typing import NamedTuple


class Motion(NamedTuple):
    """The horn's state (immutable; a named tuple, as one is built on every motion step)."""

    position: float  # encoder ticks (physical, unwrapped)
    velocity: float  # ticks/s
    accel: float = 0.0  # ticks/s² over the last step


def step_motion(m: Motion, *, goal: float | None, velocity_goal: float, v_max: float,
                a_max: float, dt: float) -> Motion:
    """The state `dt` after `m`, in closed form. With `goal`, a stop-on-goal trapezoid (a
    horn too fast to stop in time brakes at `a_max` and stops dead on the goal); without,
    track `velocity_goal`. The cost is the same for 1 ms or an hour, and stepping twice
    lands where one step of the summed time does."""
    if dt <= 0:
        return m
    if goal is None or v_max <= 0:
        target = max(-v_max, min(v_max, velocity_goal)) if goal is None else 0.0
        return _track_velocity(m, target, a_max, dt)
    to_go = goal - m.position
    if to_go == 0.0:
        return Motion(goal, 0.0, 0.0)
    # Along the way to the goal: x the distance left, u the speed toward it.
    sign = 1.0 if to_go > 0 else -1.0
    x, u = abs(to_go), sign * m.velocity
    for duration, acc in _phases_to_goal(x, u, v_max, a_max):
        if dt < duration:
            x_end = x - (u + 0.5 * acc * dt) * dt
            if x_end <= 0.0:  # rounding at the very end of the last phase
                break
            return Motion(goal - sign * x_end, sign * (u + acc * dt), sign * acc)
        dt -= duration
        x -= (u + 0.5 * acc * duration) * duration
        u += acc * duration
    return Motion(goal, 0.0, 0.0)


def _phases_to_goal(x: float, u: float, v_max: float, a: float) -> list[tuple[float, float]]:
    """(duration s, acceleration toward the goal) of each phase of the move from distance
    `x` > 0 and speed `u` toward the goal (negative: moving away) to rest on the goal."""
    if u > 0 and u * u > 2.0 * a * x:  # cannot stop in time: brake all the way in
        return [((u - math.sqrt(u * u - 2.0 * a * x)) / a, -a)]
    brake_to = v_max * v_max / (2.0 * a)
    if u > v_max:  # faster than the profile allows (it was just lowered): slow down to it
        slowing = (u * u - v_max * v_max) / (2.0 * a)
        cruise_s = max(0.0, x - slowing - brake_to) / v_max
        return [((u - v_max) / a, -a), (cruise_s, 0.0), (v_max / a, -a)]
    # Accelerate (through zero if moving away) to the peak, cruise, brake onto the goal.
    peak = min(v_max, math.sqrt(a * x + 0.5 * u * u))
    speeding_up = (peak * peak - u * u) / (2.0 * a)
    cruise_s = max(0.0, x - speeding_up - peak * peak / (2.0 * a)) / peak
    return [((peak - u) / a, a), (cruise_s, 0.0), (peak / a, -a)]


def _track_velocity(m: Motion, target: float, a_max: float, dt: float) -> Motion:
    change = target - m.velocity
    acc = math.copysign(a_max, change)
    ramp_s = abs(change) / a_max
    if dt < ramp_s:
        return Motion(m.position + (m.velocity + 0.5 * acc * dt) * dt, m.velocity + acc * dt, acc)
    ramped = (m.velocity + 0.5 * acc * ramp_s) * ramp_s
    return Motion(m.position + ramped + target * (dt - ramp_s), target, 0.0)

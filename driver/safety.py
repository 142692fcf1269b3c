"""Safety between the tick math and the wire: joint limits, a per-tick speed
clamp, bumpless start, the stall watchdog, and the torque policy.

Pure and frozen: `start` and `step` return new states, nothing here does I/O.
Positions are goal ticks in the profile's servo order (`Profile.servos`, the
same order as `driver.tickmath.TickMath`). The guarantees, also stated in docs/safety.md:

- never a command outside a servo's limits (`ServoSpec.tick_limits`, rounded
  inwards, so rounding the command cannot leave them);
- per tick the commanded position moves at most `max_speed_dps · dt` (plus the
  rounding to whole ticks), whatever the cursor does; `dt` is capped at
  `MAX_STEP_DT_S` so a late tick cannot buy a big step (the figure slows down
  instead);
- bumpless start: the first command is the measured present position, and the
  figure then ramps to the pose at the speed limit. That holds for a servo found
  slightly outside its limits too (sag, a hand nudge): its first command is where
  it is, not the limit, and it ramps inside at the speed limit, each command no
  further outside than the one before (the bus allows such goals back from the
  servo's last read position, see `ServoBus.write_goals`). One found outside by
  more than `START_TOLERANCE_DEG` refuses to start instead;
- a tick later than `stall_timeout_s` raises `SafetyStop("stall")` (the host was
  late) or `SafetyStop("servo_late")` (the bus was: waiting for servos' replies);
  the live loop then applies `SafetyPolicy.action_for(reason)` ("hold" or
  "torque_off"), as for a hardware error, an e-stop or Ctrl-C; `on_exit` decides
  at exit;
- while running, `RunningChecks` finds in each feedback read a servo whose torque
  is off though the run did not switch it off, one outside its limits by more than
  the profile's `limit_margin_deg`, and one further than `tracking_error_deg` from
  its goal for longer than `tracking_timeout_s`: each a `SafetyStop` naming it, and
  (outside its limits, not tracking) carrying it in `servos`, which the stop switches
  off whatever the policy (`driver.events.OFFENDING`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from driver.errors import SafetyStop
from driver.profile import Profile, SafetyPolicy
from spatialkey.jit import kernel

__all__ = ["MAX_STEP_DT_S", "START_TOLERANCE_DEG", "Limits", "RunningChecks",
           "SafetyPolicy", "SafetyState", "Watchdog", "credited_dt_s", "ramp", "ramp_bounds",
           "start", "step", "stepped"]

#: The longest tick the speed clamp credits: 5 ticks at 100 Hz. A loop running
#: slower than 20 Hz moves slower than max_speed_dps rather than in big steps.
MAX_STEP_DT_S = 0.05
#: A servo may sit this far outside its limits at start (sag, a hand nudge) and be
#: ramped in from there; further out is more likely a wrong zero or direction, so
#: starting is refused.
START_TOLERANCE_DEG = 2.0


@dataclass(frozen=True, eq=False)
class Limits:
    """Per-servo bounds, arrays in profile servo order."""

    names: tuple[str, ...]
    low_ticks: np.ndarray  # (N,) int
    high_ticks: np.ndarray  # (N,) int
    max_speed_ticks_per_s: np.ndarray  # (N,)
    ticks_per_deg: np.ndarray  # (N,)
    stall_timeout_s: float

    @classmethod
    def from_profile(cls, profile: Profile) -> Limits:
        servos = profile.servo_arrays  # the limits are `ServoSpec.tick_limits`
        return cls(
            names=servos.names,
            low_ticks=servos.low_ticks,
            high_ticks=servos.high_ticks,
            max_speed_ticks_per_s=_frozen(servos.max_speed_dps * servos.ticks_per_deg),
            ticks_per_deg=servos.ticks_per_deg,
            stall_timeout_s=profile.safety.stall_timeout_s,
        )


@dataclass(frozen=True, eq=False)
class SafetyState:
    limits: Limits
    position_ticks: np.ndarray  # (N,) float: where the ramp is (unrounded)
    command_ticks: np.ndarray  # (N,) int: what goes on the wire: within limits, or on the
    #                            way in from where a servo started outside them


def start(limits: Limits, present_ticks) -> SafetyState:
    """The state whose first command is the measured present position (bumpless)."""
    present = np.asarray(present_ticks, dtype=float)
    if present.shape != limits.low_ticks.shape:
        raise ValueError(f"Expected present ticks for {len(limits.names)} servos "
                         f"({', '.join(limits.names)}), got shape {present.shape}")
    if not np.all(np.isfinite(present)):
        raise ValueError(f"present ticks must be finite, got {present.tolist()}")
    outside = np.maximum(limits.low_ticks - present, present - limits.high_ticks)
    bad = np.flatnonzero(outside > START_TOLERANCE_DEG * limits.ticks_per_deg)
    if bad.size:
        i = int(bad[0])
        raise SafetyStop(
            "out_of_limits",
            f"servo {limits.names[i]!r} is at tick {present[i]:.0f}, outside its limits "
            f"{limits.low_ticks[i]}..{limits.high_ticks[i]} by "
            f"{outside[i] / limits.ticks_per_deg[i]:.1f} deg; move it inside by hand with "
            f"torque off, or widen min_deg/max_deg in the profile")
    # Not clipped: a servo slightly outside starts where it is and `step` ramps it in.
    command = np.floor(present + 0.5).astype(np.int64)  # rounded as `step` rounds
    return SafetyState(limits, _frozen(present.copy()), _frozen(command))


def step(state: SafetyState, goal_ticks, dt_s: float) -> SafetyState:
    """Move towards `goal_ticks` (N,) within limits and at most the speed limit over `dt_s`.
    A non-finite goal (a broken pose) holds that servo where it is."""
    lim = state.limits
    goal = np.asarray(goal_ticks, dtype=float)
    if goal.shape != state.position_ticks.shape:
        raise ValueError(f"Expected goal ticks for {len(lim.names)} servos, got shape {goal.shape}")
    position = np.empty_like(state.position_ticks)
    command = np.empty_like(state.command_ticks)
    ramp(state.position_ticks, goal, lim.low_ticks, lim.high_ticks, lim.max_speed_ticks_per_s,
         credited_dt_s(dt_s), position, command)
    return stepped(lim, position, command)


def credited_dt_s(dt_s: float) -> float:
    """The time a step's speed clamp allows for: `dt_s`, at least 0, at most `MAX_STEP_DT_S`."""
    return min(max(dt_s, 0.0), MAX_STEP_DT_S)


def stepped(limits: Limits, position_ticks: np.ndarray, command_ticks: np.ndarray) -> SafetyState:
    """The state `step` returns, from what `ramp` wrote (new arrays, frozen here): for a
    compiled caller that runs `ramp` itself (`driver.tickmath.Ticker`, in the tick's kernel)."""
    return SafetyState(limits, _frozen(position_ticks), _frozen(command_ticks))


def ramp_bounds(limits: Limits) -> np.ndarray:
    """(3, N) floats: `ramp`'s low, high and speed arguments (ticks, ticks/s) in one array,
    for a compiled caller that passes them on every tick."""
    return np.stack([limits.low_ticks, limits.high_ticks,
                     limits.max_speed_ticks_per_s]).astype(float)


@kernel
def ramp(position, goal, low, high, speed, dt_s, new_position, command):
    """new_position, command (N,) ← one step from `position` towards `goal`: inside
    [low, high], at most `speed · dt_s` (dt_s already `credited_dt_s`), a non-finite goal
    holding. `step`'s work; `driver.tickmath`'s tick kernel calls it too."""
    # One compiled pass: a dozen numpy calls on arrays this small cost more than the tick.
    for i in range(len(position)):
        p = position[i]
        if math.isfinite(goal[i]):
            # The target is inside, so a p that started outside only moves inwards.
            target = min(max(goal[i], low[i]), high[i])
            limit = speed[i] * dt_s
            p += min(max(target - p, -limit), limit)
        new_position[i] = p
        command[i] = math.floor(p + 0.5)  # p inside the integer limits: so is this


@dataclass(frozen=True)
class Watchdog:
    """Stall detection with an injected monotonic clock. Each tick:
    ``watchdog, dt_s = watchdog.tick(bus_s)``; a tick later than `timeout_s` after the
    previous one raises `SafetyStop`: "servo_late" when the time waiting on the bus
    (`bus_s`, what the loop spent in bus calls since the previous tick) is what made it
    late, for then the servos answered late, not the host; else "stall", the host's
    own tick was late (a busy machine)."""

    timeout_s: float
    clock: Callable[[], float] = time.monotonic
    last_s: float | None = None

    def tick(self, bus_s: float = 0.0, waiting_for: str = "the servos' replies"
             ) -> tuple[Watchdog, float]:
        now_s = self.clock()
        dt_s = 0.0 if self.last_s is None else now_s - self.last_s
        if dt_s > self.timeout_s:
            late = (f"tick came {dt_s * 1000:.0f} ms after the previous one, over the profile's "
                    f"stall_timeout_ms {self.timeout_s * 1000:.0f}")
            if dt_s - bus_s <= self.timeout_s:
                raise SafetyStop("servo_late", (
                    f"{late}: {bus_s * 1000:.0f} ms of it waiting on the bus for {waiting_for}; "
                    "the host was on time"))
            raise SafetyStop("stall", (
                f"{late}, and the host itself took {(dt_s - bus_s) * 1000:.0f} ms of it (the "
                f"bus {bus_s * 1000:.0f} ms): check machine load"))
        return dataclasses.replace(self, last_s=now_s), dt_s


class RunningChecks:
    """What a running loop checks in each feedback read, beyond the bus's own hardware
    error check; each finding is a `SafetyStop` naming the servos (by `labels`, e.g.
    "bus 'body' servo 3 (jaw)"), in this order, because a reset servo's other readings
    mean nothing:

    - "torque_lost": torque read back off, though the run left it on;
    - "out_of_limits": present position outside the limits by more than the policy's
      `limit_margin_deg` (the start allows `START_TOLERANCE_DEG`; sag and overshoot
      stay well inside the margin; forcing, a slipped horn or ignored goals do not);
    - "tracking": further than `tracking_error_deg` from the goal it was sent, read
      after read, for longer than `tracking_timeout_s` (a blocked or slipping horn:
      a Dynamixel's own overload shutdown takes about a second of full load).

    The one stateful piece here: when each servo's error went over the threshold."""

    def __init__(self, limits: Limits, policy: SafetyPolicy, labels: tuple[str, ...]):
        margin = policy.limit_margin_deg * limits.ticks_per_deg
        self.limits, self.policy, self.labels = limits, policy, labels
        self.low_ticks = limits.low_ticks - margin
        self.high_ticks = limits.high_ticks + margin
        self.over_since_s = np.full(len(labels), np.nan)  # NaN: within the threshold

    def check(self, first: int, present_ticks: np.ndarray, error_deg: np.ndarray,
              torque_on, reset, now_s: float) -> None:
        """Servos `first`, `first + 1`, ... (in the profile's order: a feedback group is
        consecutive) read at `present_ticks`, `error_deg` from the goal they were sent;
        `torque_on`/`reset` as read (`driver.bus.Feedback`), at `now_s`. Raises SafetyStop
        for the first finding. The usual case, nothing found, is a few whole-array tests
        on slices (views), so a read costs microseconds."""
        if False in torque_on:
            self._torque_lost([first + k for k, on in enumerate(torque_on) if on is False],
                              {first + k for k, r in enumerate(reset) if r})
        group = slice(first, first + len(present_ticks))
        low, high = self.low_ticks[group], self.high_ticks[group]
        if (present_ticks < low).any() or (present_ticks > high).any():
            outside = np.maximum(low - present_ticks, present_ticks - high)
            k = int(np.argmax(outside))
            i, lim = first + k, self.limits
            beyond = outside[k] / lim.ticks_per_deg[i] + self.policy.limit_margin_deg
            others = [lim.names[first + j] for j in np.flatnonzero(outside > 0) if j != k]
            raise SafetyStop("out_of_limits", (
                f"{self.labels[i]} is at tick {present_ticks[k]:.0f}, outside its limits "
                f"{lim.low_ticks[i]}..{lim.high_ticks[i]} by {beyond:.1f} deg (more than the "
                f"profile's limit_margin_deg {self.policy.limit_margin_deg:g}): forced there, "
                "its horn slipped, or it does not follow its goals; check it by hand with "
                "torque off"), (lim.names[i], *others))
        over = error_deg > self.policy.tracking_error_deg
        since = self.over_since_s[group]  # a view: updated in place
        if not over.any():
            since.fill(np.nan)
            return
        since[~over] = np.nan
        since[over & np.isnan(since)] = now_s
        stuck = over & (now_s - since > self.policy.tracking_timeout_s)
        if stuck.any():
            k = int(np.argmax(np.where(stuck, error_deg, -1.0)))
            raise SafetyStop("tracking", (
                f"{self.labels[first + k]} has stayed more than "
                f"{self.policy.tracking_error_deg:g} deg from its goal for "
                f"{now_s - since[k]:.2f} s (now {error_deg[k]:.1f} deg; the profile's "
                f"tracking_error_deg {self.policy.tracking_error_deg:g}, tracking_timeout_ms "
                f"{self.policy.tracking_timeout_s * 1000:.0f}): blocked, slipping or too weak "
                "for its load; check what it pushes against"),
                tuple(self.limits.names[first + j] for j in np.flatnonzero(stuck)))

    def _torque_lost(self, off: list[int], reset: set[int]):
        names = ", ".join(self.labels[i] for i in off)
        one = len(off) == 1
        it, they, its, was = ("it", "it", "its", "was") if one else ("them", "they", "their",
                                                                     "were")
        if reset and reset.issuperset(off):
            why = (f"{its} RAM is back to {its} defaults, so {they} {was} reset: a brown-out "
                   "(a supply dip) or a power cycle")
        else:
            why = (f"{they} {was} reset (a brown-out, a power cycle) or another program on the "
                   f"bus switched {it} off")
        raise SafetyStop("torque_lost", (
            f"torque is off on {names}, though this run left {it} on: {why}. "
            f"{'It is' if one else 'They are'} limp; check the supply (voltage, current "
            "rating, connectors) before running again"))


def _frozen(a: np.ndarray) -> np.ndarray:
    # write=False, passed positionally (numpy takes it so; its stubs say keyword-only):
    # a third of the cost of the keyword, and this runs twice a tick.
    a.setflags(False)  # type: ignore[call-arg]
    return a

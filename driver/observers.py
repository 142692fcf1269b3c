"""What watches the live loop: the observer interface (`LoopObserver`) and what the loop
hands its observers (`RunInfo` at the start, a `Tick` each tick, a `Stop` at the end).

An observer is one small class: the recorder and the takes (`driver.recorders`), the
status panel (`driver.panel`), the stage (`driver.stage.process.LoopPublisher`), the
OSC feedback (`driver.osc_out`). The loop calls each in the order given, in its own
thread, and knows nothing else of them.

- ``every_tick = True``: `on_tick` right after each tick's goal write and the next
  read's request, in the tick itself. Keep it to copies and appends (a recording's line,
  the stage's shared memory): it never waits on a socket, a device or a disk.
- ``every_tick = False``: `on_tick` once a tick in the loop's slack, when the next
  tick's start is known: `Tick.budget_s` is the time left before it (None at ``max``,
  where there is no slack). Such an observer is rate-limited by itself (the panel's
  frames, a network publisher's 50 Hz): when it is not due it returns at once.

The `Tick` is one record, preallocated and updated in place each tick; its arrays are
the loop's own. It is valid during the call: an observer that keeps anything, or hands
it to another thread, copies it. A raise from an observer ends the run as a fault of the
host (`LiveLoop.run`): the torque policy goes out, then the error is raised.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

    from driver.profile import Profile
    from driver.run import Layer, RunResult
    from driver.tickstats import TickStats


class Tick:
    """The loop's state after a tick, as its observers see it (one record, reused)."""

    __slots__ = ("_goals", "_goals_at", "actions", "budget_s", "buttons", "command_ticks",
                 "cursors", "feedback", "goal_at_read_ticks", "keys", "now_s", "present",
                 "stats", "t_s", "ticks", "torque_on")

    def __init__(self, keys: tuple[str, ...], cursors: np.ndarray, buttons: list[int],
                 command_ticks: np.ndarray, goal_at_read_ticks: np.ndarray, feedback: dict,
                 stats: TickStats):
        self.now_s = 0.0  # when the tick polled its input, on the loop's clock
        self.t_s = 0.0  # the run's time: since its first tick, or the loop's timebase's
        #                 (a sound's position); at the stop, the last tick's
        self.ticks = 0  # ticks run so far, this one included
        self.cursors = cursors  # (layers, 3), this tick's
        self.buttons = buttons  # one button word per layer
        self.actions: set[str] | frozenset[str] = frozenset()  # the inputs' actions this tick
        self.command_ticks = command_ticks  # goal ticks written, in `RunInfo.names` order
        self.present: dict[str, int] | None = None  # present ticks by "BUS:ID", when read
        self.goal_at_read_ticks = goal_at_read_ticks  # the goals the last reads met (NaN: none)
        self.feedback = feedback  # the latest feedback by servo name (`driver.bus.Feedback`)
        self.torque_on: tuple[str, ...] | None = None  # servos the run switched torque on
        self.stats = stats  # the tick ring; this tick is its newest entry
        self.budget_s: float | None = None  # slack before the next tick, in the slack only
        self.keys = keys  # "BUS:ID" of each servo, in `RunInfo.names` order
        self._goals: dict[str, int] = {}
        self._goals_at = -1

    def goals(self) -> dict[str, int]:
        """This tick's goal ticks by "BUS:ID" (made once a tick, for whoever asks first)."""
        if self._goals_at != self.ticks:
            self._goals = dict(zip(self.keys, self.command_ticks.tolist(), strict=True))
            self._goals_at = self.ticks
        return self._goals


@dataclass(frozen=True)
class RunInfo:
    """The run being started (`LoopObserver.on_start`)."""

    profile: Profile
    layers: tuple[Layer, ...]
    names: tuple[str, ...]  # servo names, in the order of the tick's arrays
    rate_hz: float | None  # None: as fast as the bus allows
    tables: Mapping[str, Any]  # each bus's control table, by bus name (fault names)
    handled_actions: frozenset[str]  # input actions some observer carries out
    tick: Tick  # the record `on_tick` is handed, before the first tick too


@dataclass(frozen=True)
class Stop:
    """How the run ended (`LoopObserver.on_stop`), after the torque policy went out."""

    event: str  # one of driver.events.EVENTS
    message: str  # the result's message, what torque did included
    t_s: float  # the last tick's time
    result: RunResult | None  # None when the run ends in `error`
    error: BaseException | None = None  # a bug or a failing host, raised after the stops


class LoopObserver:
    """An observer of the live loop; override what it needs (each method does nothing)."""

    every_tick: bool = True
    #: Input actions it carries out (e.g. the takes' "record"): the panel does not call
    #: them idle keys.
    actions: frozenset[str] = frozenset()

    def on_start(self, run: RunInfo) -> None:
        """Before the start (goal := present, torque on); the bus is open."""

    def on_tick(self, tick: Tick) -> None:
        """After each tick (see the module's docstring for when)."""

    def on_stop(self, stop: Stop) -> None:
        """Once, after the torque policy; the first observer's before the second's."""


def observer_lists(observers: Sequence[LoopObserver]) -> tuple[tuple[LoopObserver, ...], ...]:
    """(every tick, in the slack): the loop's two calls a tick."""
    return (tuple(o for o in observers if o.every_tick),
            tuple(o for o in observers if not o.every_tick))

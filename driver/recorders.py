"""The live loop's recordings, as observers of each tick (`driver.observers`).

`Recorder` writes the whole run (a `spatialkey.performance.PerformanceWriter`); `Takes`
writes takes, each its own recording, started and stopped by the input's ``record``
action. Every recording gets its stop line at the stop; when the run ends in an error
(a full disk), a recording that cannot take its line does not keep the others from
theirs, and the error is the run's to raise.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

from driver.observers import LoopObserver, Stop, Tick


def close_recording(writer, stop: Stop, t_s: float) -> None:
    """`writer`'s stop line at `t_s` (its own clock); quietly not, when the run ends in an
    error and the line cannot be written either."""
    if stop.error is None:
        writer.close(stop.event, stop.message, t_s=t_s)
    else:
        with contextlib.suppress(OSError):
            writer.close(stop.event, stop.message, t_s)


class Recorder(LoopObserver):
    """Records every tick of the run to `writer` (a `PerformanceWriter`)."""

    def __init__(self, writer):
        self.writer = writer

    def on_tick(self, tick: Tick) -> None:
        self.writer.write_tick(tick.t_s, tick.cursors, tick.buttons, tick.goals(),
                               tick.present)

    def on_stop(self, stop: Stop) -> None:
        close_recording(self.writer, stop, stop.t_s)


class Takes(LoopObserver):
    """Takes: the ``record`` action starts take n (``make(n)``: its writer, 1 first), the
    next one ends it; each take's times run from its start (``rebase=False``: stay the
    run's, as on a sound's clock, where t is the sound's position). `note()` says what the
    status line shows of them."""

    actions = frozenset({"record"})

    def __init__(self, make: Callable[[int], Any], rebase: bool = True):
        self.make, self.rebase = make, rebase
        self.take: Any = None  # the writer of the take being recorded
        self.count = 0  # takes started
        self.t0_s = 0.0  # the run's time the take's times count from
        self.started_s = 0.0  # the run's time at the take's start
        self.ticks = 0  # ticks in the take so far
        self.saved = ""  # what the last take saved says

    def on_tick(self, tick: Tick) -> None:
        if "record" in tick.actions:
            if self.take is None:
                self.count += 1
                self.take = self.make(self.count)
                self.t0_s, self.started_s = tick.t_s if self.rebase else 0.0, tick.t_s
            else:
                self.take.close("take", "the record button ended the take", tick.t_s - self.t0_s)
                self._saved(tick.t_s)
                return
        if self.take is not None:
            self.ticks += 1
            self.take.write_tick(tick.t_s - self.t0_s, tick.cursors, tick.buttons, tick.goals(),
                                 tick.present)

    def on_stop(self, stop: Stop) -> None:
        if self.take is not None:
            close_recording(self.take, stop, stop.t_s - self.t0_s)
            self._saved(stop.t_s)

    def _saved(self, t_s: float) -> None:
        self.saved = (f"take {self.count} saved to {self.take.path} "
                      f"({t_s - self.started_s:.1f} s, {self.ticks} ticks)")
        self.take, self.ticks = None, 0

    def note(self) -> str:
        if self.take is not None:
            return f"take {self.count} recording to {self.take.path}"
        return self.saved

"""Tick statistics of the live loop: each tick's start, busy time, whether it collected a
feedback read, and (at a fixed rate) its slot on the rate's grid and when its goal write
was handed to the port, in a ring buffer (`TickStats`); `Timing`, their summary.

`TickStats.add` is the loop's one call a tick (a few array stores); summaries are made
on demand (the status panel, the stage, the run's result), never in the tick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Tick statistics cover the last this many ticks (11 minutes at 100 Hz).
STATS_WINDOW = 1 << 16
#: The live status's timing covers the last this many ticks (10 s at 100 Hz): over the
#: whole window a frame cost 6 ms by 400 s at 100 Hz, more than a tick's slack.
STATUS_TICKS = 1000


@dataclass(frozen=True)
class Timing:
    rate_hz: float  # ticks per second achieved
    tick_p50_ms: float  # time from a tick's start to the end of its bus traffic
    tick_p99_ms: float
    jitter_p99_ms: float  # |tick interval − nominal interval|, 99th percentile
    # At a fixed rate: each tick's goal write handed to the port, against the tick's slot
    # on the rate's grid, less the median of that (the steady compute before a write);
    # |…| at the 99th percentile. 0 at ``max`` (no schedule). See `TickStats`.
    write_jitter_p99_ms: float = 0.0
    fixed_rate: bool = False  # a rate's grid to be late against: write jitter means something


class TickStats:
    """Tick start times and busy times in a ring buffer; summaries on demand.

    Jitter is the deviation of each tick interval from its nominal length: the
    period at a fixed rate; at ``max`` rate the median interval of the same kind
    (ending in a tick that collects a feedback read, or not), since the interval
    that holds a read's wire time is meant to be longer by it.

    Write jitter (fixed rate only) is what the servos' timing sees: ``due_s`` is the
    tick's slot on the rate's grid (t0 + k·period, moved on only when the loop falls a
    whole period behind and drops a tick), ``write_s`` when its goal write was handed
    to the port; the jitter is |(write − due) − median(write − due)|. An interval
    figure would count one late tick twice (the interval before it and the one after).
    """

    def __init__(self, period_s: float | None, window: int = STATS_WINDOW):
        self.period_s = period_s
        self._start = np.zeros(window)
        self._busy = np.zeros(window)
        self._read = np.zeros(window, dtype=bool)
        self._due = np.full(window, np.nan)
        self._write = np.full(window, np.nan)
        self.count = 0

    def add(self, start_s: float, busy_s: float, read: bool, due_s: float = np.nan,
            write_s: float = np.nan) -> None:
        i = self.count % len(self._start)
        self._start[i], self._busy[i], self._read[i] = start_s, busy_s, read
        self._due[i], self._write[i] = due_s, write_s
        self.count += 1

    def schedule(self, last: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(due, write) times of the ticks in the window (or its `last` ticks), oldest
        first (NaN where unknown)."""
        return self._ordered(self._due, last), self._ordered(self._write, last)

    def _ordered(self, a: np.ndarray, last: int | None = None) -> np.ndarray:
        """The window's (or its `last`) entries of `a`, oldest first: O(what is returned)."""
        n = len(a)
        end = self.count if self.count <= n else self.count % n  # one past the newest
        k = min(self.count, n) if last is None else min(last, self.count, n)
        if end - k >= 0:
            return a[end - k:end]
        return np.concatenate([a[end - k:], a[:end]])

    def summary(self, last: int | None = None) -> Timing:
        """Over the whole window, or its `last` ticks: the live status's, which costs
        O(last) however long the run (the whole window's costs milliseconds when full)."""
        start, busy = self._ordered(self._start, last), self._ordered(self._busy, last) * 1e3
        if len(start) < 2:
            p = float(busy[-1]) if len(busy) else 0.0
            return Timing(0.0, p, p, 0.0, fixed_rate=self.period_s is not None)
        read = self._ordered(self._read, last)
        interval = np.diff(start)
        rate = len(interval) / (start[-1] - start[0]) if start[-1] > start[0] else 0.0
        if self.period_s is not None:
            deviation = interval - self.period_s
        else:
            before_read = read[1:]  # interval k ends at tick k + 1, which may collect a read
            deviation = np.empty_like(interval)
            for kind in (True, False):
                sel = before_read == kind
                if sel.any():
                    deviation[sel] = interval[sel] - np.median(interval[sel])
        p50, p99 = np.percentile(busy, [50, 99])
        return Timing(float(rate), float(p50), float(p99),
                      float(np.percentile(np.abs(deviation), 99) * 1e3),
                      write_jitter_ms(*self.schedule(last)), self.period_s is not None)


def write_jitter_ms(due_s: np.ndarray, write_s: np.ndarray, q: float = 99.0) -> float:
    """The `q`th percentile of |(write − due) − median(write − due)| in ms, over the ticks
    that have both (0.0 if none): `TickStats`'s write jitter, for any clock's writes."""
    late = np.asarray(write_s) - np.asarray(due_s)
    late = late[np.isfinite(late)]
    if not len(late):
        return 0.0
    return float(np.percentile(np.abs(late - np.median(late)), q) * 1e3)

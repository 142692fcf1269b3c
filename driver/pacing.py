"""The live loop's pacing: when the next tick may start and when a feedback read's
request goes out (`Pacer`, pure: times go in), and the sleep until then (`wait_until`).
"""

from __future__ import annotations

from collections.abc import Callable

#: Smallest head start a tick gets on the wire becoming free (see `Pacer`).
LEAD_MIN_S = 50e-6
#: A wake-up later than this is a scheduling hiccup, not the sleep's usual overshoot.
MAX_OVERSLEEP_S = 0.5e-3


class Pacer:
    """When the next tick may start: on schedule at a fixed rate, and never before the
    wire can take its write, less a head start; and when a feedback read's request
    goes out, so that its replies end as the tick that collects them starts.

    The OS takes a write's bytes at once, but the wire carries them for `write_wire_s`;
    a loop that wrote faster would only build a queue in the adapter (latency, and
    stale goals). The head start is the time a tick takes to get to its write plus
    how late sleeps wake, both running means, so the write meets the wire as it
    frees: at ``max`` the wire stays full with no backlog. Pure: times go in.
    """

    def __init__(self, period_s: float | None, write_wire_s: float, t0_s: float):
        self.period_s, self.write_wire_s = period_s, write_wire_s
        self.next_s = self.wire_free_s = t0_s
        self.compute_s = self.oversleep_s = 0.0

    def wrote(self, ready_s: float, write_s: float, learn: bool = True) -> None:
        """A tick that could start computing at `ready_s` handed its write over at `write_s`
        (`learn`: its compute time is typical; not so for one that waited for a read)."""
        self.wire_free_s = max(self.wire_free_s, write_s) + self.write_wire_s
        if learn:
            self.compute_s += 0.1 * (write_s - ready_s - self.compute_s)

    def reading(self, now_s: float, read_wire_s: float) -> None:
        """A read's request went out at `now_s`: the wire is the servos' for `read_wire_s`."""
        self.wire_free_s = max(self.wire_free_s, now_s) + read_wire_s

    def idle(self, now_s: float) -> None:
        """Every reply of a read is in: nothing is on the wire."""
        self.wire_free_s = now_s

    def _lead_s(self) -> float:
        return max(LEAD_MIN_S, 1.5 * self.compute_s) + self.oversleep_s

    def read_start(self, now_s: float, read_wire_s: float) -> float:
        """When to send a read of `read_wire_s` for the next tick: at once at ``max``; at a
        fixed rate so that its replies end just before that tick's write."""
        if self.period_s is None:
            return now_s
        due_s = max(self.next_s + self.period_s, self.wire_free_s - self._lead_s())
        return due_s - read_wire_s

    def next_start(self, now_s: float) -> float:
        start_s = self.wire_free_s - self._lead_s()
        if self.period_s is None:
            return start_s
        self.next_s += self.period_s
        if self.next_s < now_s - self.period_s:
            self.next_s = now_s  # too far behind: drop ticks, never burst
        return max(self.next_s, start_s)

    def woke(self, late_s: float) -> None:
        self.oversleep_s += 0.1 * (min(late_s, MAX_OVERSLEEP_S) - self.oversleep_s)


def wait_until(clock: Callable[[], float], sleep: Callable[[float], None],
               deadline_s: float) -> float:
    """Sleep until `deadline_s` on `clock`; returns how late it woke (0 if it did not sleep).

    No spinning: on a machine shared with the simulator (or other work), a spin
    takes the CPU the far end needs to answer, which costs more than it saves; and
    at real-time priority (`driver.realtime`) the loop must block to be safe. It
    is not needed either: at SCHED_FIFO a sleep wakes late by 0.1 ms at p99 (load 8,
    200 Hz; a spin for the last 50 µs made that 0.03 ms), well inside the 0.5 ms the
    loop's write jitter is held to."""
    left_s = deadline_s - clock()
    if left_s <= 0:
        return 0.0
    sleep(left_s)
    return max(0.0, clock() - deadline_s)

"""The live terminal status of a running performance (or teach session).

Owns the `Snapshot` the loop hands over and the two ways of showing it: a
`rich` Live panel when stdout is a terminal, and a plain line per second
when it is not (CI logs, pipes), so a log stays readable and greppable.

Rendering never runs on a timer thread: the loop calls `StatusView.show` in
its own slack time after the tick's bus write, at most ``refresh_hz`` times a
second, and says how much time it has before the next tick. A frame waits for
a tick with room for it (at a fixed rate the status does not make a tick
late), but never longer than `FLAT_OUT_PERIOD_S`: then it is drawn anyway, so
the panel cannot freeze on a loop that is busier than one frame's cost. A loop
running flat out has no slack and gets a frame every `FLAT_OUT_PERIOD_S`. Frames
are due on a fixed grid, so the plain line comes once a second over hours.

The panel is `rich` Text laid out in fixed-width columns here, not a
`rich.table.Table`, which costs many times more a frame (docs/benchmarks.md), and a
frame comes out of a 10 ms tick's slack. rich is imported, and its console made, when
the view is, not in the loop's first frame.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: At ``--rate max`` every frame costs ticks, so the panel is drawn this seldom; a due
#: frame that found no tick with room for it this long is drawn anyway.
FLAT_OUT_PERIOD_S = 0.5


@dataclass(frozen=True)
class ServoStatus:
    key: str  # "BUS:ID"
    name: str
    goal_deg: float  # the goal commanded now
    present_deg: float | None  # as last read
    load: float | None  # percent of the servo's rated load, signed
    temperature_c: float | None
    error: str  # "" when the servo reports no hardware error
    # The goal that was commanded when present_deg was read: feedback is up to a few
    # ticks old, so goal_deg - present_deg would count the goal's motion since as error.
    goal_at_read_deg: float | None = None
    torque_on: bool | None = None  # as read back with the feedback (None: not read yet)

    @property
    def tracking_error_deg(self) -> float | None:
        if self.present_deg is None or self.goal_at_read_deg is None:
            return None
        return self.goal_at_read_deg - self.present_deg


@dataclass(frozen=True)
class LayerStatus:
    name: str
    cursor: np.ndarray  # (3,)
    # (key name, share of the pose, distance from the cursor), nearest key first
    nearest: tuple[tuple[str, float, float], ...]
    # The cursor is outside the keys' own box: the pose is extrapolated past what was taught.
    outside_keys: bool = False


@dataclass(frozen=True)
class Snapshot:
    t_s: float
    ticks: int
    target_rate_hz: float | None  # None: as fast as the bus allows
    rate_hz: float
    tick_p50_ms: float
    tick_p99_ms: float
    jitter_p99_ms: float  # tick intervals against their nominal length (`driver.live.Timing`)
    # At a fixed rate, each goal write against its slot on the rate's grid: what the servos'
    # timing sees, and the figure the panel shows there (0 at max: there is no grid).
    write_jitter_p99_ms: float
    layers: tuple[LayerStatus, ...]
    servos: tuple[ServoStatus, ...]
    note: str = ""  # e.g. "recording to perf.jsonl", a saved take, playback progress
    legend: str = ""  # the keys that work, and how to stop


def nearest_weights(keys, cursor: np.ndarray,
                    count: int = 3) -> tuple[tuple[str, float, float], ...]:
    """The ``count`` keys nearest the cursor: (name, share of the pose, distance).

    A key's share is its blend weight's size over the sum of every weight's size
    (`KeyframeSet.key_weights`: the pose is exactly Σ w_j · key_j, and the weights sum to
    1): 1.0 at a key, shares that add up to 1 between keys. A weight is negative where the
    blend extrapolates (outside the keys); its size still says how much that key counts."""
    weights = keys.key_weights(cursor)
    total = float(np.abs(weights).sum()) or 1.0
    distance = np.linalg.norm(np.stack([k.cursor for k in keys.keys]) - cursor, axis=1)
    order = np.argsort(distance)[:count]
    return tuple((keys.keys[i].name, abs(float(weights[i])) / total, float(distance[i]))
                 for i in order)


def outside_keys(keys, cursor: np.ndarray, tolerance: float = 1e-9) -> bool:
    """Whether `cursor` lies outside the bounding box of the keys' cursors, where the blend
    extrapolates (its polynomial part carries the pose on past the keys)."""
    if not keys.keys:
        return False
    cursors = np.stack([k.cursor for k in keys.keys])
    return bool(np.any(cursor < cursors.min(axis=0) - tolerance)
                or np.any(cursor > cursors.max(axis=0) + tolerance))


EXTRAPOLATING = "outside the keys: extrapolating"


def nearest_text(nearest, distances: bool = True) -> str:
    """``rest 73% (0.05)  look_right 15% (0.21)``: share of the pose (distance)."""
    return "  ".join(f"{name} {share:.0%}" + (f" ({dist:.2f})" if distances else "")
                     for name, share, dist in nearest)


def _fmt(value: float | None, spec: str) -> str:
    return "–" if value is None else format(value, spec)


def _rate_text(s: Snapshot) -> str:
    target = "max" if s.target_rate_hz is None else f"{s.target_rate_hz:g} Hz"
    return f"{s.rate_hz:.1f} Hz (target {target})"


def jitter_text(fixed_rate: bool, write_jitter_ms: float, interval_jitter_ms: float,
                digits: int = 3) -> str:
    """The jitter that means something at this rate, named: at a fixed rate the goal
    writes' against the rate's grid, what the servos' timing sees (an interval figure
    counts one late tick twice, the interval before it and the one after); at max, where
    there is no grid, the tick intervals' against their median. The panel's, and the
    closing summary's."""
    if fixed_rate:
        return f"write jitter p99 {write_jitter_ms:.{digits}f} ms"
    return f"interval jitter p99 {interval_jitter_ms:.{digits}f} ms"


def _timing_text(s: Snapshot) -> str:
    jitter = jitter_text(s.target_rate_hz is not None, s.write_jitter_p99_ms, s.jitter_p99_ms)
    return f"tick p50 {s.tick_p50_ms:.3f} ms  p99 {s.tick_p99_ms:.3f} ms  {jitter}"


def _cursor_text(c: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:+.3f}" for v in c) + ")"


def plain_line(s: Snapshot) -> str:
    """One line for logs: time, rate, timing, cursors, top key, worst servo."""
    layers = "; ".join(
        f"{la.name} {_cursor_text(la.cursor)} "
        + nearest_text(la.nearest[:1], distances=False)
        + (f" ({EXTRAPOLATING})" if la.outside_keys else "")
        for la in s.layers)
    errors = [f"{sv.key} {sv.error}" for sv in s.servos if sv.error]
    limp = [sv.key for sv in s.servos if sv.torque_on is False]
    tracking = [abs(e) for e in (sv.tracking_error_deg for sv in s.servos) if e is not None]
    worst = f"max |goal-present| {max(tracking):.2f} deg" if tracking else "max |goal-present| –"
    parts = [f"t={s.t_s:7.2f}s", _rate_text(s) + "  " + _timing_text(s), layers, worst]
    if errors:
        parts.append("ERRORS " + ", ".join(errors))
    if limp:
        parts.append("TORQUE OFF " + ", ".join(limp))
    if s.note:
        parts.append(s.note)
    return " | ".join(parts)


def _columns(rows: list[tuple[str, ...]], right: frozenset[int]) -> list[str]:
    """Rows of cells as lines, each column as wide as its widest cell, two spaces apart."""
    widths = [max(len(cell) for cell in col) for col in zip(*rows, strict=True)]
    return ["  ".join(c.rjust(w) if i in right else c.ljust(w)
                      for i, (c, w) in enumerate(zip(row, widths, strict=True))).rstrip()
            for row in rows]


#: What the servo table's columns are: feedback is a few ticks old, so the error is measured
#: against the goal of the moment the position was read, not the goal shown now.
ERR_LEGEND = "err = the goal when present was read − present (feedback is a few ticks old)"

_SERVO_HEAD = ("servo", "bus:id", "goal °", "present °", "err °", "load %", "temp °C")


def render(s: Snapshot):
    """The rich renderable: a two-line header (it fits 80 columns, so a narrow terminal
    never breaks a field in two), the layers' cursors and keys, the servo table. Lines
    too long for the terminal are cut, not wrapped, so the columns stay columns."""
    from rich.text import Text

    out = Text(no_wrap=True, overflow="ellipsis")
    out.append(f"t {s.t_s:.2f} s  ticks {s.ticks}  {_rate_text(s)}\n{_timing_text(s)}\n",
               style="bold")
    layers = _columns([("layer", "cursor", "nearest keys: share of the pose (distance)")]
                      + [(la.name, _cursor_text(la.cursor), nearest_text(la.nearest)
                          + (f"  {EXTRAPOLATING}" if la.outside_keys else ""))
                         for la in s.layers], frozenset())
    out.append(layers[0] + "\n", style="dim")
    out.append("".join(line + "\n" for line in layers[1:]))
    servos = _columns([_SERVO_HEAD] + [
        (sv.name, sv.key, f"{sv.goal_deg:+.1f}", _fmt(sv.present_deg, "+.1f"),
         _fmt(sv.tracking_error_deg, "+.2f"), _fmt(sv.load, "+.0f"),
         _fmt(sv.temperature_c, ".0f")) for sv in s.servos], frozenset(range(2, 7)))
    out.append(servos[0] + "  error", style="dim")
    for line, sv in zip(servos[1:], s.servos, strict=True):
        out.append("\n" + line + "  ")
        # Torque as read back: off is news (a reset, a brown-out), on is the normal state.
        state = ", ".join(p for p in (sv.error, "torque off" if sv.torque_on is False else "")
                          if p)
        out.append(state or "ok", style="bold red" if state else "green")
    out.append("\n" + ERR_LEGEND, style="dim")
    if s.note:
        out.append("\n" + s.note, style="yellow")
    if s.legend:
        out.append("\n" + s.legend, style="bold cyan")
    return out


class StatusView:
    """Shows snapshots: rich Live on a terminal, plain lines otherwise, or nothing.

    ``mode``: ``"auto"`` (rich if stdout is a TTY), ``"rich"``, ``"plain"``, ``"off"``.
    ``clock`` times frames (injectable, so tests can say what a frame costs).
    """

    def __init__(self, mode: str = "auto", *, refresh_hz: float = 10.0, plain_every_s: float = 1.0,
                 stream=None, clock: Callable[[], float] = time.perf_counter):
        if mode not in ("auto", "rich", "plain", "off"):
            raise ValueError(f"status mode {mode!r}: choose auto, rich, plain or off")
        self._stream = stream or sys.stdout
        if mode == "auto":
            mode = "rich" if self._stream.isatty() else "plain"
        self.mode = mode
        self._period_s = plain_every_s if mode == "plain" else 1.0 / refresh_hz
        self._next_s = 0.0
        self._clock = clock
        self._frames = 0
        self.draw_s = 0.0  # running mean of what one frame costs, the first one left out
        self._live = None
        if mode == "rich":
            from rich.console import Console
            from rich.live import Live

            self._live = Live(console=Console(file=self._stream), auto_refresh=False)

    def due(self, now_s: float) -> bool:
        return self.mode != "off" and now_s >= self._next_s

    def show(self, now_s: float, snapshot: Callable[[], Snapshot] | Snapshot,
             budget_s: float | None = math.inf) -> None:
        """Draw if due and a frame fits in ``budget_s`` (the time before the next tick;
        None: the loop runs flat out), or if it has been due `FLAT_OUT_PERIOD_S`.
        ``snapshot`` may be a callable, built only to draw."""
        if not self.due(now_s):
            return
        overdue = now_s - self._next_s >= FLAT_OUT_PERIOD_S
        # Twice the mean: a frame's cost varies (p90 1.3-1.5x the median, measured).
        if budget_s is not None and budget_s < 2 * self.draw_s and not overdue:
            return  # still due: the next tick with room draws
        # On a fixed grid from the first frame, not from this one: a frame that waited
        # for room (or was drawn overdue) does not push every later frame back by as much.
        step_s = self._period_s if budget_s is not None else max(self._period_s,
                                                                   FLAT_OUT_PERIOD_S)
        self._next_s += step_s
        if self._next_s <= now_s:  # a whole period behind (or the first frame): no burst
            self._next_s = now_s + step_s
        start_s = self._clock()
        self._draw(snapshot() if callable(snapshot) else snapshot)
        cost_s = self._clock() - start_s
        # The first frame also pays for starting the panel: counted, it would keep
        # every later frame waiting for room it will not need.
        if self._frames:
            self.draw_s = cost_s if self._frames == 1 else self.draw_s + 0.3 * (cost_s - self.draw_s)
        self._frames += 1

    def _draw(self, snap: Snapshot) -> None:
        if self.mode == "plain":
            if not self._frames and snap.legend:  # the keys once, not on every line
                print(snap.legend, file=self._stream, flush=True)
            print(plain_line(snap), file=self._stream, flush=True)
            return
        if not self._live.is_started:
            self._live.start()
        self._live.update(render(snap), refresh=True)

    def final(self, snapshot: Snapshot) -> None:
        """Always draw the last state (the summary a performer reads after a stop)."""
        self._next_s = 0.0
        self.show(0.0, snapshot)
        self.close()

    def close(self) -> None:
        if self._live is not None and self._live.is_started:
            self._live.stop()

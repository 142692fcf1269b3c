"""Calibration by hand: the range each joint can move through, its rest pose, its
positive direction, turned into the profile's ``zero``, ``direction``, ``min_deg``
and ``max_deg``.

`Calibration` is the pure part: it takes present-position readings (`observe`),
the rest pose (`set_rest`) and a positive-direction move (`set_direction`), and
gives the new values (`results`). `run_calibration` drives it from a connected
`RigBus` and a key stream (`ui.Keys`: a terminal's keys, or stdin lines for
scripts) with a live table, and with `--sim` a `posing.Poser` lets the keys move
the simulated servos.

Limits are the range seen, `MARGIN_DEG` inside it (a hand stops on or near a hard
stop, and the live loop must not drive into one), rounded inwards to 0.1 degree,
and never so far in that they leave out the rest pose (0 degrees).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from driver.bringup.lerobot import limits_deg
from driver.errors import RigError

if TYPE_CHECKING:
    from driver.profile import Profile

MARGIN_DEG = 2.0
MIN_RANGE_DEG = 5.0  # less than this was not a joint moved through its range
MIN_DIRECTION_DEG = 3.0  # a positive-direction move shorter than this says nothing


class CalibrationError(RigError, ValueError):
    """A step gave nothing usable (no range, rest outside the range, no clear direction)."""


@dataclass(frozen=True)
class Result:
    servo: str
    zero: int
    direction: int
    min_deg: float
    max_deg: float
    seen_ticks: tuple[int, int]


class Calibration:
    def __init__(self, servos: Sequence, margin_deg: float = MARGIN_DEG):
        self.servos = {s.name: s for s in servos}
        self.margin_deg = margin_deg
        self.seen: dict[str, tuple[int, int]] = {}
        self.present: dict[str, int] = {}
        self.rest: dict[str, int] = {}
        self.direction: dict[str, int] = {s.name: s.direction for s in servos}

    def observe(self, positions: dict[str, int]) -> None:
        for name, ticks in positions.items():
            if name not in self.servos:
                continue
            self.present[name] = ticks
            lo, hi = self.seen.get(name, (ticks, ticks))
            self.seen[name] = (min(lo, ticks), max(hi, ticks))

    def range_deg(self, name: str) -> float:
        lo, hi = self.seen.get(name, (0, 0))
        return (hi - lo) / self.servos[name].ticks_per_deg

    def check_ranges(self) -> None:
        short = [f"{n} ({self.range_deg(n):.1f} deg)" for n in self.servos
                 if self.range_deg(n) < MIN_RANGE_DEG]
        if short:
            raise CalibrationError(
                f"moved less than {MIN_RANGE_DEG:g} degrees: {', '.join(short)}; move each of "
                "them through its whole range by hand (torque is off), then confirm again")

    def set_rest(self, positions: dict[str, int]) -> None:
        """The rest pose: every servo's zero. It is taken into the range seen (a rest at one
        end, such as a closed gripper, is fine: the limits then start at 0 degrees)."""
        self.observe(positions)
        for name in self.servos:
            self.rest[name] = positions[name]

    def set_direction(self, name: str, start_ticks: int, end_ticks: int) -> int:
        moved_deg = (end_ticks - start_ticks) / self.servos[name].ticks_per_deg
        if abs(moved_deg) < MIN_DIRECTION_DEG:
            raise CalibrationError(
                f"{name} moved only {moved_deg:+.1f} degrees; move it at least "
                f"{MIN_DIRECTION_DEG:g} degrees in its positive direction, then confirm")
        self.direction[name] = 1 if moved_deg > 0 else -1
        return self.direction[name]

    def results(self) -> list[Result]:
        out = []
        for name, servo in self.servos.items():
            lo, hi = self.seen[name]
            zero = self.rest[name]
            limits = limits_deg(lo, hi, zero, self.direction[name], servo.ticks_per_deg,
                                self.margin_deg)
            out.append(Result(name, zero, self.direction[name], limits["min_deg"],
                              limits["max_deg"], (lo, hi)))
        return out


def table_rows(cal: Calibration) -> list[tuple[str, ...]]:
    """One row per servo: name, id, present ticks, angle from its (old) zero, range seen."""
    rows = []
    for name, servo in cal.servos.items():
        ticks = cal.present.get(name)
        lo, hi = cal.seen.get(name, (None, None))
        angle = "" if ticks is None else f"{servo.ticks_to_angle(ticks):+7.1f}"
        seen = "" if lo is None else f"{lo}..{hi}"
        rows.append((name, str(servo.id), "" if ticks is None else str(ticks), angle, seen,
                     f"{cal.range_deg(name):.1f}" if lo is not None else ""))
    return rows


HEADERS = ("servo", "id", "ticks", "deg (old zero)", "range seen (ticks)", "range (deg)")


def render_text(cal: Calibration) -> str:
    rows = [HEADERS, *table_rows(cal)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(HEADERS))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in rows)


def render_rich(cal: Calibration, title: str, footer: str):
    from rich.table import Table

    table = Table(title=title, caption=footer, caption_justify="left")
    for h in HEADERS:
        table.add_column(h, justify="right" if h != "servo" else "left")
    for row in table_rows(cal):
        table.add_row(*row)
    return table


def run_calibration(profile: Profile, bus, names: Sequence[str], keys, out, *,
                    ask_direction: bool = True, poser=None,
                    clock: Callable[[], float] = time.monotonic) -> list[Result]:
    """The three steps on a connected `bus`; `keys` is a `ui.Keys`."""
    servos = [profile.servo(n) for n in names]
    cal = Calibration(servos)
    bus.set_torque(list(names), False)
    print(f"torque is off on {', '.join(names)}: they move freely by hand", file=out, flush=True)

    def read() -> dict[str, int]:
        positions = bus.read_positions(list(names))
        cal.observe(positions)
        return positions

    help_sim = ("" if poser is None else
                f"\n{poser.help}")
    while True:
        keys.wait_for_enter(
            "step 1: move every joint through its whole range by hand, then press Enter"
            + help_sim, cal, read, poser)
        try:
            cal.check_ranges()
            break
        except CalibrationError as exc:
            print(f"not yet: {exc}", file=out, flush=True)
    while True:
        keys.wait_for_enter("step 2: hold the figure in its rest pose (every angle 0), then "
                            "press Enter" + help_sim, cal, read, poser)
        try:
            cal.set_rest(read())
            break
        except CalibrationError as exc:
            print(f"not yet: {exc}", file=out, flush=True)
    if ask_direction:
        for name in names:
            while True:
                start = read()[name]
                keys.wait_for_enter(
                    f"step 3: move `{name}` in its positive direction (counter-clockwise seen "
                    "from the tip of its axis, the right-hand rule) by 10 degrees or more, then "
                    "press Enter" + help_sim, cal, read, poser, select_servo=name)
                try:
                    d = cal.set_direction(name, start, read()[name])
                    print(f"{name}: direction {d:+d}", file=out, flush=True)
                    break
                except CalibrationError as exc:
                    print(f"not yet: {exc}", file=out, flush=True)
    return cal.results()

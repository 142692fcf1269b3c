"""A show chasing timecode: `TimecodeRunner`, the show's runner (`driver.show.run`) with
its cues' clocks on a timecode source (``show --timecode``).

Each tick of the first figure's loop, before the cue list's own work, the runner polls
the source (`poll` never waits), under the runner's lock. A cue with ``start = "HH:MM:SS:FF"`` runs while the position is inside it (from
its start for its take's length): the timecode reaching it starts it as a GO does, with
the bumpless ramp, and its take's time is then the position minus its start, so it
follows the timecode. A jump (a seek, a locate), or the timecode back after it was lost,
re-cues: the cue the position is in, ramped into at the pose it is at, else the idle
take (or a hold) until the next cue's start. Lost: every figure holds where it is. GO,
back and stop work as in any show.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

from driver.errors import InputError
from driver.observers import Tick
from driver.show.plan import ShowPlan
from driver.show.run import ShowLog, ShowRunner
from driver.show.showfile import Cue
from driver.timecode.chase import LOST, Reading
from driver.timecode.rates import Rate, check_frame, from_frames, parse_timecode, to_seconds

if TYPE_CHECKING:
    from driver.timecode.sources import TimecodeSource


class TimecodeRunner(ShowRunner):
    def __init__(self, plan: ShowPlan, source: TimecodeSource, log: ShowLog | None = None,
                 say: Callable[[str], None] | None = None, sounds: Mapping | None = None):
        super().__init__(plan, log, say, sounds)
        self.source = source
        self.reading: Reading | None = None
        self._rate: Rate | None = None
        self._spans: list[tuple[int, float, float]] = []  # (cue index, start_s, end_s)
        self._held = False
        self._chased: tuple[Cue, float] | None = None  # the cue the timecode started, its start

    def _spans_at(self, rate: Rate) -> list[tuple[int, float, float]]:
        """Each cue with a start: (its index, its start and its end in seconds at `rate`);
        a looping cue's end is after its plays (until the next GO: none)."""
        if rate != self._rate:
            self._rate = rate
            self._spans = []
            for i, cue in enumerate(self.show.cues):
                if cue.start_tc is None:
                    continue
                tc = parse_timecode(cue.start_tc)
                try:
                    check_frame(tc, rate)
                except InputError as exc:
                    self.say(f"{cue.label}: {exc}; it starts where that label would be")
                start_s = to_seconds(tc, rate)
                length_s = self.plan.cue_length_s(cue) * (cue.loops or math.inf)
                self._spans.append((i, start_s, start_s + length_s))
        return self._spans

    def _take_s(self, cue: Cue, start_s: float, pos: float) -> float:
        """Where `cue`'s take is at position `pos` (a looping cue: in its current play)."""
        offset_s, length_s = pos - start_s, self.plan.cue_length_s(cue)
        return offset_s % length_s if cue.loops != 1 and length_s > 0 else offset_s

    def step(self, figure: str, tick: Tick) -> None:
        if figure != self.first:  # the first figure's loop polls the timecode
            return super().step(figure, tick)
        with self.lock:
            now_s = self.now_s = tick.now_s
            self.t_s = tick.t_s  # (step sets them too: here, for the log's lines)
            reading = self.reading = self.source.poll(now_s)
            pos = reading.position_s
            if self.started and self.phase != "ended":
                if pos is None:
                    if reading.state == LOST and not self._held:
                        self._held = True
                        self._hold(now_s)
                        self._event("timecode", "lost: holding")
                elif reading.rate is not None:  # (a position always comes with its rate)
                    self._follow(reading, pos, now_s)
            super().step(figure, tick)
            chased = self._chased
            if chased is not None:
                cue, start_s = chased
                if self.current is not cue:  # it ended, or GO (or back) moved on
                    self._chased = None
                elif pos is not None and self.phase == "play" and not self._held:
                    t0_s = now_s - self._take_s(cue, start_s, pos)  # the take on timecode
                    for player in self.active:
                        player.play(t0_s)
        return None

    def _follow(self, reading: Reading, pos: float, now_s: float) -> None:
        assert reading.rate is not None
        spans = self._spans_at(reading.rate)
        if reading.jumped or self._held:
            self._held = False
            self._recue(spans, pos, now_s, "jumped" if reading.jumped else "back")
            return
        for i, start_s, end_s in spans:
            if i >= self.next and start_s <= pos < end_s:
                self._event("timecode", f"at {self.show.cues[i].start_tc}")
                self._chase_cue(i, start_s, pos, now_s)
                return

    def _hold(self, now_s: float) -> None:
        """Every figure holds where it is (the cue stays current) until the timecode is back."""
        self.phase, self.active = "standby", ()
        for player in self.players.values():
            player.freeze(now_s)

    def _chase_cue(self, index: int, start_s: float, pos: float, now_s: float) -> None:
        cue = self.show.cues[index]
        take_s = self._take_s(cue, start_s, pos)
        # Part way in (a seek, a late start): ramp into the pose the take is at now.
        self._start_cue(index, now_s, from_s=take_s if take_s > self.period_s else 0.0)
        self._chased = (cue, start_s)

    def _recue(self, spans, pos: float, now_s: float, why: str) -> None:
        for i, start_s, end_s in spans:
            if start_s <= pos < end_s:
                self._event("timecode", f"{why}: into {self.show.cues[i].label}")
                self._chase_cue(i, start_s, pos, now_s)
                return
        later = [i for i, start_s, _ in spans if start_s > pos]
        self.next = later[0] if later else len(self.show.cues)
        self.current, self._chased = None, None
        self._event("timecode", f"{why}: between cues")
        self._standby(now_s)

    def status_line(self) -> str:
        """The cue list's line, then the chase's state and, while it has one, the position
        as a label at its rate, as the desk shows it (``timecode locked 01:00:10:07 @25``)."""
        r = self.reading
        said = "timecode: —" if r is None else f"timecode {r.state}"
        if r is not None and r.position_s is not None and r.rate is not None:
            label = from_frames(math.floor(r.position_s * r.rate.fps + 1e-6), r.rate)
            said += f" {label.text(r.rate)} @{r.rate.name}"
        return f"{super().status_line()} · {said}"


def open_timecode(stack, args, plan: ShowPlan, say: Callable[[str], None]) -> TimecodeSource:
    """The source ``show --timecode SPEC`` chases (closed by `stack`), for a
    `TimecodeRunner`: opened before the show's sounds and buses, so a spec, file or device
    that is wrong is refused before anything else opens."""
    from driver.timecode.chase import Chase
    from driver.timecode.sources import open_source
    from driver.timecode.spec import parse_spec

    if args.freewheel_frames < 0:
        raise ValueError(f"--freewheel-frames {args.freewheel_frames}: give 0 or more frames")
    source = open_source(parse_spec(args.timecode), Chase(args.freewheel_frames))
    stack.callback(source.close)
    if not any(c.start_tc for c in plan.show.cues):
        say(f"--timecode: no cue in {plan.show.path} has a start; cues run from GO")
    return source

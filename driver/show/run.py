"""A show on the live loop: one `ShowSource` per layer, whose cursor the show sets, and
`ShowRunner`, the loop observer that runs the cue list (the actions ``go``, ``back`` and
``stop``, which any input may bind).

Each tick the runner sees the inputs' actions and the goals the tick wrote. A cue (or the
idle take, or the way back to rest) begins with a ramp: the layers' cursors held at the
take's first cursors, so the loop's speed clamp slews the figure from wherever it is to the
first pose within the profile's speeds, until every driven servo's goal is within a tick of
it (or has stopped moving); then the take's clock starts at the next tick, and the sources
play the take's cursors through the current keys, as `play` does. ``go`` starts the next
cue at once (a running one is left mid-take, bumplessly); ``back`` moves the next cue back
one (and cancels a timed wait); ``stop`` ends the run as a normal exit (the profile's
``on_exit``); the e-stop and q as everywhere. After a cue the idle take loops until the
next GO, or the figure holds the cue's end pose; after the last, the idle take, or back
to rest and the run ends. A cue's sound: `sound_clock` is the seam (the cue runs on the
loop's clock until `driver.sound` exists).

The runner's work in the tick is a few comparisons; on an event it writes one line to
the show's log (`ShowLog`, ``--record``), flushed as it goes, like a recording.
"""

from __future__ import annotations

import datetime
import json
import os
from collections.abc import Callable, Sequence

import numpy as np

from driver.input import mapping
from driver.input.base import InputState
from driver.input.sources.keyboard import QuitKey
from driver.observers import LoopObserver, RunInfo, Stop, Tick
from driver.show.plan import IDLE, FigurePlan, ShowPlan, Track
from driver.show.showfile import Cue

LOG_FORMAT = "spatialkey.show-log/1"
#: The terminal's keys in a show.
SHOW_KEYS = {"space": "go", "enter": "go", "b": "back", "backspace": "back", "s": "stop",
             "e": "estop", "q": "quit"}
#: A ramp is over when every driven servo's goal is this close to the first pose's ...
REACHED_TICKS = 1.0
#: ... or when the goals have not moved for this many ticks (the pose the keys give live
#: differs from the offline one: a servo at a limit, another solution of a joint).
SETTLED_TICKS = 5


class ShowKeys(QuitKey):
    """The terminal's keys as the show's actions (`SHOW_KEYS`); nothing off a terminal."""

    def actions(self) -> tuple[str, ...]:
        return tuple(SHOW_KEYS[k] for k in self.keys() if k in SHOW_KEYS)


def sound_clock(cue: Cue):
    """The clock a cue with a sound runs on: the seam for `driver.sound` (a player whose
    position comes from the sound's sample clock). None until it exists: the cue runs on
    the loop's clock, and `ShowRunner` says so once."""
    return None


class Player:
    """What one figure's layers are doing: holding cursors (a ramp, a wait) or playing a
    take from its clock's start `t0_s` (set by the first poll after the ramp)."""

    def __init__(self, plan: FigurePlan):
        self.plan = plan
        self.hold = plan.rest_cursors.copy()
        self.track: Track | None = None
        self.target: np.ndarray | None = None  # the first pose's ticks, while ramping
        self.t0_s: float | None = None
        self.playing = False
        self._last: np.ndarray | None = None
        self._still = 0
        self.ramp_from_s = 0.0

    def ramp_to(self, track: Track | None, now_s: float) -> None:
        """Hold the cursors at `track`'s first (None: at rest) until the goals get there."""
        self.track = track
        self.hold = self.plan.rest_cursors.copy() if track is None else track.cursors_at(0.0)
        self.target = self.plan.rest_ticks if track is None else track.ticks[0]
        self.playing, self.t0_s, self._last, self._still = False, None, None, 0
        self.ramp_from_s = now_s

    def freeze(self, now_s: float) -> None:
        """Hold the cursors where they are now."""
        if self.playing and self.track is not None and self.t0_s is not None:
            self.hold = self.track.cursors_at(now_s - self.t0_s)
        self.track, self.target, self.playing = None, None, False

    def cursor(self, layer: int, now_s: float) -> np.ndarray:
        if not self.playing:
            return self.hold[layer]
        if self.t0_s is None:
            self.t0_s = now_s  # the take's clock starts with its first tick
        track = self.track
        assert track is not None  # playing has a take
        return mapping.clamp(track.layer_paths[layer](now_s - self.t0_s)[0], track.settings)

    def step(self, command_ticks: np.ndarray, now_s: float) -> str | None:
        """"started" when a ramp ends (the take plays from the next tick), "reached" when
        the ramp to rest ends, "ended" when the take's time is up; else None."""
        if self.target is not None:
            covered = self.plan.covered
            off = np.abs(command_ticks - self.target)[covered]
            if self._last is not None and np.array_equal(self._last, command_ticks):
                self._still += 1
            else:
                self._still = 0
            self._last = command_ticks.copy()
            if off.size == 0 or off.max() <= REACHED_TICKS or self._still >= SETTLED_TICKS:
                self.target = None
                if self.track is None:
                    return "reached"
                self.playing = True
                return "started"
            return None
        track = self.track
        if (self.playing and track is not None and self.t0_s is not None
                and now_s - self.t0_s >= track.duration_s):
            return "ended"
        return None


class ShowRunner(LoopObserver):
    """Runs the cue list of `plan` for its one figure (see the module's docstring). `log`:
    a `ShowLog` or None; `say(text)`: a one-line note (the sound seam)."""

    every_tick = True
    actions = frozenset({"go", "back", "stop"})

    def __init__(self, plan: ShowPlan, log: ShowLog | None = None,
                 say: Callable[[str], None] | None = None):
        if len(plan.figures) != 1:
            raise ValueError("a ShowRunner runs one figure")
        self.plan, self.show = plan, plan.show
        self.figure = plan.figures[0]
        self.player = Player(self.figure)
        self.log, self.say = log, say or (lambda text: None)
        self.next = 0  # the cue the next GO starts (its index)
        self.current: Cue | None = None
        self.state = "standby"  # standby, cue, idle, wait, rest, ended
        self.plays = 0
        self.wait_until_s: float | None = None
        self.end_message = ""
        self.started = False
        self.now_s = self.t_s = 0.0
        self.events: list[tuple[float, str, str]] = []  # (t_s, event, what): the log's lines

    # --- the loop's side --------------------------------------------------------------

    def on_start(self, run: RunInfo) -> None:
        self.index = {n: i for i, n in enumerate(run.names)}

    def on_tick(self, tick: Tick) -> None:
        now_s = self.now_s = tick.now_s
        self.t_s = tick.t_s
        if not self.started:
            self.started = True
            self._begin(now_s)
        if self.state == "ended":
            return
        actions = tick.actions
        if actions:
            if "stop" in actions:
                return self._end("stop pressed" + (f" during {self.current.label}"
                                                   if self.current is not None else ""))
            if "back" in actions:
                self._back()
            if "go" in actions:
                self._go(now_s)
        if self.state == "wait" and self.wait_until_s is not None and now_s >= self.wait_until_s:
            self._start_cue(self.next, now_s)
        event = self.player.step(tick.command_ticks, now_s)
        if event is not None:
            self._on_player(event, now_s)

    def on_stop(self, stop: Stop) -> None:
        if self.log is not None:
            self.log.close(stop.event, stop.message, stop.t_s)

    # --- the cue list -----------------------------------------------------------------

    def _begin(self, now_s: float) -> None:
        """The show's start: a first cue with a wait counts it from now; else the idle
        take, or the rest pose, until the first GO."""
        self._event("show", f"{len(self.show.cues)} cues")
        first = self.show.cues[0]
        if first.wait_s is not None:
            self._wait(first, now_s)
        else:
            self._standby(now_s)

    def _go(self, now_s: float) -> None:
        if self.next >= len(self.show.cues):
            self._event("go", "no cue left to go")
            return
        self._event("go", self.show.cues[self.next].label)
        self._start_cue(self.next, now_s)

    def _back(self) -> None:
        self.next = max(0, self.next - 1)
        if self.state == "wait":  # the operator takes over from the timed wait
            self.state = "standby"
        self._event("back", f"next: {self.show.cues[self.next].label}")

    def _start_cue(self, index: int, now_s: float) -> None:
        cue = self.show.cues[index]
        self.current, self.next, self.plays, self.state = cue, index + 1, 0, "cue"
        if cue.sound is not None and sound_clock(cue) is None:
            self.say(f"{cue.label}: its sound {cue.sound.name} is not played (sound playback "
                     "is not in this build); the cue runs on the loop's clock")
        track = self.figure.cues.get(cue.number)
        if track is None:  # nothing for this figure: it holds until the next GO
            self.player.freeze(now_s)
            self._event("hold", cue.label)
            return
        self.player.ramp_to(track, now_s)
        self._event("ramp", cue.label)

    def _wait(self, cue: Cue, now_s: float) -> None:
        assert cue.wait_s is not None  # a cue that waits for GO has no timed wait
        self.state, self.wait_until_s = "wait", now_s + cue.wait_s
        self.player.freeze(now_s)
        self._event("wait", f"{cue.label} in {cue.wait_s:g} s")

    def _standby(self, now_s: float) -> None:
        """Until the next GO: the idle take, else hold where the figure is."""
        idle = self.figure.idle
        if idle is not None:
            self.state = "idle"
            self.player.ramp_to(idle, now_s)
            self._event("ramp", IDLE)
        else:
            self.state = "standby"
            self.player.freeze(now_s)

    def _on_player(self, event: str, now_s: float) -> None:
        player = self.player
        cue = self.current
        what = IDLE if self.state == "idle" or cue is None else cue.label
        if event == "reached":
            self._event("rest", f"reached after {now_s - player.ramp_from_s:.2f} s")
            return self._end(f"the show ended: {len(self.show.cues)} cues played")
        if event == "started":
            self._event("start", f"{what} (ramp {now_s - player.ramp_from_s:.2f} s)")
            return None
        # ended: the take's time is up
        if self.state == "idle" or cue is None:
            player.ramp_to(player.track, now_s)  # loops, from its end back to its start
            return None
        self.plays += 1
        if cue.loops == 0 or self.plays < cue.loops:
            self._event("loop", f"{cue.label} play {self.plays + 1}")
            player.ramp_to(player.track, now_s)
            return None
        self._event("end", cue.label)
        self.current = None
        if self.next < len(self.show.cues):
            nxt = self.show.cues[self.next]
            return self._wait(nxt, now_s) if nxt.wait_s is not None else self._standby(now_s)
        if self.figure.idle is not None:
            return self._standby(now_s)
        self.state = "rest"
        player.ramp_to(None, now_s)
        self._event("ramp", "rest")
        return None

    def _end(self, message: str) -> None:
        self.state, self.end_message = "ended", message
        self.player.freeze(self.now_s)
        self._event("ended", message)

    def _event(self, event: str, what: str) -> None:
        self.events.append((self.t_s, event, what))
        if self.log is not None:
            cue = self.current
            self.log.write(self.t_s, event, what, None if cue is None else cue.number)

    # --- what the panel shows ---------------------------------------------------------

    def status_line(self) -> str:
        """``cues: 1 'hello' · >2 'wave' 0.4/1.0 s · 3 'bye' · next GO: 3 'bye'``."""
        parts = []
        player = self.player
        for cue in self.show.cues:
            text = f"{cue.number} {cue.name!r}"
            if cue is self.current:
                if player.playing and player.t0_s is not None and player.track is not None:
                    length = player.track.duration_s
                    text = f">{text} {min(self.now_s - player.t0_s, length):.1f}/{length:.1f} s"
                elif player.target is not None:
                    text = f">{text} ramping"
                else:
                    text = f">{text} holding"
            parts.append(text)
        state = {"idle": "idle take", "wait": f"auto in {max(0.0, (self.wait_until_s or 0) - self.now_s):.1f} s",
                 "rest": "to rest", "ended": "ended"}.get(self.state, "")
        nxt = (f"next GO: {self.show.cues[self.next].number} {self.show.cues[self.next].name!r}"
               if self.next < len(self.show.cues) else "no cue left")
        return "cues: " + " · ".join(parts + [p for p in (state, nxt) if p])


class ShowSource:
    """One layer's cursor as the show sets it (`driver.input.base.CursorSource`). The
    first layer's source also polls the show's control inputs (`controls`: input sources
    whose actions, go, back, stop, the e-stop, count; their cursors move nothing) and the
    terminal's keys, and says ``end`` when the show has ended."""

    kind = "show"
    quit_key = False
    duration_s = None

    def __init__(self, runner: ShowRunner, layer: int, controls: Sequence = (),
                 keys: ShowKeys | None = None):
        self.runner, self.layer = runner, layer
        self.controls, self.keys = tuple(controls), keys
        self.quit_key = keys is not None and keys.active
        said = [c.description or c.kind for c in self.controls]
        if self.quit_key:
            said.append("the terminal's keys")
        self.description = f"show {runner.show.name!r}" + (f" ({', '.join(said)})"
                                                             if said else "")

    @property
    def estop(self) -> str:
        return " / ".join(e for e in (getattr(c, "estop", "") for c in self.controls) if e)

    @property
    def end_message(self) -> str:
        return self.runner.end_message

    def poll(self, now_s: float) -> InputState:
        actions: tuple[str, ...] = ()
        for control in self.controls:
            actions += control.poll(now_s).actions
        if self.keys is not None:
            actions += self.keys.actions()
        if self.runner.state == "ended" and self.layer == 0:
            actions += ("end",)
        return InputState(self.runner.player.cursor(self.layer, now_s), 0, actions)

    def close(self) -> None:
        pass  # the controls are the command's to close


class ShowLog:
    """What played when: JSON Lines, a header, one line per event, a stop line; each line
    flushed as it goes (a crash loses at most the line being written)."""

    def __init__(self, path: str | os.PathLike, plan: ShowPlan, *, replace: bool = False):
        from spatialkey.files import check_output

        check_output(path, force=replace, verb="record")
        self.path = path
        self._file = open(path, "w" if replace else "x", encoding="utf-8")  # noqa: SIM115
        show = plan.show
        self._line({"format": LOG_FORMAT, "show": show.name, "show_path": str(show.path),
                    "started_at": datetime.datetime.now(datetime.UTC).isoformat(),
                    "figures": [f.figure.name for f in plan.figures],
                    "cues": [{"number": c.number, "name": c.name,
                              "length_s": round(plan.cue_length_s(c), 6)} for c in show.cues]})

    def _line(self, obj: dict) -> None:
        self._file.write(json.dumps(obj) + "\n")
        self._file.flush()

    def write(self, t_s: float, event: str, what: str, cue: int | None) -> None:
        self._line({"t": round(t_s, 6), "event": event, "what": what}
                   | ({} if cue is None else {"cue": cue}))

    def close(self, stop: str, message: str, t_s: float) -> None:
        if self._file.closed:
            return
        self._line({"t": round(t_s, 6), "stop": stop, "message": message})
        self._file.close()


def read_log(path: str | os.PathLike) -> list[dict]:
    """A show log's lines (for tests and tools)."""
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]

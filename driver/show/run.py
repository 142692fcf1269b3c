"""A show on the live loop: one `ShowSource` per layer, whose cursor the show sets, and
`ShowRunner`, which runs the cue list through an observer of each figure's loop
(`FigureObserver`: the actions ``go``, ``back`` and ``stop``, which any input may bind).
Several figures share one runner, each on its own loop.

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
to rest and the run ends. A cue's sound (`driver.sound`) starts with its take's clock,
and the take runs on the sound's sample clock (`Sound.position_s`); the cue ends when
both its takes and its sound are over; a GO, a stop or the show's end silences it.

The runner's work in the tick is a few comparisons under its lock; on an event it writes one line to
the show's log (`ShowLog`, ``--record``), flushed as it goes, like a recording.
"""

from __future__ import annotations

import datetime
import json
import os
import threading
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from driver.input import mapping
from driver.input.base import InputState
from driver.input.sources.keyboard import QuitKey
from driver.observers import LoopObserver, Stop, Tick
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


class Player:
    """What one figure's layers do: hold cursors (a ramp, a wait), or play a take from
    its clock's start. `cursor` reads one snapshot (`_now`), replaced whole, so the
    figure's loop never sees half of a change another figure's loop made."""

    def __init__(self, plan: FigurePlan):
        self.plan = plan
        # (hold, track, t0_s, sound): the take's time is the sound's position, if it has one
        self._now: tuple = (plan.rest_cursors.copy(), None, 0.0, None)
        self.track: Track | None = None  # what it ramps to or plays (None: rest)
        self.target: np.ndarray | None = None  # the first pose's ticks, while ramping
        self.mask = plan.covered  # the servos the ramp waits for
        self.exact = True  # the ramp ends at the target, not only once the goals settle
        self.at_pose = False
        self.t0_s: float | None = None
        self._last: np.ndarray | None = None
        self._still = 0
        self.ramp_from_s = 0.0

    @property
    def playing(self) -> bool:
        return self._now[1] is not None

    def ramp_to(self, track: Track | None, now_s: float, live: int | None = None,
                from_s: float = 0.0) -> None:
        """Hold the cursors at `track`'s `from_s` seconds in (None: at rest) until the
        goals get there; not waiting for the servos of layer `live` (driven live)."""
        plan = self.plan
        self.mask = plan.covered if live is None else plan.covered & ~plan.layer_servos[live]
        hold = plan.rest_cursors.copy() if track is None else track.cursors_at(from_s)
        self._now = (hold, None, 0.0, None)
        self.track, self.t0_s, self.at_pose, self.sound = track, None, False, None
        # Part way in, the pose there is the keys' at that cursor, which the offline track
        # (speed-clamped) may lag: the ramp ends when the goals settle.
        self.exact = from_s == 0.0
        self.target = plan.rest_ticks if track is None else track.ticks[
            min(int(np.searchsorted(track.t_s, from_s)), len(track.t_s) - 1)]
        self._last, self._still, self.ramp_from_s = None, 0, now_s

    def play(self, t0_s: float, sound=None) -> None:
        """Play the take ramped to, its time 0 at `t0_s` (the cursors held till then), or
        on `sound`'s clock (`driver.sound.Sound.position_s`), started by the caller."""
        self.target, self.t0_s, self.sound = None, t0_s, sound
        if self.track is not None:
            self._now = (self._now[0], self.track, t0_s, sound)

    def time_s(self, now_s: float) -> float:
        """The take's time at `now_s`."""
        _, _, t0_s, sound = self._now
        return sound.position_s(now_s) if sound is not None else max(0.0, now_s - t0_s)

    def freeze(self, now_s: float) -> None:
        """Hold the cursors where they are now."""
        hold, track, _, _ = self._now
        if track is not None:
            hold = track.cursors_at(self.time_s(now_s))
        self._now = (hold, None, 0.0, None)
        self.track, self.target, self.at_pose, self.sound = None, None, False, None

    def cursor(self, layer: int, now_s: float) -> np.ndarray:
        hold, track, t0_s, sound = self._now
        if track is None:
            return hold[layer]
        t_s = sound.position_s(now_s) if sound is not None else max(0.0, now_s - t0_s)
        return mapping.clamp(track.layer_paths[layer](t_s)[0], track.settings)

    def check(self, command_ticks: np.ndarray) -> bool:
        """While ramping: whether the goals written are at the first pose (within
        `REACHED_TICKS` on every driven servo) or have settled elsewhere."""
        if self.target is None or self.at_pose:
            return self.at_pose
        off = np.abs(command_ticks - self.target)[self.mask]
        if self._last is not None and np.array_equal(self._last, command_ticks):
            self._still += 1
        else:
            self._still = 0
        self._last = command_ticks.copy()
        self.at_pose = bool(off.size == 0 or (self.exact and off.max() <= REACHED_TICKS)
                            or self._still >= SETTLED_TICKS)
        return self.at_pose

    def done(self, now_s: float) -> bool:
        """Its take's time is up (it holds the take's end from there)."""
        track = self.track
        return track is None or (self.t0_s is not None
                                 and self.time_s(now_s) >= track.duration_s)


class ShowRunner:
    """Runs the cue list of `plan` (see the module's docstring), for each of its figures'
    loops: `observer(figure)` is the figure's loop observer, `ShowSource` its layers'
    cursors. The figures ramp and play together: a take's clock starts when every figure
    in it is at its first pose, and a cue ends when every figure's take has. The first
    figure's loop reads the show's inputs. `log`: a `ShowLog` or None; `say(text)`: a
    one-line note (the sound seam). The loops call in from their threads, under `lock`."""

    def __init__(self, plan: ShowPlan, log: ShowLog | None = None,
                 say: Callable[[str], None] | None = None, sounds: Mapping | None = None):
        self.plan, self.show = plan, plan.show
        # The cues' sounds by path (`driver.sound.Sound`s, open; the caller closes them).
        self.sounds = dict(sounds or {})
        self.sound = None  # the one playing
        self.players = {f.figure.name: Player(f) for f in plan.figures}
        self.first = plan.figures[0].figure.name  # its loop reads the show's inputs
        self.period_s = 1.0 / self.show.rate_hz
        self.log, self.say = log, say or (lambda text: None)
        self.lock = threading.RLock()
        self.next = 0  # the cue the next GO starts (its index)
        self.current: Cue | None = None
        self.phase = "standby"  # standby, wait, ramp, play, live, ended
        self.from_s = 0.0  # where in its take the ramp's take starts (a seek's)
        self.what = ""  # what ramps or plays: a cue's label, IDLE or "rest"
        self.active: tuple[Player, ...] = ()  # the players in it
        self.plays = 0
        self.wait_until_s: float | None = None
        self.abort = ""  # the action every figure's first source says: "end" or "estop"
        self.end_event, self.end_message = "exit", ""  # how "end" ends a loop
        self.started = False
        self.now_s = self.t_s = 0.0
        self.events: list[tuple[float, str, str]] = []  # (t_s, event, what): the log's lines
        # A show across hosts (`driver.hosts.cues`): a GO's cue starts its take `preroll_s`
        # after the GO, and `on_go(index, at_s)` is told when; `at_s`: the current ramp's
        # scheduled start (None: as soon as every figure is at its first pose).
        self.preroll_s = 0.0
        self.on_go: Callable[[int, float], None] | None = None
        self.at_s: float | None = None

    @property
    def state(self) -> str:
        """standby, wait, idle (the idle take), cue, rest or ended."""
        if self.phase == "live":
            return "cue"
        if self.phase in ("ramp", "play"):
            return {IDLE: "idle", "rest": "rest"}.get(self.what, "cue")
        return self.phase

    def observer(self, figure: str) -> FigureObserver:
        return FigureObserver(self, figure)

    # --- the loops' side --------------------------------------------------------------

    def step(self, figure: str, tick: Tick) -> None:
        with self.lock:
            now_s = self.now_s = tick.now_s
            if figure == self.first:
                self.t_s = tick.t_s
            if not self.started:
                self.started = True
                self._begin(now_s)
            if self.phase == "ended":
                return
            actions = tick.actions if figure == self.first else ()
            if actions:
                if "stop" in actions:
                    return self._end("stop pressed" + (f" during {self.current.label}"
                                                       if self.current is not None else ""))
                if "back" in actions:
                    self._back()
                if "go" in actions:
                    self._go(now_s)
            if self.phase == "wait" and self.wait_until_s is not None \
                    and now_s >= self.wait_until_s:
                self._start_cue(self.next, now_s)
            player = self.players[figure]
            if self.phase == "ramp":
                if player in self.active:
                    player.check(tick.command_ticks)
                if all(p.at_pose for p in self.active):
                    self._at_pose(now_s)
            elif self.phase == "play" and all(p.done(now_s) for p in self.active) and (
                    self.sound is None or self.sound.ended(now_s)):
                self._played(now_s)

    def stopped(self, figure: str, stop: Stop) -> None:
        """A figure's loop stopped: the others stop too (an e-stop as an e-stop)."""
        with self.lock:
            if self.log is not None:
                self.log.stop(stop.t_s, figure, stop.event, stop.message)
            self._stop_sound()
            if self.phase != "ended":  # not the show's end: the others stop as a fault
                said = f"figure {figure!r} stopped ({stop.event}): {stop.message}"
                self.abort = "estop" if stop.event == "estop" else "end"
                self.phase, self.end_event, self.end_message = "ended", "fault", said
                self._event("ended", said)

    # --- the cue list -----------------------------------------------------------------

    def _begin(self, now_s: float) -> None:
        """The show's start: a first cue with a wait counts it from now; else the idle
        take, or the rest pose, until the first GO."""
        self._event("show", _cues(len(self.show.cues)))
        first = self.show.cues[0]
        if first.wait_s is not None:
            self._wait(first, now_s)
        elif any(f.idle is not None for f in self.plan.figures):
            self._standby(now_s)
        else:
            self._ramp("rest", [(p, None) for p in self.players.values()], now_s,
                       ending=False)

    def _go(self, now_s: float) -> None:
        if self.next >= len(self.show.cues):
            cue = self.current
            if cue is not None and (cue.loops == 0 or self.phase == "live"):  # until a GO
                self._event("go", f"{cue.label} " + ("ends" if self.phase == "live"
                                                      else "stops looping"))
                self._event("end", cue.label)
                self.current = None
                return self._after_last(now_s)
            self._event("go", "no cue left to go")
            return None
        self._event("go", self.show.cues[self.next].label)
        at_s = now_s + self.preroll_s
        if self.on_go is not None:
            self.on_go(self.next, at_s)
        self._start_cue(self.next, now_s, at_s=at_s if self.preroll_s else None)

    def _back(self) -> None:
        self.next = max(0, self.next - 1)
        if self.phase == "wait":  # the operator takes over from the timed wait
            self.phase = "standby"
        self._event("back", f"next: {self.show.cues[self.next].label}")

    def start_cue(self, index: int, now_s: float, from_s: float = 0.0,
                  at_s: float | None = None) -> None:
        """Start cue `index` (0-based) now, `from_s` seconds into it (a chase's seek),
        bumplessly: a ramp to the pose there, then its takes (and sound) from there, not
        before `at_s` if given (a start scheduled across hosts). For a caller outside the
        loops (a timecode chase, a show's master on another host); GO does this too."""
        with self.lock:
            if self.phase != "ended":
                self._event("cue", f"{self.show.cues[index].label} at {from_s:.2f} s")
                self._start_cue(index, now_s, from_s, at_s)

    def _start_cue(self, index: int, now_s: float, from_s: float = 0.0,
                   at_s: float | None = None) -> None:
        cue = self.show.cues[index]
        self.at_s = at_s
        self.current, self.next, self.plays = cue, index + 1, 0
        self._stop_sound()
        if cue.sound is not None and cue.sound not in self.sounds:
            self.say(f"{cue.label}: its sound {cue.sound.name} is not played (no sound was "
                     "opened for it); the cue runs on the loop's clock")
        moves = [(self.players[f.figure.name], f.cues[cue.number])
                 for f in self.plan.figures if cue.number in f.cues]
        if not moves:  # a live layer and no takes: live until the next GO
            sound = self.sounds.get(cue.sound) if cue.sound is not None else None
            if sound is not None:
                sound.start(from_s=0.0)
                self.sound = sound
            self.phase, self.what, self.active = "live", cue.label, ()
            for player in self.players.values():
                player.freeze(now_s)
            self._event("live", f"{cue.label}: layer {cue.live.layer!r} from "
                                f"{cue.live.input}" if cue.live else cue.label)
            return
        self._ramp(cue.label, moves, now_s, from_s=from_s)

    def _ramp(self, what: str, moves, now_s: float, ending: bool = True,
              from_s: float = 0.0) -> None:
        """Ramp the players of `moves` ([(Player, Track or None for rest)]) to their
        takes' first poses (not waiting for a layer the current cue drives live); the
        others hold where they are."""
        self._stop_sound()
        self.phase, self.what, self.from_s = "ramp", what, from_s
        self.active = tuple(p for p, _ in moves)
        self._ending = ending
        for player in self.players.values():
            if player not in self.active:
                player.freeze(now_s)
        live = self._live_layer() if what != IDLE and what != "rest" else None
        for player, track in moves:
            mine = live is not None and live[0] is player
            player.ramp_to(track, now_s, live[1] if mine and live else None, from_s)
        self._event("ramp", what)

    def _live_layer(self) -> tuple[Player, int] | None:
        """(the player, its layer) the current cue drives live, if it does."""
        cue = self.current
        if cue is None or cue.live is None:
            return None
        player = self.players[cue.live.figure]
        return player, player.plan.layer_index(cue.live.layer)

    def live_now(self, player: Player, layer: int) -> bool:
        """Whether `player`'s `layer` follows its live input now (the current cue's)."""
        live = self._live_layer()
        return live is not None and live[0] is player and live[1] == layer

    def _at_pose(self, now_s: float) -> None:
        ramp_s = max((now_s - p.ramp_from_s for p in self.active), default=0.0)
        if self.what == "rest":
            self._event("rest", f"reached after {ramp_s:.2f} s")
            if self._ending:
                self._end(f"the show ended: {_cues(len(self.show.cues))} played")
            else:
                self.phase = "standby"
            return
        # The take's time is from_s at the next tick of every figure's loop, or at the
        # start scheduled for it if that is later.
        start_s = now_s + self.period_s
        if self.at_s is not None:
            start_s, self.at_s = max(start_s, self.at_s), None
        t0_s = start_s - self.from_s
        cue = self.current
        sound = None if cue is None or cue.sound is None or self.what == IDLE \
            else self.sounds.get(cue.sound)
        if sound is not None:  # the take's clock is the sound's, from its first sample
            sound.start(from_s=min(self.from_s, sound.length_s))
            self.sound = sound
        for player in self.active:
            player.play(t0_s, sound)
        self.phase = "play"
        self._event("start", f"{self.what} (ramp {ramp_s:.2f} s"
                    + (f", sound {cue.sound.name})" if sound is not None and cue and cue.sound
                       else ")"))

    def _stop_sound(self) -> None:
        if self.sound is not None:
            self.sound.stop()
            self.sound = None

    def _wait(self, cue: Cue, now_s: float) -> None:
        assert cue.wait_s is not None  # a cue that waits for GO has no timed wait
        self._stop_sound()
        self.phase, self.wait_until_s, self.active = "wait", now_s + cue.wait_s, ()
        for player in self.players.values():
            player.freeze(now_s)
        self._event("wait", f"{cue.label} in {cue.wait_s:g} s")

    def _standby(self, now_s: float) -> None:
        """Until the next GO: the idle take, else hold where the figures are."""
        moves = [(self.players[f.figure.name], f.idle) for f in self.plan.figures
                 if f.idle is not None]
        if moves:
            return self._ramp(IDLE, moves, now_s)
        self._stop_sound()
        self.phase, self.active = "standby", ()
        for player in self.players.values():
            player.freeze(now_s)
        return None

    def _played(self, now_s: float) -> None:
        """Every figure's take is over."""
        moves = [(p, p.track) for p in self.active]
        if self.what == IDLE:
            self._ramp(IDLE, moves, now_s)  # loops, from its end back to its start
            return
        cue = self.current
        assert cue is not None  # a cue played
        self.plays += 1
        if cue.loops == 0 or self.plays < cue.loops:
            self._event("loop", f"{cue.label} play {self.plays + 1}")
            self._ramp(cue.label, moves, now_s)
            return
        self._event("end", cue.label)
        self.current = None
        if self.next < len(self.show.cues):
            nxt = self.show.cues[self.next]
            if nxt.wait_s is not None:
                self._wait(nxt, now_s)
            else:
                self._standby(now_s)
        else:
            self._after_last(now_s)

    def _after_last(self, now_s: float) -> None:
        """After the last cue: the idle take until stopped, else back to rest and the end."""
        if any(f.idle is not None for f in self.plan.figures):
            self._standby(now_s)
        else:
            self._ramp("rest", [(p, None) for p in self.players.values()], now_s)

    def _end(self, message: str) -> None:
        self._stop_sound()
        self.phase, self.end_message, self.abort = "ended", message, "end"
        for player in self.players.values():
            player.freeze(self.now_s)
        self._event("ended", message)

    def _event(self, event: str, what: str) -> None:
        self.events.append((self.t_s, event, what))
        if self.log is not None:
            cue = self.current
            self.log.write(self.t_s, event, what, None if cue is None else cue.number)

    # --- what the panel shows ---------------------------------------------------------

    def cue_now(self) -> tuple[int, str]:
        """The current cue as (number, name); (0, "") between cues (``--osc-out``)."""
        cue = self.current
        return (0, "") if cue is None else (cue.number, cue.name)

    def status_line(self) -> str:
        """``cues: 1 'hello' · >2 'wave' 0.4/1.0 s · 3 'bye' · next GO: 3 'bye'``."""
        parts = []
        cue_now = self.current
        for cue in self.show.cues:
            text = f"{cue.number} {cue.name!r}"
            if cue is cue_now:
                if self.phase == "play":
                    length = self.plan.cue_length_s(cue)
                    at_s = min(max((p.time_s(self.now_s) for p in self.active),
                                   default=0.0), length)
                    text = f">{text} {at_s:.1f}/{length:.1f} s"
                else:
                    text = f">{text} " + {"ramp": "ramping", "live": "live"}.get(self.phase,
                                                                               "holding")
            parts.append(text)
        wait_s = max(0.0, (self.wait_until_s or 0.0) - self.now_s)
        state = {"idle": "idle take", "wait": f"auto in {wait_s:.1f} s", "rest": "to rest",
                 "ended": "ended"}.get(self.state, "")
        nxt = (f"next GO: {self.show.cues[self.next].number} {self.show.cues[self.next].name!r}"
               if self.next < len(self.show.cues) else "no cue left")
        return "cues: " + " · ".join(parts + [p for p in (state, nxt) if p])


class FigureObserver(LoopObserver):
    """One figure's loop observer: hands each tick (its actions, the goals written) and
    the stop to the `ShowRunner`."""

    every_tick = True
    actions = frozenset({"go", "back", "stop"})

    def __init__(self, runner: ShowRunner, figure: str):
        self.runner, self.figure = runner, figure

    def on_tick(self, tick: Tick) -> None:
        self.runner.step(self.figure, tick)

    def on_stop(self, stop: Stop) -> None:
        self.runner.stopped(self.figure, stop)


class ShowSource:
    """One layer's cursor as the show sets it (`driver.input.base.CursorSource`). A
    figure's first layer's source says the show's end (or another figure's stop) to its
    loop; the first figure's also polls the show's control inputs (`controls`: input
    sources whose actions, go, back, stop, the e-stop, count; their cursors move nothing)
    and the terminal's keys."""

    kind = "show"
    quit_key = False
    duration_s = None

    def __init__(self, runner: ShowRunner, figure: str, layer: int, controls: Sequence = (),
                 keys: ShowKeys | None = None, live: Mapping | None = None):
        self.runner, self.layer = runner, layer
        self.player = runner.players[figure]
        self.controls, self.keys = tuple(controls), keys
        # The inputs that drive this layer live in a cue, by cue number (`live_inputs`).
        self.live = dict(live or {})
        self._live_sources = tuple({id(s): s for s in self.live.values()}.values())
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

    @property
    def end_event(self) -> str:
        return self.runner.end_event

    def poll(self, now_s: float) -> InputState:
        actions: tuple[str, ...] = ()
        for control in self.controls:
            actions += control.poll(now_s).actions
        if self.keys is not None:
            actions += self.keys.actions()
        runner = self.runner
        if runner.abort and self.layer == 0:
            actions += (runner.abort,)
        if self._live_sources:
            # Polled every tick, whoever's cue it is: a live input stays current (and its
            # e-stop honoured) between its cues.
            states = {id(s): s.poll(now_s) for s in self._live_sources}
            for state in states.values():
                actions += state.actions
            cue = runner.current
            if cue is not None and cue.number in self.live and \
                    runner.live_now(self.player, self.layer):
                state = states[id(self.live[cue.number])]
                return InputState(state.cursor, state.buttons, actions)
        return InputState(self.player.cursor(self.layer, now_s), 0, actions)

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

    def stop(self, t_s: float, figure: str, stop: str, message: str) -> None:
        """A figure's loop stopped (the stop line, as a recording's)."""
        if not self._file.closed:
            self._line({"t": round(t_s, 6), "figure": figure, "stop": stop,
                        "message": message})

    def close(self) -> None:
        self._file.close()


def read_log(path: str | os.PathLike) -> list[dict]:
    """A show log's lines (for tests and tools)."""
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def live_inputs(plan: ShowPlan, open_input: Callable) -> dict[tuple[str, int], dict]:
    """The inputs of the show's live layers: {(figure, layer): {cue number: source}}, one
    source per figure, layer and spec, opened by ``open_input(spec, figure_plan, layer)``
    (the command opens them before any bus, as `perform` opens its inputs)."""
    out: dict[tuple[str, int], dict] = {}
    opened: dict[tuple[str, int, str], object] = {}
    for cue in plan.show.cues:
        live = cue.live
        if live is None:
            continue
        fig = next(f for f in plan.figures if f.figure.name == live.figure)
        layer = fig.layer_index(live.layer)
        key = (live.figure, layer, live.input)
        if key not in opened:
            opened[key] = open_input(live.input, fig, layer)
        out.setdefault((live.figure, layer), {})[cue.number] = opened[key]
    return out


def _cues(n: int) -> str:
    return f"{n} cue" if n == 1 else f"{n} cues"

"""The live loop: input → cursor → pose → servo goals → safety → one sync write per bus.

Owns the loop's run: a fixed rate or as fast as the bus allows (paced by
`driver.pacing`, counted by `driver.tickstats`), the stop conditions (duration,
end of a scripted input, a source's ``end`` action (the show's end: the source's
`end_event`, "exit" unless it says), Ctrl-C, e-stop, a stall, a servo hardware error,
a vanished port or device) and the torque policy applied at the stop
(`SafetyPolicy.action_for`). The tick math is `driver.tickmath.TickMath` and
`driver.safety`; the I/O is a `driver.bus.RigBus` and the input sources. What
watches the run (the recorder, the takes, the status panel, the stage) is an
observer of each tick and of the stop (`driver.observers`), given to the loop.

Layered performance: each `Layer` is a keyframe set covering some joints, with
its own input (a device, a script, or a recording being replayed). `TickMath`
evaluates every layer from its own cursor each tick; servos no layer covers
hold where they were at start.

Ctrl-C, SIGTERM and SIGHUP are turned into a flag checked between ticks (while
the loop runs in the main thread; `driver.signals.as_flag`), so a stop never
cuts a bus transaction in half and the torque policy always goes out on a clean
bus. The run knows which servos it switched on (`_start`): a start that fails
part way leaves every servo as the policy says, and the messages say what
really happened to torque.
"""

from __future__ import annotations

import contextlib
import gc
import math
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from driver import realtime, safety, signals
from driver.errors import (
    BusError,
    InputError,
    SafetyStop,
    ServoFaultError,
    ServoTimeoutError,
)
from driver.observers import LoopObserver, RunInfo, Stop, Tick, observer_lists
from driver.pacing import LEAD_MIN_S, MAX_OVERSLEEP_S, Pacer, wait_until
from driver.run import Layer, RunResult
from driver.tickmath import Ticker, TickMath
from driver.tickstats import STATS_WINDOW, TickStats, Timing, write_jitter_ms
from spatialkey.performance import servo_key

if TYPE_CHECKING:
    from driver.profile import Profile

#: Feedback reads a servo may miss in a row (its retries spent) before the run stops.
FEEDBACK_MISSES_ALLOWED = 2
#: The message of a run ended by the input's quit key (q): an interrupt, as Ctrl-C is.
QUIT_MESSAGE = "q pressed"

__all__ = [  # with the run's data, tick statistics and pacing, where its users find them
    "LEAD_MIN_S", "MAX_OVERSLEEP_S", "STATS_WINDOW", "Layer", "LiveLoop", "Pacer",
    "RunResult", "TickStats", "Timing", "check_timing", "make_tick_math", "result_torque_text",
    "torque_text", "unreached", "where", "write_jitter_ms"]


@dataclass(frozen=True)
class TorqueOutcome:
    """What the torque policy did at a stop (`LiveLoop._apply_policy`)."""

    action: str  # the rest's: "hold", "torque_off" or "none" (RunResult.action)
    offending: tuple[str, ...]  # switched off whatever the policy
    off: tuple[str, ...]  # every servo torque off was sent to
    read: Mapping[str, bool]  # Torque Enable read back after, of those that answered
    hold_failed: Mapping[str, BusError]  # servos hold could not switch on, and why

    @property
    def read_off(self) -> tuple[str, ...]:
        return tuple(n for n in self.off if self.read.get(n) is False)

    @property
    def unconfirmed(self) -> tuple[str, ...]:
        """Torque off not read back off, or torque on not confirmed (RunResult's)."""
        return (tuple(n for n in self.off if self.read.get(n) is not False)
                + tuple(self.hold_failed))


def make_tick_math(profile: Profile, keyframe_sets, keys_paths) -> TickMath:
    """The tick math for these layers, each set named by its file: in a set that does not
    fit the profile, and in the refusal of a cursor out of a set's reach."""
    for path, kset in zip(keys_paths, keyframe_sets, strict=True):
        if not kset.keys:
            from spatialkey import KeyframeError

            raise KeyframeError("the keyframe set has no keys; add one (spatialkey teach) "
                                "before performing with it", path=str(path))
    from driver.session import cursor_box

    for path, kset in zip(keys_paths, keyframe_sets, strict=True):
        box = cursor_box(profile, [kset])  # the profile's [cursor] box, else around the keys
        why = kset.box_beyond_reach(*box)
        if why:
            from spatialkey import KeyframeError

            raise KeyframeError(f"{why}: the cursor box {np.round(box[0], 6).tolist()}.."
                                f"{np.round(box[1], 6).tolist()} (the profile's [cursor]) "
                                "reaches further than these keys allow; spread the keys' "
                                "cursors over more of it, or shrink the box", path=str(path))
    return TickMath(profile, keyframe_sets, sources=keys_paths)


@contextlib.contextmanager
def _gc_frozen():
    """Everything alive at the start of a run (numpy, numba, scipy, the SDKs: hundreds of
    thousands of objects) is moved out of the cyclic collector's sight (`gc.freeze`), so
    a full collection during the run walks only what the run made: milliseconds of
    pause mid-tick become microseconds. The collector still runs; nothing is disabled."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def check_timing(profile: Profile, rate_hz: float | None, feedback_every: int | None = None,
                 feedback_group: int | None = None, *, rate_from: str = "--rate") -> None:
    """Refuse a rate, or a spacing of feedback reads, under which a safety check would be
    meaningless (a ValueError naming the flag and the bound; `rate_from` names where the
    rate came from). At a fixed rate: a tick period over half the profile's
    stall_timeout_ms would make every tick a stall; a servo read less often than its
    tracking_timeout_ms would leave the running checks a read too late. ``rate_hz=None``
    (as fast as the bus allows) has no period to check. Commands call it before anything
    opens; `LiveLoop` again."""
    if rate_hz is None:
        return
    safety = profile.safety
    period_s = 1.0 / rate_hz
    if period_s > safety.stall_timeout_s / 2:
        raise ValueError(
            f"{rate_from} {rate_hz:g}: a tick every {period_s * 1000:.0f} ms is over half the "
            f"profile's stall_timeout_ms {safety.stall_timeout_s * 1000:g}, so the stall check "
            f"would stop the run at its first late tick; give a rate of at least "
            f"{2 / safety.stall_timeout_s:g} Hz, or raise [safety] stall_timeout_ms")
    every = feedback_every or min(b.feedback_every for b in profile.buses)
    group = feedback_group or len(profile.servos)
    turns = -(-len(profile.servos) // group)  # reads until a servo's turn comes again
    read_s = every * turns * period_s
    if read_s > safety.tracking_timeout_s:
        every_from = f"--feedback-every {every}" if feedback_every else \
            f"the profile's feedback_every {every}"
        raise ValueError(
            f"{every_from} at {rate_from} {rate_hz:g}"
            + (f" with --feedback-group {group} ({turns} reads in turn)" if turns > 1 else "")
            + f": each servo is read every {read_s * 1000:.0f} ms, longer than the profile's "
            f"tracking_timeout_ms {safety.tracking_timeout_s * 1000:g}, so the running checks "
            f"would act a read late; read each servo at least every "
            f"{safety.tracking_timeout_s * 1000:g} ms (a smaller feedback_every, a larger "
            f"--feedback-group or a higher rate)")


class LiveLoop:
    """One performance run on a connected `RigBus`. `run()` returns a `RunResult`.

    ``rate_hz=None`` runs as fast as the bus allows. ``feedback_every`` (ticks
    between feedback reads) defaults to the smallest of the profile's buses.
    ``feedback_group`` servos are read each time, in turn (default: all): a read
    holds the bus, so smaller groups bound how long an input waits for the wire,
    at the cost of each servo's feedback being that many reads older.
    ``observers`` watch the run (`driver.observers.LoopObserver`: the recorder, the
    takes, the status panel, the stage), each told of the start, of each tick and of
    the stop, in the order given.
    ``clock`` is a monotonic clock in seconds and ``sleep`` its matching sleep;
    both are injectable so tests can stall the loop in simulated time.
    ``timebase(now_s)``, if given, is the run's time its observers are told (`Tick.t_s`,
    `Stop.t_s`: what the recordings stamp) at the clock's instant ``now_s``, e.g. a
    sound's position (`driver.sound`); by default the seconds since the first tick. The
    loop's own checks (the duration, the safety timeouts) keep the loop's clock.
    ``priority`` is the loop thread's scheduling for the run (`driver.realtime`:
    "auto" takes real-time priority where permitted); ``announce(text)`` is told once,
    as the loop starts (after the bumpless start has switched torque on), what it got
    (and, short of real-time, how to allow it).
    """

    def __init__(self, profile: Profile, bus, layers: Sequence[Layer], *, rate_hz: float | None = 100.0,
                 duration_s: float | None = None, feedback_every: int | None = None,
                 feedback_group: int | None = None, observers: Sequence[LoopObserver] = (),
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, priority: str = "auto",
                 announce: Callable[[str], None] | None = None,
                 timebase: Callable[[float], float] | None = None):
        if not layers:
            raise ValueError("a performance needs at least one keyframe set")
        if rate_hz is not None and not rate_hz > 0:
            raise ValueError(f"rate must be a positive number of Hz or 'max', got {rate_hz!r}")
        if priority not in realtime.MODES:
            raise ValueError(f"priority {priority!r}: choose {' or '.join(realtime.MODES)}")
        check_timing(profile, rate_hz, feedback_every, feedback_group)
        self.priority, self.announce = priority, announce
        self._priority_text = ""  # what `realtime.loop_priority` got, set by `run`
        self.profile, self.bus, self.layers = profile, bus, tuple(layers)
        self.rig = make_tick_math(profile, [la.keys for la in self.layers],
                            [la.keys_path for la in self.layers])
        self.rate_hz, self.duration_s = rate_hz, duration_s
        self.feedback_every = feedback_every or min(b.feedback_every for b in profile.buses)
        group = feedback_group or len(profile.servos)
        if group < 1:
            raise ValueError(f"feedback group must be at least 1 servo, got {feedback_group}")
        self.feedback_groups = [profile.servos[i:i + group]
                                for i in range(0, len(profile.servos), group)]
        self.observers = tuple(observers)
        self.clock, self.sleep, self.timebase = clock, sleep, timebase
        self._wait_until = partial(wait_until, clock, sleep)
        self.names = self.rig.servo_names
        self.keys = tuple(servo_key(s.bus, s.id) for s in profile.servos)
        self.limits = safety.Limits.from_profile(profile)
        self.stats = TickStats(None if rate_hz is None else 1.0 / rate_hz)
        self.interrupted = signals.Flag()
        # Servos (names) this run switched torque on for: None before it sent torque on;
        # set by `_start`, read by `_apply_policy`.
        self.torque_on: tuple[str, ...] | None = None
        # The latest of everything, for the status view and the result.
        self.cursors = np.zeros((len(self.layers), 3))
        self.command_ticks = np.zeros(len(self.names), dtype=np.int64)
        self.goal_at_read_ticks = np.full(len(self.names), np.nan)  # what the last read met
        self.feedback: dict = {}
        self.feedback_misses = 0  # feedback reads missed in a row
        # Since when they have been missed (the first one's request), by when the loop stops
        # unless a read comes whole before (that + stall_timeout_ms), and the miss to report.
        self.missed_since_s = self.feedback_due_s = math.inf
        self.missed: ServoTimeoutError | None = None
        self.read_sent_s = 0.0  # when the read in flight was sent
        self.checks = safety.RunningChecks(
            self.limits, profile.safety,
            tuple(f"bus {s.bus!r} servo {s.id} ({s.name})" for s in profile.servos))
        self.bus_s = 0.0  # time spent in bus calls since the last tick started
        self.late_servos = "the servos' replies"  # what a late bus was waiting for
        self.max_tracking_error_deg: float | None = None
        self.t_s = 0.0
        self.ticks = 0
        # What the observers are handed each tick: one record, its arrays the loop's own.
        self.tick = Tick(self.keys, self.cursors, [0] * len(self.layers), self.command_ticks,
                         self.goal_at_read_ticks, self.feedback, self.stats)

    # --- the run -----------------------------------------------------------------------

    def run(self) -> RunResult:
        """Run until a stop, apply the torque policy, tell the observers (the recordings
        get their stop line, the status its final frame); the result. A bug or a failing
        host (a full disk) ends the run the same way, then is raised."""
        cause: BaseException | None = None  # the exception that ended the run, if one did
        with signals.as_flag(self.interrupted) as stop, _gc_frozen(), \
                realtime.loop_priority(self.priority) as priority:
            self._priority_text = priority.text  # announced once torque is on (`_loop`)
            offending: tuple[str, ...] = ()  # the servos the stop is about
            try:
                self._tell_start()
                event, message = self._loop()
            except SafetyStop as exc:
                event = exc.reason  # one of EVENTS: SafetyStop checks it
                message, offending = str(exc), exc.servos
            except (BusError, InputError) as exc:
                event, message, cause = "fault", str(exc), exc
                offending = self._faulty(exc)
            except KeyboardInterrupt as exc:  # the loop is not in the main thread
                stop.signum = stop.signum or getattr(exc, "signum", signal.SIGINT)
                event, message = "interrupt", ""
            except BaseException as exc:
                event, message, cause = "fault", f"{type(exc).__name__}: {exc}", exc
            if (stop.signum is not None and isinstance(cause, InputError | OSError)
                    and not isinstance(cause, BusError)):
                # A closed terminal sends SIGHUP and fails every read and write on it at
                # once (the keyboard input, the status panel): the stop is the signal's.
                event, cause = "interrupt", None
            # A fault of the figure or the input ends the run and the result says it; a
            # bug, or the host failing (a full disk under the recording), is raised after
            # the figure is stopped all the same.
            error = None if isinstance(cause, BusError | InputError) else cause
            if event == "interrupt" and (message != QUIT_MESSAGE or stop.signum is not None):
                message = f"interrupted ({signals.describe(stop.signum)})"
            torque_out = self._apply_policy(event, offending)
            action, torque = torque_out.action, self._torque_account(torque_out)
            if torque:
                message = f"{message}; {torque}"
            if priority.dropped:
                message = f"{message}; {priority.dropped}"
            tick = self.tick
            stop_t_s = self.t_s if self.timebase is None else tick.t_s  # the last tick's
            tick.t_s, tick.ticks, tick.torque_on = stop_t_s, self.ticks, self.torque_on
            if error is not None:
                self._tell_stop(Stop(event, message, stop_t_s, None, error))
                # What the figure was left as: the command prints an OSError's notes
                # with it (a full disk under the recording), a bug's traceback shows them.
                error.add_note(f"the run stopped at {self.t_s:.1f} s: {torque_text(action)}")
                if torque:
                    error.add_note(torque)
                raise error
            result = RunResult(event, message, action, self.ticks, self.t_s,
                               self.stats.summary(), self.max_tracking_error_deg,
                               torque_out.unconfirmed, stop.signum, priority.kind, offending,
                               torque_out.read_off)
            self._tell_stop(Stop(event, message, stop_t_s, result))
        return result

    def _tell_start(self) -> None:
        handled = frozenset().union(*(o.actions for o in self.observers))
        info = RunInfo(self.profile, self.layers, self.names, self.rate_hz,
                       {name: b.table for name, b in self.bus.buses.items()}, handled, self.tick)
        for observer in self.observers:
            observer.on_start(info)

    def _tell_stop(self, stop: Stop) -> None:
        for observer in self.observers:
            observer.on_stop(stop)

    def _start(self) -> safety.SafetyState:
        """Bumpless start: goal := present before torque on, then ramp at the speed limit.

        Notes which servos torque went on for (`torque_on`; None until a torque write went
        out), so a stop applies the policy to each as it is: a start that fails part way
        leaves none of them half. A stop asked for before torque goes on skips it."""
        present = self.bus.read_positions()
        present_ticks = np.array([present[n] for n in self.names], dtype=float)
        state = safety.start(self.limits, present_ticks)
        self.bus.write_goals(dict(zip(self.names, state.command_ticks.tolist(), strict=True)))
        self.command_ticks = self.tick.command_ticks = state.command_ticks
        if self.interrupted.is_set():
            return state  # the loop stops before its first write: torque never goes on
        self.torque_on = ()
        try:
            self.bus.set_torque(None, True)
        except BusError as exc:
            failures = getattr(exc, "failures", None) or dict.fromkeys(self.names, exc)
            self.torque_on = tuple(n for n in self.names if n not in failures)
            raise
        self.torque_on = self.tick.torque_on = self.names
        return state

    def _loop(self) -> tuple[str, str]:
        """Run ticks until an orderly stop: (event, message). Faults raise.

        A feedback read is split in two (`RigBus.begin_feedback`): its request goes out
        after the write of the tick before, timed so that its replies end as the tick
        starts (at ``max``: at once, queued behind that write), and only after the tick's
        write are they decoded and checked. At ``max`` the tick takes them in first
        (`RigBus.collect_feedback`: the line is the servos' until they are done), then
        polls the input and computes, and its write goes out at once: a report that
        comes while the replies do still makes that tick's write. At a fixed rate the
        tick polls and computes while they come in, and its write takes them in and goes
        out on its slot: the schedule is the write's, so nothing lands between the last
        reply and the write. A hardware error or a silent servo found in a read stops the
        run one write later than a read that blocked would (a tick: 0.5 to 10 ms)."""
        ticker = Ticker(self.rig, self._start())
        if self.announce is not None:  # the loop runs from here: a stop now is the loop's
            self.announce(self._priority_text)
        # The tick's code was compiled before the bus opened (`connected_rig`); this first
        # call only touches its buffers before timing starts (microseconds, nothing compiles).
        ticker.touch(self.cursors)
        sources = list({id(la.source): la.source for la in self.layers}.values())
        which = [sources.index(la.source) for la in self.layers]
        ends = [getattr(s, "duration_s", None) for s in sources]
        end_s = self.duration_s
        if end_s is None and all(e is not None for e in ends):
            end_s = max(ends)  # every input is scripted: stop when the last one ends
        watchdog = safety.Watchdog(self.limits.stall_timeout_s, self.clock)
        period_s = None if self.rate_hz is None else 1.0 / self.rate_hz
        write_wire_s = max(bus.goal_write_wire_s(len(bus.ids)) for bus in self.bus.buses.values())
        read_wire_s = [self._read_wire_s(g) for g in self.feedback_groups]
        t0_s = self.clock()
        pacer = Pacer(period_s, write_wire_s, t0_s)
        due_s = np.nan if period_s is None else t0_s  # this tick's slot on the rate's grid
        tick = self.tick
        buttons = tick.buttons
        every_tick, in_slack = observer_lists(self.observers)
        timebase = self.timebase
        collect_first = period_s is None  # see above
        group = self._begin_feedback(pacer, read_wire_s)
        polled_s = None  # when the tick before polled its input
        while True:
            if self.interrupted.is_set():
                return "interrupt", "interrupted (Ctrl-C)"
            watchdog, _ = watchdog.tick(self.bus_s, self.late_servos)
            self.bus_s = 0.0
            woke_s = now_s = watchdog.last_s
            self.t_s = now_s - t0_s
            if now_s > self.feedback_due_s:
                raise self._feedback_lost(now_s)
            if end_s is not None and self.t_s > end_s:
                return "exit", f"ran its {round(end_s, 2):g} s"
            read = group is not None
            collected = read and collect_first
            if collected:  # the replies first; the input is polled once they are in
                self.bus.collect_feedback()
                now_s = self.clock()
                self.bus_s = now_s - woke_s
                self.t_s = now_s - t0_s
                pacer.idle(now_s)
            inputs = [src.poll(now_s) for src in sources]
            for src, inp in zip(sources, inputs, strict=True):
                if "estop" in inp.actions:
                    raise SafetyStop("estop", f"e-stop pressed on {src.description or src.kind}")
            actions = {a for inp in inputs for a in inp.actions}
            if "quit" in actions:
                return "interrupt", QUIT_MESSAGE
            if "end" in actions:  # a source's own end (the show's): its event, else an exit
                src = next(s for s, inp in zip(sources, inputs, strict=True)
                           if "end" in inp.actions)
                return (getattr(src, "end_event", "exit"),
                        getattr(src, "end_message", "") or f"{src.description} ended")
            for i, k in enumerate(which):
                self.cursors[i] = inputs[k].cursor
                buttons[i] = inputs[k].buttons
            # The speed clamp's time: since the last poll (each write follows its poll).
            dt_s = 0.0 if polled_s is None else now_s - polled_s
            polled_s = now_s
            state = ticker.step(self.cursors, dt_s)
            write_s = self.clock()
            self.bus.write_goals(dict(zip(self.names, state.command_ticks.tolist(),
                                          strict=True)))
            # A write that waited for a read's replies took longer than its compute.
            pacer.wrote(now_s, write_s, learn=not read or collected)
            present = None
            if read:  # decoded and checked after the write
                if not collected:
                    pacer.idle(write_s)
                got = self._finish_feedback()
                present = None if got is None else self._track(group, got)
            self.command_ticks = state.command_ticks
            done_s = self.clock()
            self.bus_s += done_s - write_s
            self.stats.add(woke_s, done_s - woke_s, read, due_s, write_s)
            self.ticks += 1
            group = self._begin_feedback(pacer, read_wire_s)
            tick.now_s, tick.ticks, tick.actions = now_s, self.ticks, actions
            tick.t_s = self.t_s if timebase is None else timebase(now_s)
            tick.command_ticks, tick.present, tick.budget_s = self.command_ticks, present, None
            for observer in every_tick:
                observer.on_tick(tick)
            start_s = pacer.next_start(self.clock())
            if period_s is not None:
                due_s = pacer.next_s
            if in_slack:
                tick.budget_s = None if period_s is None else start_s - self.clock()
                for observer in in_slack:
                    observer.on_tick(tick)
            pacer.woke(self._wait_until(start_s))

    def _begin_feedback(self, pacer: Pacer, read_wire_s: list[float]):
        """Send the next tick's feedback read, if it has one, timed by `pacer`; its group
        (ServoSpecs), or None."""
        if self.ticks % self.feedback_every:
            return None
        k = self.ticks // self.feedback_every % len(self.feedback_groups)
        if self.ticks:  # the first tick starts at once
            self._wait_until(pacer.read_start(self.clock(), read_wire_s[k]))
        sent_s = self.clock()
        # Its retries end by the stall timeout after it, or after the first read missed.
        deadline_s = min(self.feedback_due_s, sent_s + self.limits.stall_timeout_s)
        if self.clock is not time.monotonic:  # the bus keeps time.monotonic's time
            deadline_s += time.monotonic() - sent_s
        self.bus.begin_feedback([s.name for s in self.feedback_groups[k]], deadline_s)
        self.read_sent_s = sent_s
        now_s = self.clock()
        self.bus_s += now_s - sent_s
        pacer.reading(now_s, read_wire_s[k])
        return self.feedback_groups[k]

    def _read_wire_s(self, servos) -> float:
        """Wire time of one feedback read of `servos`: the slowest of their buses."""
        on = {}
        for s in servos:
            on[s.bus] = on.get(s.bus, 0) + 1
        return max(self.bus.buses[b].feedback_wire_s(n) for b, n in on.items())

    def _finish_feedback(self) -> dict | None:
        """The feedback `_begin_feedback` asked for, by servo name, or None for a read some
        servo missed (tolerated `FEEDBACK_MISSES_ALLOWED` times in a row, and for at most
        the stall timeout from the first missed read's request: the goals still go out,
        and a host busy for a moment is not a dead servo). A servo that answered, but too
        late, is named so ("servo_late"); one that did not answer at all is a "fault"."""
        try:
            got = self.bus.finish_feedback()
        except ServoTimeoutError as exc:
            self.feedback.update(getattr(exc, "by_name", {}))
            self.feedback_misses += 1
            late = getattr(exc, "late_ids", ())
            if self.feedback_misses == 1:
                self.missed_since_s = self.read_sent_s
                self.feedback_due_s = self.read_sent_s + self.limits.stall_timeout_s
            # What the stop will say: the first miss (it had the most time for retries),
            # unless a later one found whose replies come late.
            if self.feedback_misses == 1 or (late and not getattr(self.missed, "late_ids", ())):
                self.missed = exc
            if late:  # what the watchdog names if waiting for them makes a tick late
                bus = self.bus.buses[exc.bus]
                self.late_servos = ", ".join(f"bus {exc.bus!r} servo {i} ({bus.servo_name(i)})"
                                             for i in late) + ", whose replies came late"
            if self.feedback_misses > FEEDBACK_MISSES_ALLOWED:
                reported = self.missed or exc
                if getattr(reported, "late_ids", ()):
                    raise SafetyStop("servo_late", str(reported)) from exc
                raise reported from None
            now_s = self.clock()
            if now_s > self.feedback_due_s:
                raise self._feedback_lost(now_s) from exc
            return None
        except ServoFaultError as exc:
            self.feedback.update(getattr(exc, "by_name", {}))
            raise
        self.feedback_misses = 0
        self.missed_since_s = self.feedback_due_s = math.inf
        late = self.bus.late
        self.late_servos = (f"{', '.join(late)}, whose replies came late" if late
                            else "the servos' replies")
        return got

    def _feedback_lost(self, now_s: float) -> SafetyStop:
        """The stop for feedback missed for longer than the stall timeout (`feedback_due_s`
        passed): "servo_late" if a miss found a servo answering late, else "fault"."""
        exc = self.missed
        reads = f"{self.feedback_misses} read{'s' * (self.feedback_misses > 1)}"
        event = "servo_late" if getattr(exc, "late_ids", ()) else "fault"
        return SafetyStop(event, (
            f"{exc}; no whole feedback read for {(now_s - self.missed_since_s) * 1000:.0f} ms "
            f"({reads} missed), over the profile's stall_timeout_ms "
            f"{self.limits.stall_timeout_s * 1000:g}"))

    def _track(self, servos, got: dict) -> dict[str, int]:
        """Keep feedback `got` of `servos` (ServoSpecs, read after the last tick's write),
        check it (`safety.RunningChecks`: torque, limits, tracking, each a SafetyStop),
        and return present ticks by "BUS:ID"."""
        self.feedback.update(got)
        readings = [got[s.name] for s in servos]
        first = self.rig.index[servos[0].name]  # a group is consecutive in profile order
        group = slice(first, first + len(servos))
        present = np.array([fb.position_ticks for fb in readings], dtype=float)
        command = self.command_ticks[group]
        self.goal_at_read_ticks[group] = command
        reset = [fb.reset for fb in readings]
        # A reset servo's position reads 0: no tracking error to keep (it stops the run).
        error_deg = np.abs(present - command) / self.limits.ticks_per_deg[group]
        if True not in reset:
            self.max_tracking_error_deg = max(self.max_tracking_error_deg or 0.0,
                                              float(error_deg.max()))
        self.checks.check(first, present, error_deg, [fb.torque_on for fb in readings], reset,
                          self.t_s)
        return {self.keys[first + k]: int(p) for k, p in enumerate(present)}

    def _faulty(self, exc: BaseException) -> tuple[str, ...]:
        """The servos (names) a fault is about: those reporting a hardware error (a feedback
        read's `faults`; at the start, those refusing torque on); none for a vanished port,
        a silent servo or an input."""
        if not isinstance(exc, ServoFaultError):
            return ()
        failures = getattr(exc, "failures", None)
        if failures:  # `RigBus.set_torque`'s, by name
            return tuple(n for n in self.names if isinstance(failures.get(n), ServoFaultError))
        ids = getattr(exc, "faults", None) or (exc.servo_id,)
        return tuple(s.name for s in self.profile.servos if s.bus == exc.bus and s.id in ids)

    def _apply_policy(self, event: str, offending: tuple[str, ...] = ()) -> TorqueOutcome:
        """Torque at the stop. The `offending` servos (`driver.events.OFFENDING`) go off
        whatever the policy; the rest as it says. torque_off: every servo is tried; an
        absent one, or one behind a vanished port, cannot be told. hold: after a start that
        failed part way, the servos it did not get torque on to get it now (their goal is
        already where they are); before the start switched torque on, nothing is held and
        nothing sent (action "none"). Every servo torque off went to is read back
        (`RigBus.read_torque`): a write whose reply was lost may still have switched it off,
        and what counts is what the servo says it is."""
        action = self.profile.safety.action_for(event)
        off = self.names if action == "torque_off" else offending
        on: tuple[str, ...] = ()
        if action == "hold":
            if self.torque_on is None:
                action = "none"
            else:
                on = tuple(n for n in self.names if n not in self.torque_on and n not in off)
        failed: dict[str, BusError] = {}
        for names, switch_on in ((off, False), (on, True)):
            if not names:
                continue
            try:
                self.bus.set_torque(None if names == self.names else names, switch_on)
            except BusError as exc:
                failed |= getattr(exc, "failures", None) or dict.fromkeys(names, exc)
        if on and not any(n in failed for n in on):
            self.torque_on = self.names
        read = self.bus.read_torque(off) if off else {}
        return TorqueOutcome(action, tuple(offending), off, read,
                             {n: e for n, e in failed.items() if n in on})

    def _where(self, names) -> str:
        return where(self.profile, names)

    def _torque_account(self, out: TorqueOutcome) -> str:
        """What the stop did to torque, as read back: the offending servos switched off,
        servos torque off did not read back off, servos hold could not switch on."""
        parts = []
        unconfirmed = [n for n in out.off if n not in out.read_off]
        if out.offending and out.action != "torque_off":
            confirmed = not any(n in unconfirmed for n in out.offending)
            parts.append(f"{self._where(out.offending)} switched off whatever the torque "
                         "policy" + (", read back off" if confirmed else ""))
        still_on = [n for n in unconfirmed if out.read.get(n)]
        if still_on:
            parts.append(f"{self._where(still_on)} read back with torque still on")
        # Once the start sent torque on, it went to every servo (`ServoBus.set_torque`
        # tries them all), so any of them may be on.
        unread = [n for n in unconfirmed if n not in out.read]
        maybe_on = [n for n in unread if self.torque_on is not None]
        never = [n for n in unread if self.torque_on is None]
        if maybe_on:
            parts.append(f"torque off went to {self._where(maybe_on)}, but no reply to the "
                         "read-back (torque may still be on)")
        if never:
            parts.append(f"torque off went to {self._where(never)}, but no reply to the "
                         f"read-back (this run never switched {'it' if len(never) == 1 else 'them'}"
                         " on)")
        if out.hold_failed:
            parts.append(unreached(self.profile, out.hold_failed, "hold", ()))
        return "; ".join(parts)

def torque_text(action: str, others: bool = False, read_back: bool = False) -> str:
    """What a result's `action` did, as the summary says it; `others`: to the servos the
    stop was not about (those it was about went off, `RunResult.offending`); `read_back`:
    torque off was read back off on every servo (the message names any that was not)."""
    text = {"none": "torque never switched on", "torque_off": "torque off"}.get(
        action, f"torque {action}")
    if action == "torque_off" and read_back:
        return f"{text}, read back off on every servo"
    return f"{text} on the others" if others and action == "hold" else text


def result_torque_text(result: RunResult) -> str:
    """`torque_text` of a run's result."""
    return torque_text(result.action, bool(result.offending), not result.torque_off_failed)


def where(profile: Profile, names) -> str:
    """The servos `names` as bus, id and name, in profile order."""
    return ", ".join(f"bus {s.bus!r} servo {s.id} ({s.name})"
                     for s in profile.servos if s.name in names)


def unreached(profile: Profile, failed, action: str, switched_on) -> str:
    """What a torque policy `action` could not do to the servos `failed` ({servo name: the
    error}), servo by servo with bus and id, and what that leaves each in. `switched_on`:
    the servos torque on may have gone to before (for a torque off not confirmed)."""
    if action == "hold":
        refused = [n for n, e in failed.items() if isinstance(e, ServoFaultError)]
        silent = [n for n in failed if n not in refused]
        return "; ".join(
            ([f"{where(profile, refused)} refused torque on (limp)"] if refused else [])
            + ([f"torque on did not reach {where(profile, silent)} (may be limp)"]
               if silent else []))
    parts = []
    maybe_on = [n for n in failed if n in switched_on]
    never = [n for n in failed if n not in switched_on]
    if maybe_on:
        parts.append(f"torque off did not reach {where(profile, maybe_on)} (torque may still "
                     "be on)")
    if never:
        parts.append(f"torque off did not reach {where(profile, never)} (this run never switched "
                     f"{'it' if len(never) == 1 else 'them'} on)")
    return "; ".join(parts)

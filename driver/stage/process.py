"""The stage's own process, and the loop's side of it.

`StageProcess` starts the stage (`driver.stage.scene.Stage` on a viser server) in a
child process (``spawn``: a fresh interpreter, nothing of the loop's state or
threads), hands it the `Slot`, and waits until the page is up. The loop's only
contact is `LoopPublisher`, its observer: a few array copies into the slot per tick.

Messages on the pipe, parent → child: ``("keys", layer, path)`` a key set changed on
disk, ``("message", text)`` to show, ``("stop",)``. Child → parent: ``("ready", url)``,
``("stats", {"frames": n, "fps": f})`` on request (``("stats?",)``), and the page's
commands ``("command", {"op": capture | undo | delete | rename | move, ...})``, which
the owner of the session (teach) carries out through the same `TeachSession`
operations as the keyboard.

The child never outlives the parent: it is a daemon process, and it stops by
itself when its parent is gone (its parent process id changes).
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from driver.observers import LoopObserver, RunInfo, Stop, Tick
from driver.stage.slot import SERVO_FIELDS, Slot

if TYPE_CHECKING:
    from driver.profile import Profile

#: Frames a second the stage draws (each takes the slot's newest state), on a fixed
#: schedule: the issue asks for at least 30 updates a second, and a sleep after each frame
#: drifts below its rate (29.1-29.7 measured at 30), so the schedule has room above it.
STAGE_FPS = 40.0
STAGE_NICE = 19  # the lowest priority: the loop and the simulator first
READY_TIMEOUT_S = 60.0
#: How often a publisher's notes are asked for (the page redraws its text as often).
NOTE_EVERY_S = 0.25


class LoopPublisher(LoopObserver):
    """Writes the live loop's latest state into `slot` after each tick, and its stop
    (an observer of the loop, `driver.observers`). `notes`: callables giving the note the
    page shows under the run's timing (a show's cue list), asked every `NOTE_EVERY_S`."""

    def __init__(self, slot: Slot, profile: Profile, *, stage: StageProcess | None = None,
                 notes: Sequence[Callable[[], str]] = ()):
        self.slot, self.names = slot, tuple(s.name for s in profile.servos)
        self.stage = stage  # the stage's process the slot is shared with, if known
        self.notes = tuple(notes)
        self._note_due_s = -math.inf
        self._perm = None
        self._last = [None] * len(self.names)
        with slot.writing():  # a new run on the same stage (demo's playback): no old stop
            slot.set_note("")

    def on_start(self, run: RunInfo) -> None:
        self._perm = np.array([run.names.index(n) for n in self.names])

    def on_tick(self, tick: Tick) -> None:
        slot = self.slot
        stats = tick.stats
        i = (stats.count - 1) % len(stats._start)  # the tick just added
        with slot.writing():
            slot.set_tick(tick.t_s, tick.ticks, stats.count)
            # TickStats keeps no public per-tick view; its ring is what the panel reads.
            slot.set_ring(i, stats._start[i], stats._busy[i], stats._read[i])
            slot.cursors[:] = tick.cursors
            servo = slot.servo
            servo["command"][:] = tick.command_ticks[self._perm]
            servo["goal_at_read"][:] = tick.goal_at_read_ticks[self._perm]
            feedback, last = tick.feedback, self._last
            switched_on = tick.torque_on or ()
            for k, name in enumerate(self.names):
                fb = feedback.get(name)
                if fb is not None and fb is not last[k]:  # only what a read changed
                    last[k] = fb
                    servo["present"][k] = fb.position_ticks
                    servo["load"][k] = 100.0 * fb.load
                    servo["temperature"][k] = fb.temperature_c
                    servo["error"][k] = fb.hardware_error
                    # Torque as read back, as the terminal panel shows it (a servo reset
                    # by a brown-out reads off); not read: on if the run switched it on.
                    servo["torque"][k] = float(fb.torque_on if fb.torque_on is not None
                                               else name in switched_on)
                elif fb is None:
                    servo["torque"][k] = 1.0 if name in switched_on else np.nan
            if self.notes and tick.now_s >= self._note_due_s:
                self._note_due_s = tick.now_s + NOTE_EVERY_S
                slot.set_note(" · ".join(note() for note in self.notes))

    def on_stop(self, stop: Stop) -> None:
        """The run ended: its stop reason, and torque as the policy left it (off where it
        was read back off). Nothing, when it ends in an error (raised after)."""
        result = stop.result
        if result is None:
            return
        with self.slot.writing():
            for k, name in enumerate(self.names):
                if name in result.torque_off_read:
                    self.slot.servo["torque"][k] = 0.0
                elif name in result.torque_off_failed and result.action == "torque_off":
                    self.slot.servo["torque"][k] = np.nan  # sent, not confirmed
            self.slot.set_note(f"{result.event}: {result.message} (torque: {result.action})",
                               stopped=True)


def publish_positions(slot: Slot, profile: Profile, present: dict, *, command: dict | None = None,
                      torque: dict | None = None, cursor=None, t_s: float = 0.0,
                      ticks: int = 0) -> None:
    """Write a state that is not a live loop's (teach): present ticks by servo name, the
    cursor of layer 0, torque (1/0) by servo name."""
    with slot.writing():
        slot.set_tick(t_s, ticks, 0)
        if cursor is not None:
            slot.cursors[0] = cursor
        servo = slot.servo
        for k, spec in enumerate(profile.servos):
            if spec.name in present:
                servo["present"][k] = present[spec.name]
                servo["goal_at_read"][k] = (command or present)[spec.name]
                servo["command"][k] = (command or present)[spec.name]
            if torque is not None and spec.name in torque:
                servo["torque"][k] = torque[spec.name]


class StageProcess:
    """The stage for a run, in its own process. A context manager; `url` once started."""

    def __init__(self, profile: Profile, layers, *, mode: str, host: str = "127.0.0.1",
                 port: int = 0,
                 boxes=None, rate_hz: float | None = None, sim_control: str | None = None,
                 tracks=None, ring: int | None = None, light: bool = True):
        from driver.tickstats import STATS_WINDOW

        self.profile, self.mode = profile, mode
        self.layers = [(name, str(path)) for name, path in layers]
        self.slot = Slot(len(profile.servos), len(self.layers), ring or STATS_WINDOW)
        self.publisher = LoopPublisher(self.slot, profile)
        self.config = {"profile": str(profile.path), "layers": self.layers, "mode": mode,
                       "host": host, "port": port, "slot": self.slot.spec(),
                       "boxes": None if boxes is None else [tuple(map(list, b)) for b in boxes],
                       "rate_hz": rate_hz, "sim_control": sim_control, "tracks": tracks,
                       "ports": {b.name: b.port for b in profile.buses}, "light": light}
        self.url = None
        self._proc = self._conn = None
        self._pending: list = []

    def start(self) -> str:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child_main, args=(self.config, child), daemon=True,
                                 name="spatialkey-stage")
        self._proc.start()
        child.close()
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                message = self._conn.recv() if self._conn.poll(0.1) else None
            except EOFError:  # the child ended before it said ready or why
                break
            if message is not None:
                if message[0] == "ready":
                    self.url = message[1]
                    return self.url
                if message[0] == "error":
                    self.close()
                    raise OSError(f"the stage did not start: {message[1]}")
            if not self._proc.is_alive():
                break
        self.close()
        raise OSError("the stage did not start (its process ended or took over "
                      f"{READY_TIMEOUT_S:g} s); try another --view port")

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    def commands(self) -> list[dict]:
        """The page's commands since the last call (never blocks)."""
        out = [m[1] for m in self._pending if m[0] == "command"]
        self._pending = [m for m in self._pending if m[0] != "command"]
        with contextlib.suppress(EOFError, OSError):
            while self._conn is not None and self._conn.poll():
                message = self._conn.recv()
                if message[0] == "command":
                    out.append(message[1])
                else:
                    self._pending.append(message)
        return out

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def send(self, *message) -> None:
        with contextlib.suppress(OSError, BrokenPipeError):
            self._conn.send(message)

    def stats(self, timeout_s: float = 5.0) -> dict:
        """The stage's frame count and frames a second so far."""
        self.send("stats?")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for i, m in enumerate(self._pending):
                if m[0] == "stats":
                    return self._pending.pop(i)[1]
            if self._conn.poll(0.05):
                self._pending.append(self._conn.recv())
        raise TimeoutError("the stage did not answer")

    def close(self) -> None:
        if self._proc is not None:
            self.send("stop")
            self._proc.join(3.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(2.0)
            self._proc = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self.slot is not None:
            self.slot.close()
            self.slot = None


def _child_main(config: dict, conn) -> None:
    """The stage process: build the scene, then draw the slot's newest state at up to
    STAGE_FPS until told to stop or the parent is gone."""
    parent = os.getppid()
    # viser announces itself on stdout; the command prints the one `view:` line itself.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.close(devnull)
    try:
        stage, slot = _make_stage(config, conn)
    except Exception as exc:  # say why to the parent, which names it to the user
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    # A viewer yields the CPU to the loop (and to the simulator) when they both want it.
    # Not before it is up: the parent waits for it then, with no loop running, and a
    # niced start on a busy machine took over READY_TIMEOUT_S.
    with contextlib.suppress(OSError):
        os.nice(STAGE_NICE)
    conn.send(("ready", stage.url))
    period_s, due_s = 1.0 / STAGE_FPS, time.monotonic()
    seen, started, first = None, time.monotonic(), None
    try:
        while os.getppid() == parent:
            while conn.poll():
                message = conn.recv()
                if message[0] == "stop":
                    return
                if message[0] == "keys":
                    from spatialkey import KeyframeSet

                    stage.keys_changed(message[1], KeyframeSet.load(message[2]))
                elif message[0] == "message":
                    stage.message(message[1])
                elif message[0] == "stats?":
                    elapsed = time.monotonic() - (first or started)
                    conn.send(("stats", {"frames": stage.frames,
                                         "fps": (stage.frames - 1) / elapsed
                                         if first and elapsed > 0 else 0.0}))
            for layer, cursor in enumerate(stage.page_cursor):
                if cursor is not None:
                    slot.put_page_cursor(cursor, layer)
            if slot.seq() != seen or stage.animating:
                frame = slot.read(ring=stage.wants_stats(time.monotonic()))
                if frame is not None and frame.state:
                    seen = slot.seq()
                    stage.apply(frame)
                    first = first or time.monotonic()
            # The next frame's slot on the schedule; a stage held up (the CPU went to the
            # loop) skips the frames it missed rather than rushing to catch up.
            due_s = max(due_s + period_s, time.monotonic())
            time.sleep(max(0.0, due_s - time.monotonic()))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        pass
    finally:
        stage.stop()
        slot.close()


def _make_stage(config: dict, conn):
    from driver.profile import load_profile
    from driver.stage.scene import Stage
    from spatialkey import KeyframeSet

    profile = load_profile(config["profile"])
    slot = Slot(*config["slot"])
    layers = [(name, KeyframeSet.load(path) if Path(path).exists()
               else KeyframeSet(tuple(j.name for j in profile.joints)))
              for name, path in config["layers"]]
    move = None
    if config["sim_control"]:
        move = _sim_mover(profile, config["sim_control"])
    stage = Stage(profile, layers, host=config["host"], port=config["port"],
                  mode=config["mode"], boxes=config["boxes"],
                  on_command=lambda command: conn.send(("command", command)),
                  move_servo=move, tracks=config["tracks"], light=config.get("light", True))
    stage.target_rate_hz = config["rate_hz"]
    return stage, slot


def _sim_mover(profile: Profile, socket_path: str):
    """Move a simulated servo by hand through the simulator's control channel."""
    from driver.simcontrol import SimControl

    control = SimControl(socket_path)

    def move(servo: str, angle_deg: float) -> None:
        spec = profile.servo(servo)
        control.move(spec.id, round(spec.angle_to_ticks(angle_deg)), bus=spec.bus)

    return move


__all__ = ["SERVO_FIELDS", "LoopPublisher", "StageProcess", "publish_positions"]

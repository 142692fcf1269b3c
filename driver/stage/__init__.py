"""The stage: a live 3D view of the figure, its keys and the cursor, in the browser.

A viewer only: it reads the loop's latest state from a shared-memory slot
(`driver.stage.slot`) in its own process (`driver.stage.process`) and never slows
or blocks the loop; what the page changes in teach goes through the same
`TeachSession` operations as the keyboard. The scene is `driver.stage.scene`, the
figure's skeleton `driver.stage.geometry`.

The commands' side, kept here so each command adds one argument and one call:
`add_view_arguments(parser)`, then `watch(args, profile, layers, rate_hz)`: the
loop's observers (perform, play, demo), or `teach_view(session, source, args)` (teach).
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import os
import socket
import sys
import time
import warnings
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from driver.profile import Profile

DEFAULT_PORT = 8080
#: How often teach reads the servos for the stage (a sync read each time).
TEACH_READ_EVERY_S = 0.05
#: Reads for the view in a row that may time out before teach stops (a servo gone).
TEACH_READS_MISSED = 20


def view_port(text: str) -> int:
    """The argparse type of ``--view PORT``: 1 to 65535, or 0 for any free port. Checked
    as the command line is read, before a bus, simulator or stage starts."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(
            f"{text!r} is no TCP port; give 1 to 65535 (or 0: any free port)")
    return port


def add_view_arguments(parser) -> None:
    parser.add_argument("--view", nargs="?", const=DEFAULT_PORT, type=view_port, metavar="PORT",
                        help="show the stage, a live 3D view in the browser, at "
                             f"http://127.0.0.1:PORT (default {DEFAULT_PORT}; write --view=PORT)")
    parser.add_argument("--view-host", default="127.0.0.1", metavar="HOST",
                        help="where the stage listens (0.0.0.0: the LAN too; default 127.0.0.1)")


def shown_url(url: str, host: str) -> str:
    """The URL to print: a LAN-wide server is named by this machine's name."""
    if host in ("0.0.0.0", ""):
        return url.replace("127.0.0.1", socket.gethostname(), 1)
    return url


def make_stage(profile: Profile, layers, *, mode: str, host: str = "127.0.0.1", port: int = 0,
               rate_hz=None, tracks=None, sim_control=None):
    """The stage (not started) for `layers` [(name, keys_path)] as the commands open it:
    each layer's cursor box the one its run uses. The bench opens it this way too."""
    import numpy as np

    from driver.session import cursor_box
    from driver.stage.process import StageProcess
    from spatialkey import KeyframeSet

    boxes = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the command itself warns about the box once
        for _name, path in layers:
            try:
                sets = [KeyframeSet.load(path)]
            except (OSError, ValueError):
                sets = []
            box = cursor_box(profile, sets)
            boxes.append(box if box is not None else (-np.ones(3), np.ones(3)))
    return StageProcess(profile, layers, mode=mode, host=host, port=port, boxes=boxes,
                        rate_hz=rate_hz, tracks=tracks, sim_control=sim_control)


def open_stage(profile: Profile, layers, args, *, mode: str, rate_hz=None, tracks=None,
               sim_control=None):
    """Start the stage for `layers` [(name, keys_path)] and print its ``view:`` line."""
    stage = make_stage(profile, layers, mode=mode, host=args.view_host, port=args.view,
                       rate_hz=rate_hz, tracks=tracks, sim_control=sim_control)
    stage.start()
    atexit.register(stage.close)
    print(f"view: {shown_url(stage.url, args.view_host)}{moved_note(args.view, stage.url)}",
          flush=True)
    return stage


def moved_note(asked_port: int, url: str) -> str:
    """What the ``view:`` line adds when the stage is not on the port asked for (another
    stage or server has it, and the stage took the next free one); "" when it is."""
    from urllib.parse import urlsplit

    port = urlsplit(url).port
    if not asked_port or port == asked_port:
        return ""
    return f" (port {asked_port} is in use, so the stage took {port})"


def watch(args, profile: Profile, layers, rate_hz, *, tracks=None, notes=()) -> list:
    """The stage as an observer of the run of `layers` (`driver.live.Layer`s), when the
    command has ``--view`` (else none): ``[LoopPublisher]``, its `stage` the page's
    process, showing `notes` (callables, as the panel's). Opened once per command: a
    second loop of the same command (demo's playback) reuses it."""
    if getattr(args, "view", None) is None:
        return []
    from driver.stage.process import LoopPublisher

    stage = getattr(args, "_stage", None)
    if stage is None:
        stage = open_stage(profile, [(la.name, la.keys_path) for la in layers], args,
                           mode=args.command, rate_hz=rate_hz,
                           tracks=tracks() if callable(tracks) else tracks)
        args._stage = stage
    return [LoopPublisher(stage.slot, profile, stage=stage, notes=notes)]


def stay_up(stage, what: str, out=None, stdin=None) -> str:
    """Keep `stage` up after its run ended, until the user quits: q on a terminal, a
    line ``q`` or the end of standard input off one (so a script's run still ends), a
    stop signal (Ctrl-C, SIGTERM, SIGHUP), or the stage's process ending. Says so on the
    terminal and on the page; returns what ended it."""
    import select

    from driver import signals
    from driver.input import QuitKey

    out = out or sys.stdout
    stdin = sys.stdin if stdin is None else stdin
    url = shown_url(stage.url, stage.config["host"])
    stage.send("message", f"{what}: the stage stays up; quit in the terminal (q or Ctrl-C)")
    signals.printed(f"{what}: the stage stays up at {url}; q or Ctrl-C quits", file=out)
    try:
        fd = stdin.fileno()
    except (AttributeError, ValueError, OSError):  # no standard input at all
        return "end of input"
    try:
        with QuitKey(fd) as keys:  # q on a terminal; else lines, below
            while stage.alive:
                if keys.active:
                    if keys.pressed():
                        return "q"
                    time.sleep(0.1)
                    continue
                # The descriptor itself, not the file's buffered lines: select would not
                # see lines a buffered read had already taken in.
                try:
                    ready = select.select([fd], [], [], 0.2)[0]
                    chunk = os.read(fd, 4096) if ready else None
                except OSError:
                    return "end of input"
                if chunk == b"":
                    return "end of input"
                if chunk and "q" in (t.strip() for t in chunk.decode(errors="replace")
                                     .splitlines()):
                    return "q"
        return "the stage ended"
    except KeyboardInterrupt:
        return "interrupt"


class _TeachStage:
    """The teach input, seen by the stage: each poll also reads the servos now and then
    for the figure, and carries out the page's commands through the session."""

    def __init__(self, source, session, stage, out):
        self.source, self.session, self.stage, self.out = source, session, stage, out
        self._read_s = -1.0
        limp = set()
        for name in session.limp:
            if any(j.name == name for j in session.profile.joints):
                limp.update(session.profile.joint(name).servos)
            else:
                limp.add(name)
        self.torque = {s.name: 0.0 if s.name in limp else 1.0 for s in session.profile.servos}
        self._t0 = time.monotonic()
        self._reads = self._missed = 0

    def __getattr__(self, name):
        return getattr(self.source, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.source.close()

    def poll(self, now_s: float):
        from driver.errors import ServoTimeoutError
        from driver.stage.process import publish_positions

        state = self.source.poll(now_s)
        for command in self.stage.commands():
            message = self.do(command, state.cursor)
            print(message, file=self.out, flush=True)
            self.stage.send("message", message)
        if now_s - self._read_s >= TEACH_READ_EVERY_S:
            self._read_s = now_s
            try:
                present = self.session.watched_positions(now_s, TEACH_READ_EVERY_S)
            except ServoTimeoutError:
                # A read for the view that a busy host let time out: the next one will do.
                # Teach's own reads (a capture) still fail as they always did.
                self._missed += 1
                if self._missed > TEACH_READS_MISSED:
                    raise
                return state
            self._missed = 0
            self._reads += 1
            publish_positions(self.stage.slot, self.session.profile, present,
                              torque=self.torque, cursor=state.cursor,
                              t_s=time.monotonic() - self._t0, ticks=self._reads)
        return state

    def do(self, command: dict, cursor) -> str:
        """One page command, as the keyboard's: the message teach prints."""
        import numpy as np

        from driver.teach import CaptureRefused
        from spatialkey import KeyframeError

        session, before = self.session, self.session.keys
        op = command.get("op")
        if op == "capture":
            message = session.command("a", cursor)
        elif op == "undo":
            message = session.command("u", cursor)
        elif op == "delete":
            message = session.command("d", cursor)
        elif op == "rename":
            message = session.command(f"n {command['old']} {command['new']}", cursor)
        elif op == "move":
            try:
                session.move(command["name"], np.asarray(command["cursor"], dtype=float))
                message = f"moved {command['name']}"
            except (KeyframeError, CaptureRefused) as exc:
                message = f"not done: {exc}"
        else:
            message = f"unknown page command {op!r}"
        if session.keys is not before:
            self.stage.send("keys", 0, str(session.path))
        return message


def teach_view(session, source, args, *, sim_control=None, out=None):
    """`source` seen by the stage, when teach has ``--view`` (else `source` itself)."""
    if getattr(args, "view", None) is None:
        return source
    stage = open_stage(session.profile, [(session.path.stem, str(session.path))], args,
                       mode="teach", sim_control=sim_control)
    return _TeachStage(source, session, stage, out or sys.stdout)


@contextlib.contextmanager
def control_socket(args):
    """A path for the simulator's control channel when teach on the stage should move
    simulated servos by hand (``--view`` with ``--sim``), else None."""
    if getattr(args, "view", None) is None or not getattr(args, "sim", False):
        yield None
        return
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory(prefix="spatialkey-stage-") as folder:
        yield str(Path(folder) / "sim.sock")

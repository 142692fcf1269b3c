"""``--osc-out HOST:PORT``: the figure sent back over OSC (UDP): `OscOut`, an observer of
the live loop (`driver.observers`) that runs in the loop's slack (perform, play), and
`TeachFeedback`, teach's input with the servos read and sent at each frame.

What it sends, at most `MAX_RATE_HZ` frames a second (``--osc-out-rate`` lower), one
message a datagram:

- ``/spatialkey/joint/<servo> f``: each servo's goal angle in degrees, as written this
  tick (inside its limits: the safety clamp's output); in teach, its present angle as
  read (a limp servo posed by hand may be past them); ``<servo>`` is the profile's
  servo name, any character OSC keeps out of an address (space ``# * , / ? [ ] { }``)
  sent as ``_``;
- ``/spatialkey/cursor fff`` (the first layer), ``/spatialkey/<layer>/cursor fff`` (the
  others): each layer's cursor, in cursor units;
- ``/spatialkey/state s``: ``running`` at the start, then ``stopped`` (an exit, Ctrl-C,
  q), ``estop`` or ``fault`` (any other stop) at the stop, after a last frame;
- ``/spatialkey/take i``: with ``--takes``, the take's number when one starts, 0 when
  it stops (at the tick it does, not at the frame rate);
- ``/spatialkey/cue is``: in a show, the cue's number and name from its GO, ``0 ""`` when
  it ends (at the tick it does).

It never waits: the socket is non-blocking, a frame not due returns at once, and a
frame due in a tick with less slack than `MIN_BUDGET_S` waits for the next tick. A
datagram the system does not take (a full buffer, no route, a refusal) is counted and
dropped; the first failure of each kind is reported once, the stop says how many, and
the run goes on.
"""

from __future__ import annotations

import argparse
import errno
import math
import socket
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from driver.observers import LoopObserver, RunInfo, Stop, Tick

if TYPE_CHECKING:
    from driver.profile import Profile
    from driver.recorders import Takes

PREFIX = "/spatialkey"
MAX_RATE_HZ = 50.0
#: A due frame is sent in a tick's slack only if this much is left (its sends take tens
#: of microseconds); at --rate max there is no slack, and it is sent each time it is due.
MIN_BUDGET_S = 0.0005
#: The stop events that are a plain stop, not a fault or an e-stop.
STOPPED = frozenset({"exit", "interrupt"})
_NOT_IN_ADDRESS = str.maketrans({c: "_" for c in " #*,/?[]{}"})


@dataclass(frozen=True)
class OscTarget:
    """Where the figure is sent: as given, and as resolved (once, before the run)."""

    text: str  # HOST:PORT as shown
    family: int
    sockaddr: tuple


def osc_target(text: str) -> OscTarget:
    """The argparse type of ``--osc-out``: ``PORT`` (127.0.0.1), ``HOST:PORT`` or
    ``[V6HOST]:PORT``; a host name is resolved here, before anything opens."""
    from driver.input.sources.osc import split_address

    host, port_text = split_address(text)
    if not (port_text.isdigit() and 0 < int(port_text) < 65536):
        raise argparse.ArgumentTypeError(
            f"{text!r}: give the UDP port to send to (9001), or HOST:PORT (192.168.1.30:9001)")
    try:
        family, _, _, _, sockaddr = socket.getaddrinfo(host, int(port_text),
                                                       type=socket.SOCK_DGRAM)[0]
    except (OSError, UnicodeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        raise argparse.ArgumentTypeError(
            f"{text!r}: cannot resolve {host!r} ({why}); give an IP address "
            "(127.0.0.1, 192.168.1.30)") from None
    shown = f"[{host}]" if ":" in host else host
    return OscTarget(f"{shown}:{port_text}", family, sockaddr)


def osc_rate(text: str) -> float:
    """The argparse type of ``--osc-out-rate``: above 0, at most MAX_RATE_HZ."""
    try:
        rate = float(text)
    except ValueError:
        rate = 0.0
    if not 0 < rate <= MAX_RATE_HZ:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give frames a second above 0, at most {MAX_RATE_HZ:g}")
    return rate


def add_arguments(parser) -> None:
    parser.add_argument("--osc-out", type=osc_target, metavar="HOST:PORT",
                        help="send the figure back over OSC (UDP): each servo's angle, the "
                             "cursors, the run's state and takes (a bare PORT: 127.0.0.1)")
    parser.add_argument("--osc-out-rate", type=osc_rate, default=MAX_RATE_HZ, metavar="HZ",
                        help=f"frames a second --osc-out sends, at most {MAX_RATE_HZ:g} "
                             f"(default {MAX_RATE_HZ:g})")


def watch(args, takes: Takes | None = None,
          cue: Callable[[], tuple[int, str]] | None = None) -> list:
    """``[OscOut]`` when the command has ``--osc-out`` (else none)."""
    if getattr(args, "osc_out", None) is None:
        return []
    return [OscOut(args.osc_out, args.osc_out_rate, takes=takes, cue=cue)]


def _say(text: str) -> None:
    from driver import signals

    signals.printed(text, file=sys.stderr)


def message(address: str, *args) -> bytes:
    """One OSC message (python-osc's encoding)."""
    from pythonosc.osc_message_builder import OscMessageBuilder

    builder = OscMessageBuilder(address)
    for arg in args:
        builder.add_arg(arg)
    return builder.build().dgram


def _prefix(address: str, tags: str) -> bytes:
    """A message's address and type tags: its arguments follow."""
    from pythonosc.parsing import osc_types

    return osc_types.write_string(address) + osc_types.write_string(tags)


class OscOut(LoopObserver):
    """Sends the run's figure to `target` at up to `rate_hz` frames a second (see the
    module's docstring); `takes`, the run's takes, if it has them; `cue`, a show's current
    cue as (number, name), (0, "") between cues."""

    every_tick = False

    def __init__(self, target: OscTarget, rate_hz: float = MAX_RATE_HZ, *,
                 takes: Takes | None = None, cue: Callable[[], tuple[int, str]] | None = None,
                 say: Callable[[str], None] = _say):
        self.target, self.takes, self.cue, self.say = target, takes, cue, say
        self._cue = (0, "")  # the cue as last sent
        self.period_s = 1.0 / min(rate_hz, MAX_RATE_HZ)
        self.where = f"osc-out udp {target.text}"
        self.stats = {"frames": 0, "sent": 0, "dropped": 0}
        self.reported: set[str] = set()  # the kinds of failure said so far
        self._sock = socket.socket(target.family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        if target.family == socket.AF_INET:  # a LAN's broadcast address is a target too
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self._run: RunInfo | None = None
        self._due_s = -math.inf  # when the next frame is due (now: the first)
        self._take = 0  # the take being recorded, as last sent (0: none)
        self._begun = False

    def on_start(self, run: RunInfo) -> None:
        self._run = run
        self.begin(run.profile, run.names, [layer.name for layer in run.layers])

    def begin(self, profile: Profile, names, layers) -> None:
        """The figure's servos (`names`, the order of the ticks `frame` is given) and layers;
        ``running`` goes out."""
        import numpy as np

        servos = [profile.servo(n) for n in names]
        # degrees = (ticks - zero) · per_tick, `ServoSpec.ticks_to_angle` for all at once
        self._zero = np.array([s.zero_ticks for s in servos], dtype=float)
        self._per_tick = np.array([1.0 / (s.direction * s.ticks_per_deg) for s in servos])
        self._joints = [_prefix(f"{PREFIX}/joint/{n.translate(_NOT_IN_ADDRESS)}", ",f")
                        for n in names]
        self._cursors = [_prefix(f"{PREFIX}/cursor" if i == 0 else
                                 f"{PREFIX}/{name.translate(_NOT_IN_ADDRESS)}/cursor",
                                 ",fff") for i, name in enumerate(layers)]
        self._begun = True
        self._send(message(f"{PREFIX}/state", "running"))

    def on_tick(self, tick: Tick) -> None:
        takes = self.takes
        if takes is not None:
            take = takes.count if takes.take is not None else 0
            if take != self._take:
                self._take = take
                self._send(message(f"{PREFIX}/take", take))
        if self.cue is not None:
            cue = self.cue()
            if cue != self._cue:
                self._cue = cue
                self._send(message(f"{PREFIX}/cue", *cue))
        if tick.now_s < self._due_s or (tick.budget_s is not None
                                        and tick.budget_s < MIN_BUDGET_S):
            return
        # On schedule from the first frame, never two closer than half a period.
        due_s, period_s = self._due_s, self.period_s
        self._due_s = (tick.now_s + period_s if due_s == -math.inf
                       else max(due_s + period_s, tick.now_s + period_s / 2))
        self._frame(tick)

    def on_stop(self, stop: Stop) -> None:
        """Where the figure was left (a last frame, if a tick ran), the take's end, the
        state; then the socket is closed."""
        run = self._run
        if run is not None and run.tick.ticks:
            self.frame(run.tick.command_ticks, run.tick.cursors)
        self.end(stop.event if stop.error is None else "fault")

    def end(self, event: str) -> None:
        """The take's end, if one is being recorded, and the state `event` (one of
        `driver.events.EVENTS`) makes; then the socket is closed (idempotent)."""
        if self._sock.fileno() < 0:
            return
        if self._take:
            self._take = 0
            self._send(message(f"{PREFIX}/take", 0))
        if self._begun:  # it said running: it says how it ended
            state = ("stopped" if event in STOPPED else "estop" if event == "estop"
                     else "fault")
            self._send(message(f"{PREFIX}/state", state))
        self._sock.close()
        if self.stats["dropped"]:
            self.say(f"{self.where}: {self.stats['dropped']} of "
                     f"{self.stats['sent'] + self.stats['dropped']} datagram(s) not sent")

    def _frame(self, tick: Tick) -> None:
        self.frame(tick.command_ticks, tick.cursors)

    def frame(self, ticks, cursors) -> None:
        """One frame: each servo's angle at `ticks` (in `begin`'s order), each layer's
        cursor (`cursors`, (layers, 3))."""
        self.stats["frames"] += 1
        deg = ((ticks - self._zero) * self._per_tick).astype(">f4").tobytes()
        send = self._send
        for k, prefix in enumerate(self._joints):
            send(prefix + deg[4 * k:4 * k + 4])
        flat = cursors.astype(">f4").tobytes()
        for i, prefix in enumerate(self._cursors):
            send(prefix + flat[12 * i:12 * i + 12])

    def _send(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self.target.sockaddr)
        except OSError as exc:  # never the show's end: counted, the first of a kind said
            self.stats["dropped"] += 1
            kind = errno.errorcode.get(exc.errno or 0, type(exc).__name__)
            if kind not in self.reported:
                self.reported.add(kind)
                self.say(f"{self.where}: a datagram not sent ({exc.strerror or exc}); "
                         "more are counted, not shown")
        else:
            self.stats["sent"] += 1


class TeachFeedback:
    """Teach's input with the figure sent back (``teach --osc-out``): each poll, when a
    frame is due, the servos' present angles (a read; one a busy host lets time out is
    skipped) and the cursor go to `out`. `finish(event)` sends the state at the end."""

    def __init__(self, source, session, out: OscOut):
        self.source, self.session, self.out = source, session, out
        self.names = tuple(s.name for s in session.profile.servos)
        out.begin(session.profile, self.names, [session.path.stem])
        self._due_s = -math.inf

    def __getattr__(self, name):
        return getattr(self.source, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def poll(self, now_s: float):
        import numpy as np

        from driver.errors import ServoTimeoutError

        state = self.source.poll(now_s)
        if now_s >= self._due_s:
            self._due_s = max(self._due_s + self.out.period_s, now_s + self.out.period_s / 2)
            try:
                present = self.session.watched_positions(now_s, self.out.period_s)
            except ServoTimeoutError:  # teach's own reads (a capture) still say so
                return state
            self.out.frame(np.array([present[n] for n in self.names], dtype=float),
                           np.asarray(state.cursor, dtype=float).reshape(1, 3))
        return state

    def finish(self, event: str) -> None:
        self.out.end(event)

    def close(self) -> None:
        self.source.close()


def teach_feedback(args, session, source):
    """`source` with the figure sent back, when teach has ``--osc-out`` (else itself)."""
    if getattr(args, "osc_out", None) is None:
        return source
    return TeachFeedback(source, session, OscOut(args.osc_out, args.osc_out_rate))

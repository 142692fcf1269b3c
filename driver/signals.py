"""Stop signals: Ctrl-C (SIGINT), SIGTERM and SIGHUP end a command the same way.

SIGTERM is what a show-control system, ``kill`` or ``systemctl stop`` sends;
SIGHUP what a terminal sends when its window closes. Left to Python's
defaults both kill the process on the spot, torque on, recording without its
stop line; SIGINT alone would raise KeyboardInterrupt. Here all three take
the path Ctrl-C takes, in one of four ways, chosen by the code it lands in:

- raised (`stop_signals`, the whole command; `spatialkey` runs in it from its first
  line, the imports of its commands included): the first stop signal raises `Interrupted`, a
  KeyboardInterrupt that names the signal, so each ``except
  KeyboardInterrupt`` and ``finally`` that ends a command after Ctrl-C ends
  it after SIGTERM and SIGHUP too. It breaks out of blocking waits (a
  simulator starting, a line on stdin, the serve loop).
- flagged (`as_flag`, the live loop): the signal sets a `threading.Event`
  that the loop checks between ticks, so a stop never cuts a bus transaction
  in half and the torque policy goes out on a clean bus.
- held (`holding`, an ending or any sequence that must not be cut short: the
  torque policy, EEPROM writes, a summary): the signal is kept and acts when
  the region ends.
- at once (`at_once`, a command with no figure to leave in a state: `bench`, which
  runs the live loop and children only to measure them): the signal raises
  `Stopped` wherever it lands, flag and held regions inside included, and it is
  not a KeyboardInterrupt, so nothing on the way out turns it into an orderly ending.

Once one stop signal has raised or set a flag, the command is ending: later
stop signals are counted and absorbed, so a second Ctrl-C cannot cut the
torque policy or the recording's stop line short, and (`stop_signals(exiting=True)`,
as `spatialkey` runs every command) they stay absorbed through the process's exit.
A signal that cuts into a stop handler still running, or into a flag being set, is
only counted: under a storm of signals handlers never nest deeper, and a later signal
never takes the stop from the first.
(SIGKILL still ends the process at once, as it must.) The exit status follows the shell: 128 + the
signal's number (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP), `exit_status`.

A closed terminal also makes every write to it fail (EIO): `printed` writes
where there is somewhere to write, and after the terminal is gone points
stdout and stderr at the null device, so the ending and the interpreter's
exit flush carry on.

Written on the standard library's `signal` module: what is wanted (one
KeyboardInterrupt path for three signals, a flag mode and a held mode that
nest) is a few lines over it, and a library for process supervision would
bring an event loop the live loop does not run.
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import subprocess
import sys
import termios
import threading
import types
from collections.abc import Iterator
from dataclasses import dataclass, field

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM",
          signal.SIGHUP: "SIGHUP: the terminal closed"}


def describe(signum: int | None) -> str:
    """How a stop is named in messages: "Ctrl-C", "SIGTERM", "SIGHUP: the terminal closed"."""
    if signum is None:
        return "stop requested"
    return _NAMES.get(signum) or signal.Signals(signum).name


def exit_status(stop: int | BaseException | None) -> int:
    """The shell's exit status for a stop by signal `stop` (a number, or an exception
    with `signum`): 128 + its number; 130 (Ctrl-C's) when no signal is known."""
    signum = getattr(stop, "signum", stop)
    return 128 + (signum if isinstance(signum, int) else signal.SIGINT)


class Interrupted(KeyboardInterrupt):
    """A stop signal, raised where Ctrl-C raises KeyboardInterrupt. `signum` says which."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(describe(signum))


class Stopped(BaseException):
    """A stop signal inside `at_once`: it goes all the way out of the region (code that
    ends a run on KeyboardInterrupt, the live loop, lets it through). `signum` says which."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(describe(signum))


@dataclass
class Stop:
    """What a region saw: `signum`, the first stop signal that reached it (None: none)."""

    kind: str  # "raise" | "flag" | "hold" | "at_once"
    flag: threading.Event | None = None
    signum: int | None = None
    absorbed: list[int] = field(default_factory=list)  # signals after the first


class _State:
    def __init__(self):
        self.frames: list[Stop] = []
        self.saved: dict[int, object] = {}
        self.ending = False  # a stop signal has raised or set a flag: absorb the rest
        self.first: int | None = None


_state = _State()


def received() -> int | None:
    """The first stop signal since the outermost region began (None: none). Off the main
    thread, None: signals reach the main thread only, so a command run on another thread
    (as the tests run one) has had none of its own, whatever an earlier command on the main
    thread was stopped by."""
    return _state.first if _main_thread() else None


def ending() -> bool:
    """True inside a region once a stop signal has ended it (raised, set a flag): what
    runs now is the command's ending."""
    return bool(_state.frames) and _state.ending


def check() -> None:
    """Raise the stop again if one was raised here and swallowed on its way out: a stop
    raised inside a C extension's import comes out as an ImportError, which an import's
    own fallback may catch, and the command would run on as if no signal had come. For a
    loop that runs until a stop signal (`sim serve`); a flag region entered after such a
    stop finds its flag set at once (`as_flag`)."""
    st = _state
    if st.frames and st.ending and st.first is not None and st.frames[-1].kind == "raise":
        raise Interrupted(st.first)


def _on_signal(signum, frame) -> None:
    st = _state
    if _within_ours(frame):
        # It cut into a handler of ours still running, or a flag being set: that one acts
        # and this one is only counted. Acting here would take the stop from the one it cut
        # into (at its first line: a later signal taken for the first), or set the flag
        # inside the set that holds its lock (waiting on it for good, each later signal one
        # handler deeper, until a RecursionError cut through the torque policy).
        if st.frames:
            st.frames[-1].absorbed.append(signum)
        return
    if not st.frames:  # a handler left behind by a region that did not unwind: be Ctrl-C
        raise Interrupted(signum)
    if st.first is None:
        st.first = signum
    top = st.frames[-1]
    if st.ending:
        top.absorbed.append(signum)
        if top.kind == "flag" and top.flag is not None and not top.flag.is_set():
            _set_flag(top.flag)  # a loop that has not seen the stop yet still stops
        return
    for frame in st.frames:
        if frame.kind == "at_once":  # whatever region is innermost
            st.ending, frame.signum = True, signum
            raise Stopped(signum)
    if top.signum is None:
        top.signum = signum
    else:
        top.absorbed.append(signum)
    if top.kind == "flag":
        st.ending = True
        _set_flag(top.flag)
    elif top.kind == "raise":
        st.ending = True
        raise Interrupted(signum)
    # "hold": acts when the region ends (`_deliver`)


def reap_killed(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """Wait for a child just sent SIGKILL, `timeout_s` at most: a stop signal raised inside
    an earlier `poll` of it can leave its wait lock taken, and a wait without a timeout
    would then never return. Killed, it is gone either way."""
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout_s)


class Flag(threading.Event):
    """The event a flag region (`as_flag`) sets on a stop signal. A `threading.Event`
    whose lock is re-entrant: the handler runs in the main thread, and when the signal
    lands inside the main thread's own ``wait`` on this event, between taking its lock
    and releasing it to sleep, a plain Event's ``set`` waited for that lock for good
    (`sim serve` hung at SIGTERM). Here the handler takes it again, sets the flag, and
    the wait it cut into returns at its timeout (loops wait with one) or at once."""

    def __init__(self) -> None:
        super().__init__()
        self._cond = threading.Condition(threading.RLock())


def _set_flag(flag: Flag) -> None:
    """Set a region's flag (`threading.Event.set`, which holds the Event's lock meanwhile):
    a stop signal landing in here is only counted (`_within_ours`)."""
    flag.set()


def _within_ours(frame: types.FrameType | None) -> bool:
    """True if `frame`, the code a signal cut into, runs within a stop handler or a flag
    being set (`_OURS`)."""
    while frame is not None:
        if frame.f_code in _OURS:
            return True
        frame = frame.f_back
    return False


_OURS = frozenset({_on_signal.__code__, _set_flag.__code__})


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def _region(frame: Stop, exiting: bool = False) -> Iterator[Stop]:
    if not _main_thread():  # signals reach the main thread only: nothing to catch here
        yield frame
        return
    st = _state
    outermost = not st.frames
    if outermost:
        st.ending, st.first = False, None
        st.saved = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    st.frames.append(frame)  # first, so a signal as the handlers go in is the region's
    if frame.kind == "flag" and st.ending and st.first is not None:
        # The command is already ending (a stop raised before, perhaps swallowed: `check`):
        # a loop run now stops at its first look at the flag.
        frame.signum = st.first
        _set_flag(frame.flag)
    try:
        if outermost:
            _quiet_unraisable()
            for s in STOP_SIGNALS:
                signal.signal(s, _on_signal)
        yield frame
    except (Interrupted, Stopped):
        st.ending = True  # a stop raised by hand (one noted before the region) ends it too
        raise
    finally:
        try:
            late = _restore(exiting) if outermost else None
        finally:
            st.frames.pop()
        if late is not None and sys.exc_info()[1] is None:  # else that one says what ended it
            raise late


def _restore(exiting: bool) -> BaseException | None:
    """Put the handlers from before the outermost region back, with the region still on the
    stack: a signal that lands meanwhile is the region's (absorbed once it is ending), never
    one for a handler of ours with no region left to act on it. Returns the stop such a
    signal raised (the region had not been ending yet), to be raised once they are set.

    `exiting`, and a stop signal ended the command: the process only has its exit left, so
    later stop signals stay absorbed to the end (SIG_IGN: the default handlers would kill it
    there, -2 or -15 instead of 128 + the first signal)."""
    st = _state
    late = mask = None
    # Held off meanwhile (in this thread): one that arrived between `signal.signal` running
    # what is pending and changing the handler would be left pending for a handler no longer
    # ours, which Python reports on stderr ("Signal 2 ignored due to race condition"). Held,
    # SIG_IGN discards it; a handler put back gets it as the mask lifts.
    while True:
        try:
            if mask is None:
                mask = signal.pthread_sigmask(signal.SIG_BLOCK, ())  # only reads it
            signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
            keep_absorbing = exiting and st.ending
            if keep_absorbing:
                _quiet_unraisable()
            for s, previous in st.saved.items():
                signal.signal(s, signal.SIG_IGN if keep_absorbing else previous)
            break
        except (Interrupted, Stopped) as exc:  # the command is ending now: set them again
            late = exc
    st.saved = {}
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    return late


_RACED = frozenset(f"Signal {int(s)} ignored due to race condition" for s in STOP_SIGNALS)


def _quiet_unraisable() -> None:
    """Say nothing of two things Python reports as unraisable, each with a traceback on
    stderr:

    - a signal that reached its C handler in any thread just as the handler became SIG_IGN,
      an OSError ("Signal 2 ignored due to race condition"): ignoring it is what was asked;
    - a stop this module's handler raised where Python cannot let an exception out (a
      callback of the import system's module locks, as `sim serve` imports, or a ``__del__``).
      The stop is noted (`received`) and acts where the command looks next (`check`, a flag
      region entered from then on), so it is not lost for being quiet."""
    hook = sys.unraisablehook
    if getattr(hook, "_quiet_unraisable", False):
        return

    def unraisable(info):
        exc = info.exc_value
        if isinstance(exc, OSError) and str(exc) in _RACED:
            return
        if isinstance(exc, Interrupted | Stopped) and _state.first is not None:
            return
        hook(info)

    unraisable._quiet_unraisable = True
    sys.unraisablehook = unraisable


def _deliver(signum: int, unwinding: bool) -> None:
    """A held signal, handed to the region around the one that held it."""
    st = _state
    if not st.frames:
        return
    outer = st.frames[-1]
    if st.ending:
        return
    if outer.signum is None:
        outer.signum = signum
    if outer.kind == "flag":
        st.ending = True
        _set_flag(outer.flag)
    elif outer.kind == "raise" and not unwinding:
        # Not while another exception is on its way out: it says what went wrong first,
        # and the exit status still shows the signal arrived (`received`).
        st.ending = True
        raise Interrupted(signum)


@contextlib.contextmanager
def stop_signals(exiting: bool = False) -> Iterator[Stop]:
    """Within: the first of SIGINT, SIGTERM, SIGHUP raises `Interrupted`; later ones are
    absorbed (the command is already ending). Main thread only; elsewhere a no-op.
    `exiting` (the process ends with the region, as `spatialkey` does): once a stop
    signal ended it, later ones are still ignored after it, through the interpreter's exit,
    so the exit status stays 128 + the first."""
    with _region(Stop("raise"), exiting) as frame:
        yield frame


@contextlib.contextmanager
def as_flag(flag: Flag) -> Iterator[Stop]:
    """Within: a stop signal sets `flag` instead of raising. The `Stop` yielded says which
    signal did (`signum`). Installs the handlers itself when no region is active."""
    if not isinstance(flag, Flag):
        raise TypeError(f"as_flag takes a signals.Flag, not {type(flag).__name__}: a "
                        "threading.Event waited on in the main thread deadlocks the stop")
    with _region(Stop("flag", flag)) as frame:
        yield frame


@contextlib.contextmanager
def at_once() -> Iterator[Stop]:
    """Within: the first stop signal raises `Stopped` at once, wherever it lands (in a flag
    or held region too); later ones are absorbed. The `Stop` yielded says which signal
    (`signum`). For a command that has no figure to end in order (`bench`)."""
    with _region(Stop("at_once")) as frame:
        yield frame


@contextlib.contextmanager
def holding() -> Iterator[Stop]:
    """Within: a stop signal is only noted; when the region ends it acts on the region
    around (raises there, or sets its flag), unless an exception is already leaving or
    the command is already ending."""
    frame = Stop("hold")
    unwinding = False
    try:
        with _region(frame):
            try:
                yield frame
            except BaseException:
                unwinding = True
                raise
    finally:
        if frame.signum is not None and _main_thread():
            _deliver(frame.signum, unwinding)


# --- a terminal that has gone --------------------------------------------------------------

def terminal_gone(fd: int) -> bool:
    """True if `fd` is a terminal that has hung up (its window closed): such a terminal
    answers every request with EIO, where anything else that is not a terminal says ENOTTY."""
    try:
        termios.tcgetattr(fd)
    except termios.error as exc:
        return bool(exc.args) and exc.args[0] == errno.EIO
    except (OSError, ValueError):
        return False
    return False


def silence_gone_terminal() -> None:
    """Point stdout and stderr at the null device if they are a terminal that hung up, so
    later writes (and the interpreter's flush at exit) cannot fail on it again."""
    for stream in (sys.stdout, sys.stderr):
        try:
            fd = stream.fileno()
        except (AttributeError, OSError, ValueError):
            continue
        if terminal_gone(fd):
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, fd)
            os.close(null)


def printed(*args, file=None, **kwargs) -> bool:
    """`print`, unless the terminal it goes to has hung up (then False, and the terminal's
    streams are silenced: see `silence_gone_terminal`). Any other error is raised."""
    try:
        print(*args, file=file if file is not None else sys.stdout, flush=True, **kwargs)
    except OSError as exc:
        if exc.errno != errno.EIO:
            raise
        silence_gone_terminal()
        return False
    return True


@contextlib.contextmanager
def unless_terminal_gone() -> Iterator[None]:
    """Run a block that writes to the terminal; if the terminal hung up (EIO), stop the
    block quietly and silence its streams."""
    try:
        yield
    except OSError as exc:
        if exc.errno != errno.EIO:
            raise
        silence_gone_terminal()

"""`driver.signals`: the three stop signals take one path; regions nest; an ending is
never cut short; a terminal that hung up is told from anything else. Real signals, sent
to this process (`signal.raise_signal` runs the handler before it returns)."""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import sys
import threading
import types

import pytest

from driver import signals

STOPS = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP]


@pytest.mark.parametrize("signum", STOPS, ids=lambda s: signal.Signals(s).name)
def test_each_stop_signal_raises_interrupted_naming_it(signum):
    with pytest.raises(KeyboardInterrupt) as caught, signals.stop_signals():
        signal.raise_signal(signum)
    assert isinstance(caught.value, signals.Interrupted)
    assert caught.value.signum == signum
    assert signals.exit_status(caught.value) == 128 + signum


def test_exit_status_follows_the_shell():
    assert signals.exit_status(signal.SIGINT) == 130
    assert signals.exit_status(signal.SIGTERM) == 143
    assert signals.exit_status(signal.SIGHUP) == 129
    assert signals.exit_status(None) == 130  # a stop with no signal known: Ctrl-C's
    assert signals.describe(signal.SIGHUP) == "SIGHUP: the terminal closed"


def test_the_handlers_before_are_back_after():
    before = {s: signal.getsignal(s) for s in STOPS}
    with signals.stop_signals():
        assert all(signal.getsignal(s) is not before[s] for s in STOPS)
    assert {s: signal.getsignal(s) for s in STOPS} == before


@pytest.mark.parametrize("signum", STOPS, ids=lambda s: signal.Signals(s).name)
def test_a_flag_region_sets_its_flag_and_says_which_signal(signum):
    flag = signals.Flag()
    with signals.stop_signals(), signals.as_flag(flag) as stop:
        signal.raise_signal(signum)  # no exception: a flag, checked between ticks
        assert flag.is_set() and stop.signum == signum
    assert not flag.is_set() or stop.signum == signum


#: The signal landing inside the main thread's own wait on the flag, between the wait's
#: taking the flag's lock and its releasing it to sleep (`threading.Condition.wait`).
_INSIDE_THE_FLAGS_WAIT = """
import signal, sys
from driver import signals
flag = signals.Flag() if sys.argv[1] == "Flag" else __import__("threading").Event()
try:
    with signals.stop_signals(), signals.as_flag(flag) as stop:
        with flag._cond:  # the lock that wait holds there
            signal.raise_signal(signal.SIGTERM)  # its handler runs before this returns
        print("set" if flag.is_set() else "not set", stop.signum)
except TypeError as exc:
    print("refused:", exc)
"""


@pytest.mark.parametrize("kind", ["Flag", "Event"])
def test_a_stop_inside_the_flags_own_wait_sets_it_and_a_plain_event_is_refused(kind):
    # `sim serve` waits on its flag in the main thread; a SIGTERM that landed inside that
    # wait set a plain Event from the handler, which waited on the lock the wait held:
    # the process hung for good. A Flag's lock is re-entrant; a plain Event is refused.
    import subprocess

    out = subprocess.run([sys.executable, "-c", _INSIDE_THE_FLAGS_WAIT, kind],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    if kind == "Flag":
        assert out.stdout.split() == ["set", str(int(signal.SIGTERM))]
    else:
        assert out.stdout.startswith("refused: as_flag takes a signals.Flag, not Event")


def test_a_flag_region_alone_installs_and_restores_the_handlers():
    before = signal.getsignal(signal.SIGTERM)
    flag = signals.Flag()
    with signals.as_flag(flag) as stop:
        signal.raise_signal(signal.SIGTERM)
    assert flag.is_set() and stop.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before


def test_after_the_first_stop_later_signals_are_absorbed():
    # The command is ending (the first signal raised): a second Ctrl-C must not cut the
    # torque policy or the summary short.
    done = []
    with pytest.raises(signals.Interrupted) as caught, signals.stop_signals() as scope:
        try:
            signal.raise_signal(signal.SIGTERM)
        finally:
            signal.raise_signal(signal.SIGINT)  # during the ending
            done.append("policy applied")
    assert caught.value.signum == signal.SIGTERM and done == ["policy applied"]
    assert scope.absorbed == [signal.SIGINT]


def test_a_held_region_acts_when_it_ends():
    steps = []
    with pytest.raises(signals.Interrupted), signals.stop_signals():
        with signals.holding() as held:
            signal.raise_signal(signal.SIGHUP)
            steps.append("still running")  # not cut short
        steps.append("never")
    assert steps == ["still running"] and held.signum == signal.SIGHUP
    assert signals.received() == signal.SIGHUP  # for the exit status, until the next command


def test_a_command_on_another_thread_has_received_no_stop_of_the_main_threads():
    # CI once failed `teach` run in the test's process, on a thread of its own: it returned
    # 143 after an estop, the SIGTERM an earlier test's command on the main thread ended by.
    with pytest.raises(signals.Interrupted), signals.stop_signals():
        signal.raise_signal(signal.SIGTERM)
    assert signals.received() == signal.SIGTERM  # the main thread's, for its exit status
    seen = []
    thread = threading.Thread(target=lambda: seen.append(signals.received()))
    thread.start()
    thread.join()
    assert seen == [None]


def test_a_held_region_in_a_flag_region_sets_the_flag():
    flag = signals.Flag()
    with signals.as_flag(flag) as stop:
        with signals.holding():
            signal.raise_signal(signal.SIGTERM)
            assert not flag.is_set()
        assert flag.is_set() and stop.signum == signal.SIGTERM


def test_a_held_region_leaving_by_an_error_lets_the_error_say_what_went_wrong():
    with pytest.raises(ValueError, match="the first problem"), signals.stop_signals(), \
            signals.holding():
        signal.raise_signal(signal.SIGTERM)
        raise ValueError("the first problem")


def test_a_flag_set_after_a_raise_is_absorbed_too():
    flag = signals.Flag()
    with pytest.raises(signals.Interrupted), signals.stop_signals():
        try:
            signal.raise_signal(signal.SIGINT)
        finally:
            with signals.as_flag(flag) as stop:
                signal.raise_signal(signal.SIGTERM)
            assert stop.absorbed == [signal.SIGTERM]


@pytest.mark.parametrize("inner", ["flag", "hold"])
def test_at_once_stops_inside_flag_and_held_regions_past_keyboardinterrupt_handlers(inner):
    # bench runs the live loop (a flag region, which turns Ctrl-C into an orderly ending)
    # only to measure it: there a stop signal must end the whole command, not the loop.
    steps = []
    with pytest.raises(signals.Stopped) as caught, signals.stop_signals(), \
            signals.at_once() as scope:
        try:
            with (signals.as_flag(signals.Flag()) if inner == "flag"
                  else signals.holding()):
                signal.raise_signal(signal.SIGTERM)
                steps.append("never")
        except KeyboardInterrupt:  # the live loop's ending of a run
            steps.append("caught as Ctrl-C")
        finally:
            assert signals.ending()
            signal.raise_signal(signal.SIGINT)  # on the way out: absorbed
            steps.append("cleaned up")
    assert steps == ["cleaned up"]
    assert caught.value.signum == scope.signum == signal.SIGTERM
    assert not signals.ending()  # no region: nothing is ending


def test_without_a_stop_nothing_is_ending():
    with signals.stop_signals(), signals.at_once() as scope:
        assert not signals.ending()
    assert scope.signum is None


def test_outside_the_main_thread_regions_do_nothing():
    seen = []

    def work():
        flag = signals.Flag()
        with signals.stop_signals(), signals.as_flag(flag), signals.holding():
            seen.append(signal.getsignal(signal.SIGTERM))

    before = signal.getsignal(signal.SIGTERM)
    thread = threading.Thread(target=work)
    thread.start()
    thread.join()
    assert seen == [before]


# --- a signal as the outermost region sets or puts back the handlers ---------------------------
# A storm of signals lands anywhere, between two `signal.signal` calls too. Each test sends
# one there: `signal.signal`, wrapped, raises a real signal on its first call (and
# `signal.raise_signal` runs the handler before it returns).

@pytest.fixture
def handlers_back():
    """The stop signals' handlers before the test, put back after it (a test may leave
    them ignored, as `spatialkey` leaves them for its exit)."""
    before = {s: signal.getsignal(s) for s in STOPS}
    yield before
    for s, handler in before.items():
        signal.signal(s, handler)


def _signal_at_the_first_call(monkeypatch, signum: int, after: bool = False):
    """From now on, the first `signal.signal` call sends `signum` just before the handler
    is set (`after`: just after it)."""
    real = signal.signal
    sent = []

    def setting(s, handler):
        if not after and not sent:
            sent.append(signum)
            signal.raise_signal(signum)
        previous = real(s, handler)
        if after and not sent:
            sent.append(signum)
            signal.raise_signal(signum)
        return previous

    monkeypatch.setattr(signal, "signal", setting)
    return sent


def test_a_signal_as_an_ended_command_exits_is_absorbed_and_the_rest_ignored(
        monkeypatch, handlers_back):
    # Ctrl-C ended the command; a SIGTERM of the storm lands as the region puts the handlers
    # back. It used to find our handler with no region left: a second KeyboardInterrupt
    # from the region's exit, and the handlers not yet set stayed ours, to raise again in
    # the interpreter's exit (-2, "lost sys.stderr").
    with pytest.raises(signals.Interrupted) as caught, signals.stop_signals(exiting=True):
        try:
            signal.raise_signal(signal.SIGINT)
        finally:
            sent = _signal_at_the_first_call(monkeypatch, signal.SIGTERM)
    monkeypatch.undo()
    assert sent == [signal.SIGTERM] and caught.value.signum == signal.SIGINT
    assert {s: signal.getsignal(s) for s in STOPS} == dict.fromkeys(STOPS, signal.SIG_IGN)


def test_a_signal_as_the_region_ends_goes_to_the_handler_put_back(monkeypatch, handlers_back):
    after = []
    signal.signal(signal.SIGHUP, lambda signum, _frame: after.append(signum))
    before = {s: signal.getsignal(s) for s in STOPS}
    raised = []
    try:
        with signals.stop_signals():
            sent = _signal_at_the_first_call(monkeypatch, signal.SIGHUP)
    except KeyboardInterrupt as exc:  # (not left to end the test session)
        raised.append(exc)
    monkeypatch.undo()
    assert sent == [signal.SIGHUP] and after == [signal.SIGHUP] and raised == []
    assert {s: signal.getsignal(s) for s in STOPS} == before


def test_a_signal_as_the_region_sets_its_handlers_is_the_regions(monkeypatch, handlers_back):
    sent = _signal_at_the_first_call(monkeypatch, signal.SIGINT, after=True)
    with pytest.raises(signals.Interrupted) as caught, signals.stop_signals():
        pytest.fail("the region's body ran after a stop signal on the way in")
    monkeypatch.undo()
    assert sent == [signal.SIGINT] and caught.value.signum == signal.SIGINT
    assert {s: signal.getsignal(s) for s in STOPS} == handlers_back


def test_a_stop_raised_by_hand_ends_the_region_and_exiting_ignores_the_rest(handlers_back):
    # As `spatialkey` raises a Ctrl-C noted in its imports, before its stop region began.
    with pytest.raises(signals.Interrupted), signals.stop_signals(exiting=True):
        raise signals.Interrupted(signal.SIGTERM)
    assert {s: signal.getsignal(s) for s in STOPS} == dict.fromkeys(STOPS, signal.SIG_IGN)


def test_a_signal_python_ignored_as_it_became_ignored_says_nothing(monkeypatch, handlers_back):
    # One that reached Python's C handler (in any thread) just as SIG_IGN went in: Python
    # reports it as an unraisable OSError, a traceback on stderr. The storm test met it.
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", seen.append)
    with pytest.raises(signals.Interrupted), signals.stop_signals(exiting=True):
        signal.raise_signal(signal.SIGINT)
    raced = types.SimpleNamespace(exc_type=OSError, exc_traceback=None, err_msg=None,
                                  object=None,
                                  exc_value=OSError("Signal 2 ignored due to race condition"))
    other = types.SimpleNamespace(**{**vars(raced), "exc_value": OSError("something else")})
    sys.unraisablehook(raced)
    sys.unraisablehook(other)
    assert seen == [other]


def test_a_terminal_that_hung_up_is_told_from_other_files(tmp_path):
    master, slave = os.openpty()
    try:
        assert not signals.terminal_gone(slave)  # a live terminal
        os.close(master)  # its window closes
        master = None
        assert signals.terminal_gone(slave)
        with pytest.raises(OSError) as caught:
            os.write(slave, b"x")
        assert caught.value.errno == errno.EIO  # what every write to it now gets
    finally:
        os.close(slave)
        if master is not None:
            os.close(master)
    with open(tmp_path / "f", "w") as f:
        assert not signals.terminal_gone(f.fileno())  # a file is no terminal at all


def test_printed_drops_a_line_for_a_gone_terminal_and_raises_anything_else(tmp_path):
    class Gone:
        def write(self, text):
            raise OSError(errno.EIO, "Input/output error")

        def flush(self):
            pass

    assert signals.printed("summary", file=Gone()) is False

    class Full(Gone):
        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        signals.printed("summary", file=Full())
    out = tmp_path / "out.txt"
    with open(out, "w") as f:
        assert signals.printed("summary", file=f) is True
    assert out.read_text() == "summary\n"


# --- a signal while a handler sets the flag -----------------------------------------------------
# A storm lands in a handler too: in `threading.Event.set`, its lock held. The handler it runs
# there must not set the flag again (it would wait on that lock for good, each later signal
# one handler deeper, until a RecursionError cut through the torque policy).

class _SignalInsideSet(signals.Flag):
    """An Event whose `set` sends `signum` to this process while it holds its lock, as
    `threading.Event.set` holds its Condition's (the handler runs before `os.kill` returns)."""

    def __init__(self, signum: int):
        super().__init__()
        self.lock = threading.Lock()
        self.pending = [signum]

    def set(self):
        with self.lock:
            if self.pending:
                os.kill(os.getpid(), self.pending.pop())
            super().set()


class _Hung(Exception):
    pass


@pytest.fixture
def no_hang():
    """Fail a test whose handler waits on a lock its own thread holds (SIGALRM interrupts
    the wait) instead of hanging the run."""
    def hung(_signum, _frame):
        raise _Hung("a stop signal's handler waited on the flag's lock its own thread held")

    before = signal.signal(signal.SIGALRM, hung)
    signal.setitimer(signal.ITIMER_REAL, 5.0)
    yield
    signal.setitimer(signal.ITIMER_REAL, 0)
    signal.signal(signal.SIGALRM, before)


def test_a_signal_while_the_first_stop_sets_the_flag_is_absorbed(no_hang):
    flag = _SignalInsideSet(signal.SIGTERM)
    with signals.stop_signals(), signals.as_flag(flag) as stop:
        signal.raise_signal(signal.SIGINT)
        assert flag.is_set()
    assert stop.signum == signal.SIGINT and stop.absorbed == [signal.SIGTERM]


def test_a_signal_while_a_held_stop_sets_the_flag_is_absorbed(no_hang):
    # The flag set as a held region ends (`holding` in the loop's ending), from the region's
    # code, not a handler: the signal landing there is absorbed all the same.
    flag = _SignalInsideSet(signal.SIGINT)
    with signals.as_flag(flag) as stop:
        with signals.holding() as held:
            signal.raise_signal(signal.SIGTERM)
        assert flag.is_set()
    assert held.signum == stop.signum == signal.SIGTERM and stop.absorbed == [signal.SIGINT]


def test_a_signal_landing_as_the_first_stops_handler_begins_does_not_overtake_it(no_hang):
    # Ctrl-C, then at once a SIGTERM of the storm: it lands as the Ctrl-C's handler begins,
    # before its first line (sent from a trace hook there), and runs its handler first. It
    # used to take the stop for its own: 143, "interrupted (SIGTERM)", after a Ctrl-C.
    flag = signals.Flag()
    sent = []

    def trace(frame, event, _arg):
        if event == "call" and frame.f_code is signals._on_signal.__code__ and not sent:
            sent.append(signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGTERM)  # its handler runs before kill returns
        return None

    before = sys.gettrace()
    with signals.stop_signals(), signals.as_flag(flag) as stop:
        sys.settrace(trace)
        try:
            signal.raise_signal(signal.SIGINT)
        finally:
            sys.settrace(before)
        assert flag.is_set()
    assert sent == [signal.SIGTERM]
    assert stop.signum == signals.received() == signal.SIGINT
    assert stop.absorbed == [signal.SIGTERM]


def test_a_stop_swallowed_on_its_way_out_is_raised_again_and_sets_a_later_flag():
    # `sim serve` hung for good once: a SIGTERM raised inside numpy's import came out as an
    # ImportError that an import's own fallback caught, and the serve loop ran on.
    with pytest.raises(signals.Interrupted) as raised, signals.stop_signals():
        with contextlib.suppress(BaseException):  # swallowed, as such a fallback does
            os.kill(os.getpid(), signal.SIGTERM)
        assert signals.received() == signal.SIGTERM
        flag = signals.Flag()
        with signals.as_flag(flag) as stop:  # a loop started now stops at its first look
            assert flag.is_set() and stop.signum == signal.SIGTERM
        signals.check()
        pytest.fail("check() did not raise the swallowed stop")
    assert raised.value.signum == signal.SIGTERM


def test_check_raises_nothing_without_a_stop():
    with signals.stop_signals():
        signals.check()
    signals.check()  # outside any region too


def test_a_stop_raised_where_python_cannot_let_it_out_says_nothing_and_still_stops(
        monkeypatch, handlers_back):
    # As `sim serve` imports, a SIGTERM can land in a callback of the import system's module
    # locks, where Python only reports the exception ("Exception ignored in ...", a
    # traceback on stderr). Said nothing of; the stop is noted and raised at the next look.
    import weakref

    seen = []
    monkeypatch.setattr(sys, "unraisablehook", seen.append)

    class Thing:
        pass

    with pytest.raises(signals.Interrupted) as stopped, signals.stop_signals():
        thing = Thing()
        ref = weakref.ref(thing, lambda _: signal.raise_signal(signal.SIGTERM))
        del thing  # the callback runs here; the handler's raise cannot leave it
        assert ref() is None and signals.received() == signal.SIGTERM
        signals.check()
    assert stopped.value.signum == signal.SIGTERM
    assert seen == []

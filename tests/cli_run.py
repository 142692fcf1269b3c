"""`spatialkey` commands run in the test's own process (`driver.cli.main`), as a child
would run them but without the second or so a new interpreter takes to import and build
the parser. For what is not about the process itself: its signals, its terminal, its
priority and its exit status are the subprocess tests'.

A command run here must leave the process as it found it (stop signal handlers,
scheduling and nice, warnings filters, standard streams): `run_cli` fails the test if not.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import sys
import threading
import warnings
from dataclasses import dataclass

from driver.cli import main


@dataclass(frozen=True)
class Ran:
    """How a CLI run ended, in `subprocess.CompletedProcess`'s names."""

    returncode: int | str | None
    stdout: str
    stderr: str


#: What a command run in this process may change and must leave as it found it: the stop
#: signals' handlers (`driver.signals`), the real-time guard's, the thread's scheduling and
#: nice (`driver.realtime`), the warnings filters and the standard streams.
_HELD_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGXCPU, signal.SIGPIPE)


def _process_state() -> dict:
    return {"signals": {s: signal.getsignal(s) for s in _HELD_SIGNALS},
            "scheduler": os.sched_getscheduler(0), "nice": os.getpriority(os.PRIO_PROCESS, 0),
            "warnings": list(warnings.filters),
            "streams": (sys.stdin, sys.stdout, sys.stderr)}


@contextlib.contextmanager
def _same_process_state():
    """Fails the test if what ran inside left the process changed (and puts it back)."""
    before = _process_state()
    with warnings.catch_warnings():
        try:
            yield
        finally:
            after = _process_state()
            for signum, handler in before["signals"].items():
                signal.signal(signum, handler)
            sys.stdin, sys.stdout, sys.stderr = before["streams"]
    changed = [key for key in before if before[key] != after[key]]
    assert not changed, f"the command left the process changed: {changed}"


def text_in(text: str):
    """A standard input that holds `text`, then ends (as a script's pipe): a real file
    descriptor, which the commands' select() needs."""
    read_fd, write_fd = os.pipe()
    os.write(write_fd, text.encode())
    os.close(write_fd)
    return os.fdopen(read_fd)


def run_cli(*args, input: str | None = None, stdin=None, stdout: io.StringIO | None = None,
            stderr: io.StringIO | None = None) -> Ran:
    """`spatialkey ARGS` in this process. `input` (text) or `stdin` (a file) is its standard
    input, else the test's; `stdout` and `stderr` collect what it prints (the same object
    for both: interleaved as a terminal shows it)."""
    out = io.StringIO() if stdout is None else stdout
    err = io.StringIO() if stderr is None else stderr
    feed = text_in(input) if input is not None else stdin
    with _same_process_state(), contextlib.ExitStack() as stack:
        if feed is not None:
            stack.callback(setattr, sys, "stdin", sys.stdin)
            sys.stdin = feed
            if input is not None:
                stack.callback(feed.close)
        stack.enter_context(contextlib.redirect_stdout(out))
        stack.enter_context(contextlib.redirect_stderr(err))
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse
            code = exc.code
    return Ran(code, out.getvalue(), err.getvalue())


class Scripted:
    """`spatialkey ARGS` in this process, on a thread of its own, with a standard input we
    type lines into and its output (stdout and stderr, as one) read as it comes. A `with`
    block ends its input, so a failed test does not leave it waiting."""

    def __init__(self, *args):
        self.seen, self.code, self._error = "", None, None
        in_read, self._in = os.pipe()
        out_read, out_write = os.pipe()
        self._stdin = os.fdopen(in_read)
        self._out_write = os.fdopen(out_write, "w", buffering=1)
        self._out = os.fdopen(out_read)
        self._args = [str(a) for a in args]
        self._thread = threading.Thread(target=self._main, name=f"spatialkey {args[0]}",
                                        daemon=True)
        self._thread.start()

    def _main(self) -> None:
        try:
            # Off the main thread `driver.signals` installs no handler: the test's stay.
            with contextlib.redirect_stdout(self._out_write), \
                    contextlib.redirect_stderr(self._out_write):
                saved, sys.stdin = sys.stdin, self._stdin
                try:
                    self.code = main(self._args)
                finally:
                    sys.stdin = saved
        except BaseException as exc:  # said by finish(), on the test's thread
            self._error = exc
        finally:
            self._out_write.close()
            self._stdin.close()

    def until(self, text: str) -> str:
        start = len(self.seen)
        while text not in self.seen[start:]:
            line = self._out.readline()
            assert line, f"ended before {text!r}: {self.seen}"
            self.seen += line
        return self.seen[start:]

    def send(self, line: str = "") -> None:
        os.write(self._in, (line + "\n").encode())

    def _end_input(self) -> None:
        if self._in is not None:
            os.close(self._in)
            self._in = None

    def finish(self, timeout: float = 60) -> int:
        """Its exit status, once it has read the end of its input and ended."""
        self._end_input()
        self.seen += self._out.read()
        self._out.close()
        self._thread.join(timeout)
        assert not self._thread.is_alive(), f"still running after {timeout} s: {self.seen}"
        if self._error is not None:
            raise self._error
        return self.code

    def __enter__(self) -> Scripted:
        return self

    def __exit__(self, *exc) -> None:
        self._end_input()
        self._thread.join(30)

"""The one entry point, ``spatialkey``, and its subcommands.

Every module in this package that defines ``register(subparsers)`` adds its own
subcommands, so each capability owns its command module and nothing else has
to change when one is added. A handler is set with ``parser.set_defaults(func=...)``
and returns an exit code. Handlers import heavy modules lazily, keeping
``spatialkey --help`` fast.
"""

from __future__ import annotations

import os
import signal
import sys

# Run as the program (``spatialkey``, ``python -m driver.cli``: argv[0] says so while this
# package is imported), a stop signal before `main` enters its stop region is noted here
# and raised there, so a Ctrl-C in the imports ends in one line, not a traceback.
_EARLY_STOPS: list[int] = []
if sys.argv[:1] == ["-m"] or os.path.basename(sys.argv[0] if sys.argv else "").startswith(
        "spatialkey"):
    for _signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(_signum, lambda signum, _frame: _EARLY_STOPS.append(signum))

# The rest after it (E402 is off for this file): they are most of the time before `main`.
import argparse
import importlib
import pkgutil
import select
import warnings

from driver import signals
from driver.errors import RigError


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command; given `command`, one of that command alone when the
    module of its name registers it (as a child started as ``spatialkey perform ...``
    needs: the other commands' modules are a tenth of a second of CPU), else of every one."""
    parser = argparse.ArgumentParser(
        prog="spatialkey",
        description="Puppeteer a servo figure live with spatial keyframing.",
    )
    parser.add_argument("--version", action=_Version, nargs=0,
                        help="show the program's version number and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    names = sorted(info.name for info in pkgutil.iter_modules(__path__)
                   if not info.name.startswith("_"))
    own = command.replace("-", "_") if command else None
    for name in [own] if own in names else names:
        register = getattr(importlib.import_module(f"{__name__}.{name}"), "register", None)
        if register is not None:
            register(sub)
    if own in names and command not in sub.choices:
        return build_parser()  # that module registers other commands: all of them, then
    # The list reads in the order of the work (argparse lists the commands in the order of
    # its `_choices_actions`; the modules register alphabetically). Commands not named in
    # WORKFLOW come after the named ones, bench last.
    rank = {name: i for i, name in enumerate(WORKFLOW)}
    sub._choices_actions.sort(key=lambda a: (a.dest == "bench", rank.get(a.dest, len(rank))))
    for action in sub._choices_actions:  # `spatialkey CMD --help` says what CMD is for
        its = sub.choices[action.dest]
        if its.description is None and action.help:
            its.description = action.help[0].upper() + action.help[1:] + "."
    return parser


#: The top-level help's order: perform and teach first, the set-up and file tools after.
WORKFLOW = ("perform", "teach", "play", "show", "view", "demo", "devices", "scan", "setup",
            "calibrate", "import-lerobot", "profile", "configure", "keys", "pose", "import-seed",
            "reboot", "sim")


class _Version(argparse.Action):
    """--version, the version looked up only when asked for (importlib.metadata is a fair
    share of --help's time)."""

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"{parser.prog} {_version()}")  # on stdout, as argparse's own version action
        parser.exit()


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("spatialkey")
    except PackageNotFoundError:
        return "unknown"


#: numpy's BLAS on one thread, unless the user says otherwise (docs/performing.md,
#: "BLAS threads"): spatialkey's matrices are a few dozen rows, and OpenBLAS's threads
#: cost each command about a tenth of a second of CPU as numpy loads, and can spin
#: beside the live loop after a call. Set before any command imports numpy; inherited.
BLAS_THREADS = {"OPENBLAS_NUM_THREADS": "1"}


def main(argv: list[str] | None = None) -> int:
    who = "spatialkey"  # and the command, once it is known
    for name, value in BLAS_THREADS.items():
        os.environ.setdefault(name, value)
    try:
        # Ctrl-C, SIGTERM and SIGHUP (a closed terminal) all end every command as Ctrl-C
        # does (`driver.signals`), from here on: the commands' imports take most of a
        # second, and a stop in them is a stop like any other, not a traceback.
        with warnings.catch_warnings(), signals.stop_signals(exiting=True):
            if _EARLY_STOPS:
                raise signals.Interrupted(_EARLY_STOPS[0])
            given = sys.argv[1:] if argv is None else argv
            parser = build_parser(given[0] if given and not given[0].startswith("-") else None)
            args = parser.parse_args(given)
            func = getattr(args, "func", None)
            if func is None:
                parser.print_help()
                return 2
            who = f"spatialkey {args.command}"
            warnings.showwarning = _warning_printer(args.command)
            code = int(func(args) or 0)
            with signals.unless_terminal_gone():
                sys.stdout.flush()  # here, not at exit, so a closed pipe is caught below
        return code
    except KeyboardInterrupt as exc:
        return _interrupted(getattr(exc, "signum", signal.SIGINT))
    except BrokenPipeError as exc:
        if not _stdout_closed():
            print(f"{who}: error: {exc}", file=sys.stderr)
            return 1
        # The reader left (``| head``): stop quietly, like a shell tool killed by SIGPIPE.
        # The Python docs' recipe: point stdout at devnull so the exit flush cannot fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (RigError, ValueError, OSError) as exc:
        # Every project error says what went wrong and what to do; no traceback. Its notes
        # say what else failed, or what a stopped run left the figure as.
        said = "; ".join([str(exc), *getattr(exc, "__notes__", ())])
        signals.printed(f"{who}: error: {said}", file=sys.stderr)
        return 1
    except Exception as exc:
        # A stop signal raised where Python wraps what it meets: in a descriptor's
        # __set_name__ as a class is made (numpy's `finfo`, as its import runs), Python
        # 3.11 raises RuntimeError from the stop; inside a C extension's import (numpy's,
        # as a command starts) it comes out as an ImportError with no cause. It is the
        # stop's, not a fault or a broken install.
        signum = _stop_inside(exc)
        if signum is None and isinstance(exc, ImportError):
            signum = signals.received()
        if signum is None:
            raise
        return _interrupted(signum)


def _interrupted(signum: int) -> int:
    """Say the command was stopped by `signum`, in one line; its exit status."""
    signals.printed(f"spatialkey: interrupted ({signals.describe(signum)})", file=sys.stderr)
    return signals.exit_status(signum)


def _stop_inside(exc: BaseException) -> int | None:
    """The signal of a stop (KeyboardInterrupt, `signals.Interrupted`) that `exc` was
    raised from (its ``__cause__`` chain: what Python sets when it wraps an exception),
    if any: SIGINT for a bare KeyboardInterrupt. Not what it was raised while handling:
    an error met while a stopped run ends (its torque policy failing) is that error."""
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        seen.add(id(cause))
        if isinstance(cause, KeyboardInterrupt):
            signum = getattr(cause, "signum", signal.SIGINT)
            return signum if isinstance(signum, int) else int(signal.SIGINT)
        cause = cause.__cause__
    return None


def _warning_printer(command: str):
    """Warnings as one line a user reads (``spatialkey play: warning: ...``), not as a
    Python warning with its source line."""
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"spatialkey {command}: warning: {message}", file=file or sys.stderr)
    return show


def _stdout_closed() -> bool:
    """True if stdout is a pipe whose reader has gone (a bus's or child's pipe may break too)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poller.poll(0))
    except (OSError, ValueError, AttributeError):  # no real stdout (captured) or no poll
        return False


if __name__ == "__main__":
    sys.exit(main())

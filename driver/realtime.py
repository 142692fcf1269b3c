"""The live loop's scheduling priority: real-time when permitted, else a raised nice,
else normal, said once with how to allow it.

A loop that drives motors shares the host with everything else (the simulator, the
stage's browser drawing WebGL on the CPU, a build); at normal priority a busy host
decides when it wakes (`spatialkey bench --only loop` runs both priorities side by
side; figures in docs/benchmarks.md).

``loop_priority(mode)`` applies to the calling thread (Linux schedules threads, not
processes) and restores everything on exit. ``"auto"``, in order:

1. SCHED_FIFO at `RT_PRIORITY` (modest: below the kernel's interrupt threads at 50),
   or the user's RLIMIT_RTPRIO if that is lower: permitted to root, to CAP_SYS_NICE,
   or where ``/etc/security/limits.d`` grants ``rtprio``;
2. else nice `NICE` for the thread (CAP_SYS_NICE, or a ``nice`` limit);
3. else unchanged.
In every case the thread's timer slack goes to 1 ns (``PR_SET_TIMERSLACK``, any thread
may): the kernel otherwise lets a normal thread's sleeps end up to 50 µs late to
batch wake-ups. ``"normal"`` changes nothing.

Safety: a SCHED_FIFO thread that stopped blocking would take its core from every
normal task (the kernel's RT throttling leaves them 5 %, which is not relied on). So
real-time priority is only taken with a kernel guard armed: RLIMIT_RTTIME's soft
limit makes the kernel send SIGXCPU once the thread has run `GUARD_S` of CPU without a
blocking call, and the handler puts it back to normal scheduling (`Priority.dropped`
says so). The loop's waits block (sleeps, and select() on the port for replies), so
a working loop never comes near the limit. The handler needs the main thread; off
it, the loop gets the nice instead.

Written on the standard library (`os.sched_setscheduler`, `os.setpriority`,
`resource`); ``prctl`` is one call through ctypes, too small for a dependency.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import getpass
import os
import signal
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field

try:
    import resource
except ImportError:  # Windows
    resource = None

MODES = ("auto", "normal")
#: SCHED_FIFO priority of the loop's thread (1..99; the kernel's irq threads run at 50).
RT_PRIORITY = 10
#: The nice value asked for when real-time scheduling is not permitted.
NICE = -10
#: CPU time a real-time thread may run without blocking before it is put back to normal.
GUARD_S = 0.2
PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30
TIMER_SLACK_NS = 1


@dataclass
class Priority:
    """What the thread got: ``kind`` "realtime", "nice" or "normal"; ``text`` the one
    line that says it (and, below real-time, why and how to allow it)."""

    kind: str
    text: str
    dropped: str = ""  # set if the guard put a real-time thread back to normal mid-run
    _undo: list = field(default_factory=list, repr=False)


def _libc():
    try:
        return ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None


def _prctl(option: int, value: int = 0) -> int:
    libc = _libc()
    if libc is None or not hasattr(libc, "prctl"):
        return -1
    return libc.prctl(option, ctypes.c_ulong(value), 0, 0, 0)


def how_to_allow() -> str:
    """What a user does to let the loop run at real-time priority."""
    user = getpass.getuser()
    return (f"to allow real-time priority, add the line `{user} - rtprio {RT_PRIORITY}` to "
            "/etc/security/limits.d/spatialkey.conf and log in again, or run with "
            "CAP_SYS_NICE (--priority normal skips asking)")


def _rtprio_limit() -> int | None:
    """The highest SCHED_FIFO priority RLIMIT_RTPRIO allows (None: unlimited, or unknown)."""
    if resource is None:
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return None if soft == resource.RLIM_INFINITY else int(soft)


def _try_realtime(tid: int, pri: Priority) -> str | None:
    """SCHED_FIFO for thread `tid` with the RLIMIT_RTTIME guard, or why not."""
    if not hasattr(os, "sched_setscheduler") or resource is None:
        return "this system has no real-time scheduling for Python threads"
    if threading.current_thread() is not threading.main_thread():
        return "the loop is not in the main thread, where its guard's signal is handled"
    limit = _rtprio_limit()
    priority = RT_PRIORITY if limit is None or limit == 0 else min(RT_PRIORITY, limit)
    before = (os.sched_getscheduler(tid), os.sched_getparam(tid))
    # The guard first, so the thread is never real-time without it.
    old_handler = signal.signal(signal.SIGXCPU, _make_guard(tid, pri))
    old_limit = resource.getrlimit(resource.RLIMIT_RTTIME)
    guard_us = int(GUARD_S * 1e6)
    hard = old_limit[1]
    soft = guard_us if hard == resource.RLIM_INFINITY else min(guard_us, hard)
    try:
        resource.setrlimit(resource.RLIMIT_RTTIME, (soft, hard))
        # Reset on fork: a process or thread started from the loop (none is, today) does
        # not inherit real-time priority, nor the guard's reason to trust it.
        os.sched_setscheduler(tid, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0),
                              os.sched_param(priority))
    except OSError as exc:
        resource.setrlimit(resource.RLIMIT_RTTIME, old_limit)
        signal.signal(signal.SIGXCPU, old_handler)
        if exc.errno != errno.EPERM:
            return f"the kernel refused SCHED_FIFO ({exc.strerror})"
        return ("real-time scheduling is not permitted"
                + (" (RLIMIT_RTPRIO is 0)" if limit == 0 else ""))

    def undo():
        with contextlib.suppress(OSError):  # the thread may be gone
            os.sched_setscheduler(tid, *before)
        resource.setrlimit(resource.RLIMIT_RTTIME, old_limit)
        signal.signal(signal.SIGXCPU, old_handler)

    pri._undo.append(undo)
    pri.kind, pri.text = "realtime", f"real-time priority (SCHED_FIFO {priority})"
    return None


def _make_guard(tid: int, pri: Priority):
    def on_xcpu(signum, frame):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        if not pri.dropped:
            pri.dropped = (f"the loop ran {GUARD_S * 1e3:.0f} ms of CPU without waiting, so "
                           "it was put back to normal priority (please report this)")
    return on_xcpu


def _try_nice(tid: int, pri: Priority) -> str | None:
    if not hasattr(os, "setpriority"):
        return "this system cannot set a thread's nice value"
    before = os.getpriority(os.PRIO_PROCESS, tid)
    if before <= NICE:
        pri.kind, pri.text = "nice", f"nice {before}"
        return None
    try:
        os.setpriority(os.PRIO_PROCESS, tid, NICE)
    except OSError:
        return f"nor is nice {NICE}"

    def undo():
        with contextlib.suppress(OSError):  # raising a nice value back is always allowed
            os.setpriority(os.PRIO_PROCESS, tid, before)

    pri._undo.append(undo)
    pri.kind, pri.text = "nice", f"nice {NICE}"
    return None


def _set_timer_slack(pri: Priority) -> None:
    before = _prctl(PR_GET_TIMERSLACK)
    if before <= 0 or _prctl(PR_SET_TIMERSLACK, TIMER_SLACK_NS) != 0:
        return
    pri._undo.append(lambda: _prctl(PR_SET_TIMERSLACK, before))


def add_argument(parser) -> None:
    """The commands' ``--priority`` option (argparse)."""
    parser.add_argument("--priority", default="auto", choices=MODES,
                        help="the live loop's scheduling: auto (real-time priority where "
                             "permitted, else a raised nice, saying which once) or normal")


@contextlib.contextmanager
def loop_priority(mode: str = "auto") -> Iterator[Priority]:
    """Raise the calling thread's scheduling priority as `mode` says (see the module
    docstring) for the duration; yields the `Priority` it got."""
    if mode not in MODES:
        raise ValueError(f"priority {mode!r}: choose {' or '.join(MODES)}")
    pri = Priority("normal", "normal priority (as --priority normal asks)")
    if mode == "auto" and sys.platform.startswith("linux"):
        tid = threading.get_native_id()
        _set_timer_slack(pri)
        why = _try_realtime(tid, pri)
        if why is not None:
            not_nice = _try_nice(tid, pri)
            if not_nice is None:
                pri.text = f"{pri.text}: {why}; {how_to_allow()}"
            else:
                pri.text = f"normal priority: {why}, {not_nice}; {how_to_allow()}"
    elif mode == "auto":
        pri.text = "normal priority: raising it is only done on Linux"
    try:
        yield pri
    finally:
        for undo in reversed(pri._undo):
            undo()
        pri._undo.clear()

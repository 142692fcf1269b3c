"""The simulator's own scheduling priority: a real servo answers from its own MCU, so a
simulated one should not wait behind whatever else the host is running.

`raise_priority("auto")` asks, in turn, for round-robin real-time scheduling at a modest
priority (`RT_PRIORITY`, SCHED_RR with SCHED_RESET_ON_FORK so nothing it starts inherits
it), else a negative nice (`NICE`), else nothing; it returns a `Priority` saying what it
got and, on a fallback, why and how to allow more. ``"normal"`` leaves the process as it
is. A bus server calls it once at start (`sim.server.main`), so the serve loop it then
runs is the only code at that priority.

Why it is safe to run the serve loop at real-time priority: every wait in it blocks in
``select`` (with a timeout), and the only busy part is the last `sim.server._SPIN_S`
(30 µs) before a reply is due. As a guard against a bug that would spin anyway,
RLIMIT_RTTIME caps the CPU time it may take without blocking: past `RTTIME_SOFT_S` the
kernel sends SIGXCPU and the handler here drops back to normal scheduling (and says so on
stderr), past `RTTIME_HARD_S` the kernel kills the process. The kernel's real-time
throttling (95 % of each second) is not relied on.

`hold_cores_awake()` asks the kernel to keep every core out of its sleep states until
`release_cores_awake()`: it writes a CPU latency
limit of 0 µs to Linux's PM QoS device (`CPU_LATENCY_DEVICE`) and keeps it open, as audio
and real-time test tools do. An idle core then waits polling rather than halted, so a
task woken there runs at once instead of after the core (in a virtual machine, the
virtual CPU) wakes. That matters here because a pty hands a client's bytes over in a
kernel worker that must first get a core (`sim.pty`, docs/simulator.md). The cost is
the power an idle core would have saved, while a simulator runs. Root (or write access
to the device) is needed; without it nothing is held and `CoresAwake` says why. The
process that starts a simulator holds it (`sim.bus.SimulatedBus`, ``priority="auto"``), not
the server process: held from the server's own process, it made no difference here to a
client that flushes (docs/simulator.md), for reasons not pinned down.

Written on `os.sched_setscheduler` and `resource` (the standard library's wrappers of
the system calls) because no well-kept library does this small job. Like all of `sim`,
this module never imports `driver` (the live loop's own priority is `driver.realtime`'s).
"""

from __future__ import annotations

import contextlib
import os
import resource
import signal
import struct
import sys
from dataclasses import dataclass

CHOICES = ("auto", "normal")
#: Modest: above every normal task, below the kernel's own real-time threads (50 and up)
#: and low enough that a user's real-time audio or control work can sit above it.
RT_PRIORITY = 10
NICE = -10
RTTIME_SOFT_S = 0.2
RTTIME_HARD_S = 2.0
HOW_TO_ALLOW = ("to allow real-time scheduling, run as root, give the Python interpreter "
                "CAP_SYS_NICE (`sudo setcap cap_sys_nice+ep <python>`) or the user an rtprio "
                "limit (a line `<user> - rtprio 20` in /etc/security/limits.conf)")


#: Linux's PM QoS CPU latency request: held while open, released when closed (by the
#: kernel too, however the process ends).
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"
AWAKE_TEXT = "cores kept awake (CPU latency 0 µs)"
_hold: dict = {"fd": None, "users": 0}


@dataclass(frozen=True)
class CoresAwake:
    """What `hold_cores_awake` got: held, or not and why."""

    held: bool
    text: str  # `AWAKE_TEXT`, or why not

    def to_json(self) -> dict:
        return {"held": self.held, "text": self.text}


def hold_cores_awake() -> CoresAwake:
    """Keep every core out of sleep states until as many `release_cores_awake` calls as
    held ones (module docstring)."""
    if _hold["fd"] is None:
        try:
            fd = os.open(CPU_LATENCY_DEVICE, os.O_WRONLY | getattr(os, "O_CLOEXEC", 0))
        except OSError as exc:
            return CoresAwake(False, f"cores may sleep: {CPU_LATENCY_DEVICE}: {_reason(exc)} "
                                     "(it needs root or write access to that device)")
        try:
            os.write(fd, struct.pack("i", 0))  # the request: a 32-bit limit in µs
        except OSError as exc:
            os.close(fd)
            return CoresAwake(False, f"cores may sleep: {CPU_LATENCY_DEVICE}: {_reason(exc)}")
        _hold["fd"] = fd
    _hold["users"] += 1
    return CoresAwake(True, AWAKE_TEXT)


def release_cores_awake() -> None:
    """One `hold_cores_awake` that held is over; the last lets the cores sleep again."""
    _hold["users"] = max(0, _hold["users"] - 1)
    if not _hold["users"] and _hold["fd"] is not None:
        fd, _hold["fd"] = _hold["fd"], None
        with contextlib.suppress(OSError):
            os.close(fd)


@dataclass(frozen=True)
class Priority:
    """What `raise_priority` got: ``kind`` is "realtime", "nice" or "normal"."""

    kind: str
    text: str  # e.g. "SCHED_RR 10", "nice -10", "normal"
    note: str = ""  # on a fallback: why, and how to allow more

    def to_json(self) -> dict:
        return {"kind": self.kind, "text": self.text, "note": self.note}


def raise_priority(choice: str = "auto", *, rt_priority: int = RT_PRIORITY,
                   nice: int = NICE) -> Priority:
    """Raise this process's scheduling priority as far as `choice` and the permissions
    allow (see the module docstring)."""
    if choice not in CHOICES:
        raise ValueError(f"priority {choice!r}: use one of {', '.join(CHOICES)}")
    if choice == "normal":
        return Priority("normal", "normal", "")
    why = []
    policy = getattr(os, "SCHED_RR", None)
    if policy is None or not hasattr(os, "sched_setscheduler"):
        why.append("this system has no real-time scheduling")
    else:
        try:
            _arm_rttime_guard()
            os.sched_setscheduler(0, policy | getattr(os, "SCHED_RESET_ON_FORK", 0),
                                  os.sched_param(rt_priority))
            return Priority("realtime", f"SCHED_RR {rt_priority}")
        except (OSError, ValueError) as exc:
            why.append(f"real-time scheduling refused ({_reason(exc)})")
    try:
        current = os.getpriority(os.PRIO_PROCESS, 0)
        if current > nice:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        got = os.getpriority(os.PRIO_PROCESS, 0)
        return Priority("nice", f"nice {got}", f"{why[0]}; {HOW_TO_ALLOW}")
    except OSError as exc:
        why.append(f"a negative nice refused ({_reason(exc)})")
    return Priority("normal", "normal",
                    f"{'; '.join(why)}: replies may come late on a busy machine; {HOW_TO_ALLOW}")


def _reason(exc: Exception) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)


def _arm_rttime_guard() -> None:
    """SIGXCPU past RTTIME_SOFT_S of CPU without blocking: back to normal scheduling."""
    limit = getattr(resource, "RLIMIT_RTTIME", None)
    if limit is None:
        return
    signal.signal(signal.SIGXCPU, _drop_to_normal)
    soft, hard = int(RTTIME_SOFT_S * 1e6), int(RTTIME_HARD_S * 1e6)
    _, old_hard = resource.getrlimit(limit)
    if old_hard != resource.RLIM_INFINITY:  # an unprivileged process cannot raise it
        hard = min(hard, old_hard)
        soft = min(soft, hard)
    resource.setrlimit(limit, (soft, hard))


def _drop_to_normal(*_) -> None:
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(OSError):
        os.write(sys.stderr.fileno(),
                 f"sim: process {os.getpid()} ran {RTTIME_SOFT_S:g} s at real-time priority "
                 "without blocking; back to normal scheduling\n".encode())


def current() -> str:
    """This process's scheduling, as `Priority.text` spells it (for checks and figures)."""
    policy = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    if policy in (getattr(os, "SCHED_RR", -1), getattr(os, "SCHED_FIFO", -1)):
        name = "SCHED_RR" if policy == os.SCHED_RR else "SCHED_FIFO"
        return f"{name} {os.sched_getparam(0).sched_priority}"
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    return f"nice {nice}" if nice else "normal"

"""The bench's child processes, found through ``/proc``: simulators, ``perform`` runs,
CPU burners, and what they started in turn.

`descendants(pid)` is every process below `pid` (a `--sim` simulator starts a session
of its own, so a process group would miss it); `end_descendants(spare)` ends all of ours
but `spare`, so a stopped bench leaves nothing behind. Without ``/proc`` both find
nothing, and each section's own cleanup is all there is.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Collection
from pathlib import Path

from driver import signals

END_S = 5.0  # for a child to end on SIGTERM (a perform applies its torque policy) under load


def kill(proc) -> None:
    """SIGKILL a child (a `subprocess.Popen`) and reap it (`signals.reap_killed`)."""
    proc.kill()
    signals.reap_killed(proc, END_S)


def _table() -> dict[int, tuple[int, str]]:
    """{pid: (parent pid, state)} of every process."""
    found = {}
    for entry in filter(str.isdigit, os.listdir("/proc") if os.path.isdir("/proc") else ()):
        try:
            fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            found[int(entry)] = (int(fields[1]), fields[0])
        except (OSError, IndexError, ValueError):
            continue
    return found


def descendants(pid: int) -> set[int]:
    """Every process below `pid`, children and theirs."""
    table = _table()
    out, todo = set(), [pid]
    while todo:
        parent = todo.pop()
        kids = [p for p, (pp, _) in table.items() if pp == parent]
        out.update(kids)
        todo.extend(kids)
    return out


def running(pid: int) -> bool:
    """`pid` is a process that has not ended (a zombie has: it only waits to be reaped)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def end_descendants(spare: Collection[int] = (), end_s: float = END_S) -> set[int]:
    """End every process below this one but those in `spare` (there before, not ours to
    end): SIGTERM, then SIGKILL for any still running after `end_s`; our own children are
    reaped. Returns the pids that were still running."""
    pids = {p for p in descendants(os.getpid()) - set(spare) if running(p)}
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + end_s
    while any(map(running, pids)) and time.monotonic() < deadline:
        time.sleep(0.02)
    for pid in filter(running, pids):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    for pid in pids:  # ours: reaped, so they do not linger as zombies
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)
    return pids

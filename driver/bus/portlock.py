"""`hold`: one process at a time on a serial port, refused before a byte is sent.

Two programs streaming goals to one bus fight over every servo (each undoes the
other's goals every few ms; one switches on the joints the other made limp). So
every port the driver opens is held first (`sdkport.open_port` calls `acquire`),
and a command that opens a port several times in a row (`scan`, `setup`, which
reopen it at each baud rate) holds it for its whole run (`hold`), so no other
process slips in between.

The hold is an advisory ``flock`` on the device itself, taken without waiting:

- It is the lock pyserial's ``exclusive=True`` takes, so other pyserial programs
  that ask for exclusivity and spatialkey keep each other out.
- The kernel drops it when the process ends, however it ends (SIGKILL included):
  a dead process never leaves a stale lock behind.
- It works for root, which TIOCEXCL does not (root opens an exclusive tty anyway),
  and on the simulator's pty alike (a lock file under a lock directory would add
  the directory's permissions and its leftovers, for no gain).
- The holder is named from ``/proc/locks`` (its pid) and ``/proc/PID/cmdline``.

Within one process the hold is counted, so a command's own `hold` and the ports it
then opens share it. `sdkport.TimedPort` adds TIOCEXCL on a real adapter, which keeps
out (non-root) programs that take no lock at all.
"""

from __future__ import annotations

import contextlib
import errno
import os
import threading
from collections.abc import Iterator
from pathlib import Path

from driver.errors import PortError

try:
    import fcntl
except ImportError:  # Windows: the OS gives a COM port to one program at a time anyway
    fcntl = None  # type: ignore[assignment]

PROC_LOCKS = Path("/proc/locks")
_COMMAND_CHARS = 200  # of a holder's command line, in a message

_registry_lock = threading.Lock()
_held: dict[tuple[int, int], list[int]] = {}  # (st_dev, st_ino) -> [fd, count]


class PortBusyError(PortError):
    """Another process holds the port. `pid` and `command` name it (None: unknown)."""

    def __init__(self, message: str, *, port: str, pid: int | None, command: str | None,
                 bus: str | None = None):
        self.port, self.pid, self.command = port, pid, command
        super().__init__(message, bus=bus)


class PortHold:
    """One count of a held port; `release()` is idempotent, the last one unlocks it."""

    def __init__(self, key: tuple[int, int] | None):
        self._key = key

    def release(self) -> None:
        with _registry_lock:
            key, self._key = self._key, None
            if key is None:
                return
            entry = _held[key]
            entry[1] -= 1
            if entry[1] == 0:
                del _held[key]
                os.close(entry[0])  # the flock goes with the descriptor

    def __enter__(self) -> PortHold:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def acquire(port: str, bus: str | None = None) -> PortHold:
    """Hold `port` for this process, or PortBusyError naming the process holding it
    (nothing is written either way). An OSError from opening the device (missing,
    no permission) is left to the caller, who words it as a port that cannot open."""
    if fcntl is None:
        return PortHold(None)
    with _registry_lock:
        try:  # before opening: the port may be ours already, made exclusive (TIOCEXCL)
            st = os.stat(port)
        except OSError:
            st = None
        if st is not None and (entry := _held.get((st.st_dev, st.st_ino))):
            entry[1] += 1
            return PortHold((st.st_dev, st.st_ino))
        try:
            fd = os.open(port, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            if exc.errno == errno.EBUSY:  # open and exclusive (TIOCEXCL) in another process
                raise _busy(port, bus) from None
            raise
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise _busy(port, bus) from None
            raise
        st = os.fstat(fd)
        _held[st.st_dev, st.st_ino] = [fd, 1]
        return PortHold((st.st_dev, st.st_ino))


@contextlib.contextmanager
def hold(port: str, bus: str | None = None) -> Iterator[PortHold | None]:
    """`acquire` for a block: the port stays this process's between the opens in it.
    A port that cannot be opened at all is left to the first open in the block, which
    says why in the words of every port that does not open (it yields None then)."""
    try:
        held = acquire(port, bus)
    except PortBusyError:
        raise
    except OSError:
        yield None
        return
    try:
        yield held
    finally:
        held.release()


def holder(port: str, proc_locks: Path = PROC_LOCKS) -> tuple[int, str | None] | None:
    """(pid, command line or None) of the process holding a lock on `port`, from
    /proc/locks; None where that is not known (no lock listed, not Linux)."""
    try:
        st = os.stat(port)
        text = proc_locks.read_text()
    except OSError:
        return None
    where = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    found = []  # (not a flock, pid): a flock holder first, the kind this module takes
    for line in text.splitlines():
        fields = line.split()
        if "->" in fields or where not in fields:  # "->": one waiting for the lock
            continue
        try:
            pid = int(fields[fields.index(where) - 1])
        except ValueError:
            continue
        if pid > 0:
            found.append(("FLOCK" not in fields, pid))
    if not found:
        return None
    pid = min(found)[1]
    return pid, _command(pid)


def _command(pid: int) -> str | None:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None
    command = " ".join(part.decode(errors="replace") for part in raw.split(b"\0") if part)
    if len(command) > _COMMAND_CHARS:
        command = command[:_COMMAND_CHARS - 3] + "..."
    return command or None


def _busy(port: str, bus: str | None) -> PortBusyError:
    found = holder(port)
    if found is None:
        pid = command = None
        who = (f"another program (find it with `fuser -v {port}` or `lsof {port}`)")
    else:
        pid, command = found
        who = f"process {pid}" + (f" ({command})" if command else "")
    return PortBusyError(
        f"port {port} is in use by {who}; two programs on one bus talk over each other "
        "and undo each other's goals. Nothing was sent. End that program (or wait for it to finish), "
        "then run this again", port=port, pid=pid, command=command, bus=bus)

"""The transport: a pseudo-terminal the vendor SDKs open as they would a USB adapter.

The server keeps its own descriptor on the slave side open, so the master
never sees a hang-up when a client closes and re-opens the port; it never
reads from it, so it steals no bytes. Closing both (`close`) is how a port
vanishes: the client's next read or write fails as on an unplugged adapter.

The master is in packet mode (TIOCPKT): `read_master` returns the client's bytes and
whether the client flushed its port since the last read (``tcflush``, pyserial's
``reset_input_buffer`` / ``reset_output_buffer``). A flush of its input wakes the
simulator at once, at its own priority, just before the flush of its output that many
clients do next. That flush discards what the kernel has not yet handed over to this
side (a pty hands bytes over in a kernel worker, not in the client's write), and no
reader on this side can take them sooner. What makes the loss rare is that worker finding
a core at once: the cores kept awake (`sim.priority.hold_cores_awake`), not halted; it is
not impossible (docs/simulator.md).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import struct
import termios
import tty
from dataclasses import dataclass

#: Status bits of a packet-mode read: the client flushed what it had not read yet
#: (TCIFLUSH), or what it had written that this side had not got yet (TCOFLUSH).
FLUSH_READ = getattr(termios, "TIOCPKT_FLUSHREAD", 1)
FLUSH_WRITE = getattr(termios, "TIOCPKT_FLUSHWRITE", 2)


@dataclass(frozen=True)
class Pty:
    master_fd: int
    slave_fd: int
    path: str

    def close(self) -> None:
        for fd in (self.master_fd, self.slave_fd):
            with contextlib.suppress(OSError):
                os.close(fd)


def open_pty() -> Pty:
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo, no line discipline: bytes pass untouched
    os.set_blocking(master, False)
    with contextlib.suppress(OSError, AttributeError):  # packet mode where the OS has it
        fcntl.ioctl(master, termios.TIOCPKT, struct.pack("i", 1))
    return Pty(master, slave, os.ttyname(slave))


def read_master(master_fd: int) -> tuple[bytes, int]:
    """(the client's bytes, the packet-mode status bits): one read of a packet-mode master
    is the data behind a 0 byte, or one status byte alone. May raise BlockingIOError."""
    chunk = os.read(master_fd, 65536)
    if not chunk:
        return b"", 0
    if chunk[0] == 0:
        return chunk[1:], 0
    return b"", chunk[0]

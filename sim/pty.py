"""The transport: a pseudo-terminal the vendor SDKs open as they would a USB adapter.

The server keeps its own descriptor on the slave side open, so the master
never sees a hang-up when a client closes and re-opens the port; it never
reads from it, so it steals no bytes. Closing both (`close`) is how a port
vanishes: the client's next read or write fails as on an unplugged adapter.

The master starts in packet mode (TIOCPKT): `read_master` returns the client's bytes and
whether the client flushed its port since the last read (``tcflush``, pyserial's
``reset_input_buffer`` / ``reset_output_buffer``). A flush of its output discards what the
kernel has not yet handed over to this side: a pty hands a client's write over in a kernel
worker, not in the write, and no reader on this side can take the bytes sooner. Once a
client is seen flushing its output, the server turns packet mode off for that port
(`set_packet_mode`): each watched flush woke the simulator just before the client's next
write, and a simulator busy on the other core then is what makes the kernel run its
hand-over on the client's core, behind the client and its next flush (docs/simulator.md,
"A client that flushes its output").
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
    packet: bool = True  # opened in packet mode (False where the OS has none)

    def close(self) -> None:
        for fd in (self.master_fd, self.slave_fd):
            with contextlib.suppress(OSError):
                os.close(fd)


def open_pty() -> Pty:
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo, no line discipline: bytes pass untouched
    os.set_blocking(master, False)
    return Pty(master, slave, os.ttyname(slave), set_packet_mode(master, True))


def set_packet_mode(master_fd: int, on: bool) -> bool:
    """Packet mode on or off where the OS has it; whether it is on now (so whether
    `read_master` must be told ``packet=True``)."""
    try:
        fcntl.ioctl(master_fd, termios.TIOCPKT, struct.pack("i", int(on)))
    except (OSError, AttributeError):
        return not on  # unchanged: it was on, or the OS has none
    return on


def read_master(master_fd: int, packet: bool = True) -> tuple[bytes, int]:
    """(the client's bytes, the packet-mode status bits): one read of a packet-mode master
    is the data behind a 0 byte, or one status byte alone; out of packet mode
    (``packet=False``), the bytes alone. May raise BlockingIOError."""
    chunk = os.read(master_fd, 65536)
    if not packet:
        return chunk, 0
    if not chunk:
        return b"", 0
    if chunk[0] == 0:
        return chunk[1:], 0
    return b"", chunk[0]

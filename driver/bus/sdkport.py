"""The vendor SDKs' PortHandler, fixed by subclassing (`TimedPort`): both SDKs share one
port_handler.py design and its traps, each handled here (the reasons and the SDKs' own
issues: docs/design/sdk-ports.md):

- packet timeouts sized from the adapter's real latency timer (sysfs; a CDC-ACM adapter
  with none gets ACM_LATENCY_MS, any other unknown one the SDKs' 16 ms), with a warning
  and the fix when it is above 1 ms;
- a monotonic clock, not ``time.time()``;
- a reply that came is not a timeout: past the deadline we keep reading while input is
  waiting (`TimedPort.isPacketTimeout`), for at most LATE_READ_MAX_S;
- reads wait in the port (READ_WAIT_S), not in a busy loop that holds the GIL;
- ``clearPort()`` resets the input buffer (Feetech's drains the output instead);
- a packet goes out in one write(2) (`TimedPort.writePort`).

`open_port` is where the driver opens every port: it holds the port first
(`portlock`: another process holding it is refused before a byte is sent), and on
a real adapter the port is made exclusive (TIOCEXCL) while open. Not on a pty: the
simulator keeps its own descriptor on the slave open, so a client killed before it
could clear the flag would leave the simulator's port closed to everyone but root.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import time
from pathlib import Path

from serial import SerialException

from driver.bus import portlock
from driver.errors import BusError

try:
    import fcntl
    import termios
    PORT_ERRORS: tuple[type[BaseException], ...] = (OSError, termios.error)
except ImportError:  # Windows
    fcntl = termios = None
    PORT_ERRORS = (OSError,)

SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")
SDK_LATENCY_MS = 16.0  # what the SDKs assume: the FTDI default, kept for unknown adapters
ACM_LATENCY_MS = 1.0  # CDC-ACM: one USB frame (docs/design/sdk-ports.md)
# Margin on every reply timeout for the host's scheduling. A pty's far end is a
# simulator process on a possibly loaded machine, so it gets more.
SERIAL_SLACK_MS = 5.0
PTY_SLACK_MS = 25.0
# A read waits in select() for at most this long before the SDK's loop checks
# its packet timeout again, so this adds at most this much to a timeout.
READ_WAIT_S = 0.001
# Past its deadline a read goes on while input is waiting (the reply came, we were not
# run in time), for at most this long: longer than a busy host holds a process back.
LATE_READ_MAX_S = 0.5
# Baud rates worth naming when the SDK refuses one.
_COMMON_BAUDS = (9600, 19_200, 38_400, 57_600, 115_200, 250_000, 500_000, 1_000_000,
                 2_000_000, 3_000_000, 4_000_000)


def latency_timer_ms(port: str, sysfs: Path = SYSFS_USB_SERIAL) -> int | None:
    """The USB-serial latency timer of `port` in ms, or None where sysfs has none
    (a pty, a CDC-ACM adapter, not Linux)."""
    tty = Path(os.path.realpath(port)).name
    try:
        return int((sysfs / tty / "latency_timer").read_text().strip())
    except (OSError, ValueError):
        return None


def reply_latency_ms(port: str, timer_ms: int | None) -> float:
    """How long the adapter may hold a reply before the host sees it, for timeouts:
    0 on a pty, the latency timer where sysfs gives one (`timer_ms`), else
    ACM_LATENCY_MS for a CDC-ACM device and SDK_LATENCY_MS for anything else."""
    if is_pty(port):
        return 0.0
    if timer_ms is not None:
        return float(timer_ms)
    if Path(os.path.realpath(port)).name.startswith("ttyACM"):
        return ACM_LATENCY_MS
    return SDK_LATENCY_MS


def latency_advice(port: str, latency_ms: int | None, sysfs: Path = SYSFS_USB_SERIAL) -> str | None:
    """What to do about a slow latency timer, or None when it is fine or unknown."""
    if latency_ms is None or latency_ms <= 1:
        return None
    node = sysfs / Path(os.path.realpath(port)).name / "latency_timer"
    return (
        f"the USB latency timer of {port} is {latency_ms} ms, which delays every reply by up "
        f"to {latency_ms} ms; set it to 1 ms with `echo 1 | sudo tee {node}` (until unplugged), "
        "or for good with a udev rule such as "
        '`ACTION=="add", SUBSYSTEM=="usb-serial", DRIVER=="ftdi_sio", ATTR{latency_timer}="1"` '
        "in /etc/udev/rules.d/99-usb-serial-latency.rules"
    )


def is_pty(port: str) -> bool:
    return os.path.realpath(port).startswith("/dev/pts/")


class TimedPort:
    """Mixin over an SDK PortHandler (listed first): see the module docstring."""

    latency_ms: float = SDK_LATENCY_MS
    slack_ms: float = SERIAL_SLACK_MS
    exclusive_tty: bool = False  # TIOCEXCL while open (see the module docstring)
    hold: portlock.PortHold | None = None  # this process's hold on the port

    def setPacketTimeout(self, packet_length):
        self.packet_start_time = time.monotonic() * 1000.0  # getCurrentTime()
        self.packet_timeout = (self.tx_time_per_byte * packet_length
                               + 2.0 * self.latency_ms + self.slack_ms)

    def getCurrentTime(self):
        return time.monotonic() * 1000.0

    def isPacketTimeout(self):
        # Past the deadline with bytes waiting, the reply came: it is this host that did not
        # run us between the read and this check (on a busy machine, for 100 ms and more),
        # so keep reading. Bounded, so a line that never stops talking still times out.
        late_ms = self.getTimeSinceStart() - self.packet_timeout
        if self.packet_timeout and 0.0 < late_ms <= LATE_READ_MAX_S * 1000.0 and self.ser.in_waiting:
            return False
        return super().isPacketTimeout()

    def clearPort(self):
        # The SDKs clear the port before every request. A flush of an empty tty still takes
        # its buffer's lock and wakes its waiters, and often sleeps on the way: a context
        # switch a request. So input is flushed only when the tty holds some.
        if self.ser.in_waiting:
            self.ser.reset_input_buffer()

    def writePort(self, packet):
        # One write(2): with no write timeout set, pyserial follows every write with a
        # select() for writability, a second syscall (2.9 -> 0.9 us a packet, on a pty);
        # a packet fits the tty's buffer at once. What did not (a full buffer), and a port
        # not open (pyserial's error says so), go through pyserial's write.
        ser = self.ser
        data = bytes(packet)
        if not ser.is_open:
            return ser.write(data)
        try:
            sent = os.write(ser.fd, data)
        except BlockingIOError:
            sent = 0
        except OSError as exc:  # unplugged: as pyserial words it
            raise SerialException(f"write failed: {exc}") from exc
        if sent < len(data):
            sent += ser.write(data[sent:])
        return sent

    def setupPort(self, cflag_baud):
        ok = super().setupPort(cflag_baud)
        self.ser.timeout = READ_WAIT_S
        if self.exclusive_tty and termios is not None:
            fcntl.ioctl(self.ser.fileno(), termios.TIOCEXCL)
        return ok

    def closePort(self):
        # The flag is the tty's, not the descriptor's: left set, it would refuse this
        # process's own next open while its hold keeps the device open (scan, setup).
        if self.exclusive_tty and termios is not None and self.ser.is_open:
            with contextlib.suppress(OSError):  # a port gone is not exclusive any more
                fcntl.ioctl(self.ser.fileno(), termios.TIOCNXCL)
        super().closePort()



@functools.cache
def _timed(handler_class: type) -> type:
    return type(f"Timed{handler_class.__name__}", (TimedPort, handler_class), {})


def open_port(handler_class: type, path: str, baudrate: int, latency_ms: float, slack_ms: float,
              bus: str):
    """An open `handler_class` (an SDK PortHandler) on `path`, fixed as above and held by
    this process (`portlock.PortBusyError` if another holds it; close with `close_port`)."""
    port = _timed(handler_class)(path)
    port.latency_ms, port.slack_ms = latency_ms, slack_ms
    port.exclusive_tty = not is_pty(path)
    if port.getCFlagBaud(baudrate) <= 0:
        usable = ", ".join(str(b) for b in _COMMON_BAUDS if port.getCFlagBaud(b) > 0)
        raise BusError(f"the vendor SDK cannot drive {baudrate} baud; use one of {usable} "
                       "(set the servos and the profile's baudrate alike)", bus=bus)
    port.hold = portlock.acquire(path, bus)
    try:
        port.setBaudRate(baudrate)
        if port.ser is not None and port.ser.is_open:
            os.set_blocking(port.ser.fileno(), False)  # as pyserial opens it: read_packet relies on it
    except BaseException:
        close_port(port)
        raise
    return port


def close_port(port) -> None:
    """Close `port` and let go of this process's hold on it (safe to call twice)."""
    try:
        if port.is_open:
            port.closePort()
    finally:
        if port.hold is not None:
            port.hold.release()


def read_packet(port, length: int) -> bytes:
    """Up to `length` bytes, as soon as they are in (one read when they already are),
    or what came before the packet timeout the SDK's request armed."""
    ser = port.ser
    try:  # all in (a sync read waited for whole): one read, no select (the fd is non-blocking)
        data = os.read(ser.fileno(), length)
    except (OSError, ValueError):  # none yet, or a port gone: pyserial's read says which
        data = b""
    if len(data) == length:
        return data
    data += ser.read(length - len(data))  # waits up to READ_WAIT_S for more
    while len(data) < length and not port.isPacketTimeout():
        data += port.ser.read(length - len(data))
    return data


def drain(port, quiet_s: float, until_s: float = math.inf) -> tuple[bytes, bool]:
    """Drop what arrives until the line has been quiet for `quiet_s`, or until `until_s`
    (monotonic) at the latest: (the bytes dropped, whether it went quiet)."""
    dropped = bytearray()
    deadline = time.monotonic() + quiet_s
    while (now := time.monotonic()) < deadline:
        if now >= until_s:
            port.ser.reset_input_buffer()
            return bytes(dropped), False
        data = port.ser.read(port.ser.in_waiting or 1)  # waits up to READ_WAIT_S
        if data:
            dropped += data
            deadline = time.monotonic() + quiet_s
    port.ser.reset_input_buffer()
    return bytes(dropped), True


class PacketHandlerIO:
    """The unicast sends, a sync write and the GroupSyncWrite goal write, as every SDK-backed bus makes
    them: both SDKs' PacketHandler and GroupSyncWrite have the same camelCase API. A bus
    class puts this before `ServoBus` in its bases and sets `_ph`, `_goal_writer` (where
    it uses `_send_goals` from here), `COMM_SUCCESS` and `STATUS_BYTES`, the length of a
    status packet with no parameters, which arms the reply timeout after a send."""

    STATUS_BYTES: int

    def _send_read(self, servo_id: int, address: int, size: int) -> int:
        return self._ph.readTx(self._port, servo_id, address, size)

    def _send_write(self, servo_id: int, address: int, data: bytes) -> int:
        comm = self._ph.writeTxOnly(self._port, servo_id, address, len(data), list(data))
        if comm == self.COMM_SUCCESS:
            self._port.setPacketTimeout(self.STATUS_BYTES)
        return comm

    def _send_sync_write(self, address: int, size: int, values) -> None:
        param = [b for servo_id, data in values.items() for b in (servo_id, *data)]
        comm = self._ph.syncWriteTxOnly(self._port, address, size, param, len(param))
        if comm != self.COMM_SUCCESS:
            raise BusError(f"sync write at address {address} failed: {self._describe(comm)}",
                           bus=self.name)

    def _send_goals(self, goals) -> None:
        writer = self._goal_writer
        writer.clearParam()
        for servo_id, ticks in goals.items():
            writer.addParam(servo_id, list(self.table.encode("goal_position", ticks)))
        comm = writer.txPacket()
        if comm != self.COMM_SUCCESS:
            raise BusError(f"sync write of goal positions failed: {self._describe(comm)}",
                           bus=self.name)


class Protocol1Status:
    """`_rx_status` (the `transport.Wire` primitive) for the status packet Dynamixel
    Protocol 1.0 and Feetech frame alike: FF FF, id, length (error, parameters and
    checksum), error, parameters, checksum. A bus class puts this before `ServoBus` in
    its bases, beside `PacketHandlerIO`, whose `_ph` and `COMM_SUCCESS` it reads."""

    def _rx_status(self):
        packet, comm = self._ph.rxPacket(self._port)
        if comm != self.COMM_SUCCESS:
            return None, b"", 0, comm
        length = packet[3]
        return packet[2], bytes(packet[5:5 + length - 2]), packet[4], comm

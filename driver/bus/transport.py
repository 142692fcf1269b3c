"""`Transport`: one serial line of servos, below the servo-level `ServoBus`.

It owns the open port (the SDK's PortHandler), the line's lock, a port failure
that sticks (`PortError`), bounded and counted retries, reply matching, letting
the line go quiet after a timeout, and the split-phase sync read a `ServoBus`
has in flight (`PendingRead`). What the bytes mean (registers, models, torque,
feedback) is the `ServoBus`'s; how they are framed is its backend's, reached
through the `Wire` primitives the backend implements.

Traps of both SDKs' receive paths handled here:

- Neither GroupSyncRead is used: Feetech's ``isAvailable`` has its
  ``last_result`` check commented out, so after a failed read it serves the
  previous read's bytes as current (scservo_sdk group_sync_read.py), and both
  SDKs' ``rxPacket`` loops drop every reply that arrives after a silent servo's
  slot, while none checks a reply's length (DynamixelSDK PR #665). We send the
  SDK's SYNC_READ request and collect the status packets ourselves, by id, each
  checked for length (`collect_replies`).
- The same length check guards every unicast exchange: the SDKs' ``txRxPacket``
  takes the first status packet with the right id, so a late reply to an
  earlier request (a retry under load leaves one) is taken as this one's
  answer; a READ then returns a write's CRC bytes as data. We send with the
  SDK's ``*Tx`` calls and wait for the reply of the expected length, skipping
  (and counting) stale ones (`exchange`). A late reply of the *same* length
  cannot be told apart (no sequence numbers), so after a timeout the line is
  left to go quiet before the next request (`settle`).

A sync read's replies are waited for whole: the port is set to wake `select` only
once it holds all of them (`_WholeReplies`), rather than letting the SDK's receive
loop wake for every chunk the adapter delivers; `replies_in` waits so on several
lines at once (RigBus). One bus of 6 XL430 at 1 Mbps: 244 -> 172 µs of host CPU per
feedback read, 20 servos 544 -> 305 µs (wall time unchanged, load 9-11).

A sync read may be given a deadline (a running loop's stall budget): no retry of it,
nor the wait for the line to go quiet before one, runs past it (`time_for_a_try`); the
servos it leaves are reported missing (`PendingRead.unasked`: not asked again).

Not thread-safe by itself: callers hold `lock` around a sequence of calls (a
`ServoBus` does, around each of its operations).
"""

from __future__ import annotations

import contextlib
import math
import select
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

from driver.bus.sdkport import PORT_ERRORS, close_port, drain
from driver.errors import BusError, OutOfTimeError, PortError, ServoTimeoutError

try:
    import fcntl
    import termios
except ImportError:  # Windows: replies are waited for by each collect, as ever
    fcntl = termios = None

#: What replies (or requests) that fail their checksum say, as a diagnosis.
NOISE = ("corrupted replies (noise on the line?); check the cable and its connectors, keep "
         "it away from motor and power wires, or try a lower baud rate")

#: A sync read's replies: {id: (parameter bytes, error byte)}.
Replies = dict[int, tuple[bytes, int]]


class Wire(Protocol):
    """The framing primitives a backend implements over its vendor SDK (the SDK's
    camelCase API stays in the backend module)."""

    COMM_SUCCESS: int
    COMM_RX_TIMEOUT: int
    COMM_RX_CORRUPT: int
    STATUS_HEAD: bytes  # a status packet's first bytes, up to its sender's id
    ids: tuple[int, ...]  # the servos on the line

    def _send_read(self, servo_id: int, address: int, size: int) -> int: ...
    def _send_write(self, servo_id: int, address: int, data: bytes) -> int: ...
    def _sync_read_tx(self, start, size: int, ids: Sequence[int]) -> int: ...
    def _sync_read_rx(self, start, size: int, ids: Sequence[int], sent: int
                      ) -> tuple[Replies, int, int]: ...
    def _sync_reply_bytes(self, size: int, n_servos: int) -> int | None: ...
    def _rx_status(self) -> tuple[int, bytes, int, int]: ...
    def _packet_error(self, error: int) -> str: ...
    def _request_corrupted(self, error: int) -> bool: ...
    def _describe(self, comm: int) -> str: ...


@dataclass
class PendingRead:
    """A sync read sent by `Transport.begin_sync_read` whose replies are still coming in
    (`replies` None), or were collected (`replies`, `missing`)."""

    ids: tuple[int, ...]
    start: int | Mapping[int, int]  # one address, or each servo's own
    size: int
    sent: int | None  # the request's comm result; None: nothing was sent (no ids)
    replies: Replies | None = None
    missing: tuple[int, ...] = ()
    # The bytes its replies take when every servo answers unasked; None where they do
    # not all come unasked (reads in turn), so nothing can wait for them as bytes.
    reply_bytes: int | None = None
    awaited: bool = False  # its replies were waited for whole (`replies_in`)
    # No retry of it starts that could not end by then (a running loop's stall budget).
    deadline_s: float = math.inf
    cut: bool = False  # the deadline cut its retries short
    unasked: tuple[int, ...] = ()  # missing servos the deadline left no retry for

    @property
    def collected(self) -> bool:
        return self.replies is not None


class Transport:
    """One serial line: request/reply exchanges with retries, sync reads by id, and a
    port failure that sticks. `wire` frames the packets (the backend); `name` is the
    bus's, for messages; `retries` is how many more tries a failed exchange gets."""

    def __init__(self, wire: Wire, name: str, port_path: str, retries: int):
        self.wire = wire
        self.name = name
        self.port_path = port_path
        self.retries = retries
        self.lock = threading.RLock()
        self.counts: Counter[str] = Counter()  # the BusStats fields, since connect
        self.port = None  # the SDK PortHandler, once open
        self.closed = False
        self.broken: PortError | None = None
        self.quiet_s = 0.0  # silence that says no late reply is still coming; set at connect
        self.pending: PendingRead | None = None
        self._late_reply_possible = False
        # Whether that is because a reply timed out (not a blind write), and the servos whose
        # replies `settle` then found arriving late, since `late` was cleared.
        self._timed_out = False
        self.late: set[int] = set()
        # While a read with a deadline is collected, its deadline (`time_for_a_try`).
        self.deadline_s = math.inf

    # ----------------------------------------------------------------- the port

    def close(self) -> None:
        self.closed = True
        if self.port is not None:
            with contextlib.suppress(*PORT_ERRORS):  # a vanished port is closed enough
                close_port(self.port)

    def require_open(self) -> None:
        if self.broken is not None:
            raise self.broken
        if self.closed or self.port is None:
            raise BusError("this bus was closed; open a new one" if self.closed
                           else "not connected; call connect() first", bus=self.name)

    def guard(self, fn: Callable, *args):
        """Run one SDK call; a serial-port failure becomes a PortError that sticks."""
        try:
            return fn(*args)
        except PORT_ERRORS as exc:
            if isinstance(exc, BusError):
                raise
            self.broken = PortError(
                f"port {self.port_path!r} failed ({exc}); the USB adapter was unplugged or the "
                "simulator stopped. Check the cable, then reconnect", bus=self.name)
            raise self.broken from exc
        finally:
            if self.port is not None:
                self.port.is_using = False  # the SDKs leave it set when an exception escapes

    def settle(self) -> None:
        """After a reply timed out it may still come, and would be taken for the answer to
        the next request of the same length (same id, same register size: the protocols
        carry no sequence number). So before that request, let the line go quiet; by
        `deadline_s` at the latest, else the line is still not to be used."""
        if self._late_reply_possible:
            dropped, quiet = self.guard(drain, self.port, self.quiet_s, self.deadline_s)
            self._late_reply_possible = not quiet
            if dropped:
                self.counts["stale"] += 1
                # Replies that came after their timeout: the first one's sender was late;
                # those after it may only have waited behind it (a sync read's chain, or
                # retries sent while its late replies were still to come).
                sender = self._first_sender(dropped) if self._timed_out else None
                if sender is not None:
                    self.late.add(sender)

    def _first_sender(self, data: bytes) -> int | None:
        """The first servo on the line whose status packet is in `data` (a Fast Sync Read's
        combined packet comes from the broadcast id, no servo's)."""
        head, ids = self.wire.STATUS_HEAD, self.wire.ids
        at = data.find(head)
        while 0 <= at < len(data) - len(head):
            if data[at + len(head)] in ids:
                return data[at + len(head)]
            at = data.find(head, at + 1)
        return None

    def time_for_a_try(self) -> bool:
        """Whether one more try (letting the line go quiet first, if it must, then a reply
        timeout) can end by `deadline_s` (its wire time aside)."""
        if self.deadline_s == math.inf:
            return True
        need_s = self.quiet_s * (2 if self._late_reply_possible else 1)
        return time.monotonic() + need_s <= self.deadline_s

    # ----------------------------------------------------------------- unicast

    def transact(self, what: str, servo_id: int, op: Callable, attempts: int | None = None,
                 retrying: bool = False):
        """One request/reply with up to `retries` retries; returns (value, error byte).
        `op` sends and takes the reply: (value, comm result, error byte). `retrying`: the
        first attempt is already a retry (of a failed sync read). A retry that could not
        end by `deadline_s` is not made: OutOfTimeError."""
        wire = self.wire
        self.require_open()
        self.collect_pending()
        attempts = self.retries + 1 if attempts is None else attempts
        comm = wire.COMM_RX_TIMEOUT
        for attempt in range(attempts):
            if attempt or retrying:
                if not self.time_for_a_try():
                    raise OutOfTimeError(f"no time left for another try of {what}",
                                         bus=self.name, servo_id=servo_id, tries=attempt)
                self.counts["retries"] += 1
            self.counts["transactions"] += 1
            self.settle()
            if self._late_reply_possible:  # not quiet by the deadline
                raise OutOfTimeError(f"the line did not go quiet in time for {what}",
                                     bus=self.name, servo_id=servo_id, tries=attempt)
            value, comm, error = self.guard(op)
            if comm == wire.COMM_RX_TIMEOUT:
                self._late_reply_possible = self._timed_out = True
            if comm == wire.COMM_SUCCESS:
                if wire._request_corrupted(error):
                    # The request reached the servo damaged and was not obeyed: another try.
                    self.counts["corrupt"] += 1
                    comm = wire.COMM_RX_CORRUPT
                    continue
                refused = wire._packet_error(error)
                if refused:
                    raise BusError(f"{what} refused: {refused}", bus=self.name, servo_id=servo_id)
                return value, error
            self.counts["timeouts" if comm == wire.COMM_RX_TIMEOUT else "corrupt"] += 1
        if comm == wire.COMM_RX_TIMEOUT:
            raise ServoTimeoutError(
                f"no reply to {what} after {attempts} tries; check its power and cable, and "
                "that its id and baud rate match the profile", bus=self.name, servo_id=servo_id)
        if comm == wire.COMM_RX_CORRUPT:
            raise BusError(f"{what} failed after {attempts} tries: {NOISE}", bus=self.name,
                           servo_id=servo_id)
        raise BusError(f"{what} failed after {attempts} tries: {wire._describe(comm)}",
                       bus=self.name, servo_id=servo_id)

    def exchange(self, comm: int, servo_id: int, n_params: int) -> tuple[bytes, int, int]:
        """After a request went out (`comm`): its reply, the first status packet from
        `servo_id` with `n_params` parameter bytes, as (params, comm, error byte)."""
        success = self.wire.COMM_SUCCESS
        while comm == success:
            sender, data, error, comm = self.wire._rx_status()
            if comm != success:
                break
            if sender == servo_id and len(data) == n_params:
                return data, comm, error
            self.counts["stale"] += 1
        return b"", comm, 0

    def read(self, servo_id: int, address: int, size: int) -> tuple[bytes, int, int]:
        """One READ attempt: (data, comm, error byte), for `transact`."""
        return self.exchange(self.wire._send_read(servo_id, address, size), servo_id, size)

    def write(self, servo_id: int, address: int, data: bytes) -> tuple[bytes, int, int]:
        """One WRITE attempt, its reply awaited: (b"", comm, error byte), for `transact`."""
        return self.exchange(self.wire._send_write(servo_id, address, data), servo_id, 0)

    def write_blind(self, servo_id: int, address: int, data: bytes) -> None:
        """A WRITE that expects no reply; should one come after all, the next request lets
        the line go quiet first."""
        self.require_open()
        self.collect_pending()
        self.settle()
        self.counts["transactions"] += 1
        self.guard(self.wire._send_write, servo_id, address, data)
        self._late_reply_possible, self._timed_out = True, False

    # ----------------------------------------------------------------- sync reads

    def sync_read(self, start, size: int, ids: Sequence[int]) -> tuple[Replies, tuple[int, ...]]:
        """(replies {id: (data, error byte)}, missing ids) of one SYNC_READ at `start`
        (an address, or each servo's own). Servos it missed get their `retries` as
        unicast reads: in a sync read each servo waits for the one before it, so a
        silent servo also silences those after it, and only a unicast read tells them
        apart."""
        if not ids:
            return {}, ()
        pending = self.begin_sync_read(start, size, ids)
        self.pending = None
        return self._collect(pending)

    def begin_sync_read(self, start, size: int, ids: Sequence[int],
                        deadline_s: float = math.inf) -> PendingRead:
        """Send a SYNC_READ request and leave its replies coming in, as `pending`: any
        other request on the line first collects them (`collect_pending`). No retry of
        it starts that could not end by `deadline_s`; a line that has not gone quiet by
        then is not asked at all (every servo missing, none asked)."""
        self.require_open()
        self.collect_pending()
        ids = tuple(ids)
        if not ids:
            self.pending = PendingRead(ids, start, size, None, {}, ())
            return self.pending
        if self._late_reply_possible:
            self.deadline_s = deadline_s
            try:
                self.settle()
            finally:
                self.deadline_s = math.inf
        self.late.clear()
        if self._late_reply_possible:  # still not quiet at the deadline
            self.pending = PendingRead(ids, start, size, None, {}, ids, deadline_s=deadline_s,
                                       cut=True, unasked=ids)
            return self.pending
        self.pending = PendingRead(ids, start, size,
                                   self.guard(self.wire._sync_read_tx, start, size, ids),
                                   reply_bytes=self.wire._sync_reply_bytes(size, len(ids)),
                                   deadline_s=deadline_s)
        return self.pending

    @property
    def in_flight(self) -> bool:
        """Whether a sync read's replies are still to be collected."""
        pending = self.pending
        return pending is not None and pending.replies is None  # not pending.collected

    def collect_pending(self) -> None:
        """Take in the replies of the sync read in flight, if one is."""
        pending = self.pending
        if pending is not None and pending.replies is None:  # not pending.collected
            self.pending = None  # a failure below leaves nothing half-collected
            pending.replies, pending.missing = self._collect(pending)
            self.pending = pending

    def take_pending(self) -> PendingRead | None:
        """The sync read `begin_sync_read` sent, its replies collected; None if none is."""
        self.collect_pending()
        pending, self.pending = self.pending, None
        return pending

    def _collect(self, pending: PendingRead) -> tuple[Replies, tuple[int, ...]]:
        """(replies, missing) of `pending`, its missed servos retried as far as its
        deadline allows (`cut`, `unasked` set on it when that was not all the way)."""
        if not pending.awaited:  # asleep until they are all in (or time is up)
            for _ in _whole([(self, pending)]):
                pass
        self.deadline_s = pending.deadline_s
        try:
            return self._collect_by(pending)
        finally:
            self.deadline_s = math.inf

    def _collect_by(self, pending: PendingRead) -> tuple[Replies, tuple[int, ...]]:
        start, size, ids = pending.start, pending.size, pending.ids
        got, timeouts, corrupt = self.guard(self.wire._sync_read_rx, start, size, ids,
                                            pending.sent)
        if timeouts:
            self._late_reply_possible = self._timed_out = True
        self.counts["sync_reads"] += 1
        if not timeouts and not corrupt and len(got) == len(ids):
            return got, ()  # every servo answered: the tick's usual case
        self.counts["timeouts"] += timeouts
        self.counts["corrupt"] += corrupt
        missing, unasked = [], []
        # The first servo the sync read missed held up the chain: if it answers now, it
        # was late (the others after it only waited for it).
        first_missed = next((i for i in ids if i not in got), None)
        for servo_id in ids:
            if servo_id in got:
                continue
            if pending.cut:  # out of time: the rest are not asked again
                missing.append(servo_id)
                unasked.append(servo_id)
                continue
            address = start if isinstance(start, int) else start[servo_id]
            try:
                data, error = self.transact("read", servo_id,
                                            lambda i=servo_id, a=address: self.read(i, a, size),
                                            attempts=self.retries, retrying=True)
            except PortError:
                raise
            except OutOfTimeError as exc:
                pending.cut = True
                missing.append(servo_id)
                if not exc.tries:
                    unasked.append(servo_id)
                continue
            except BusError:  # silent, or only corrupt replies: reported with the others
                missing.append(servo_id)
                continue
            got[servo_id] = (data, error)
        if first_missed is not None and first_missed in got:
            self.late.add(first_missed)
        pending.unasked = tuple(unasked)
        return got, tuple(missing)

    def collect_replies(self, size: int, ids: Sequence[int], sent: int
                        ) -> tuple[Replies, int, int]:
        """The replies to one SYNC_READ the SDK sent (`sent`: its comm result), taken as
        they come, by id, each checked for length (see the module docstring):
        (replies, timeouts, corrupt)."""
        wire = self.wire
        if sent != wire.COMM_SUCCESS:
            return {}, len(ids), 0
        got: Replies = {}
        wanted = set(ids)
        corrupt = 0
        while wanted:
            servo_id, data, error, comm = wire._rx_status()
            if comm == wire.COMM_RX_TIMEOUT:
                break
            if comm != wire.COMM_SUCCESS:
                corrupt += 1
                continue
            if servo_id not in wanted or len(data) != size:
                self.counts["stale"] += 1
                continue
            got[servo_id] = (data, error)
            wanted.discard(servo_id)
        return got, len(wanted), corrupt


def replies_in(links: Iterable[Transport]) -> Iterator[Transport]:
    """Each of `links` with a sync read in flight, as soon as its replies are all in:
    collecting it then takes no waiting. One thread waits on every port at once, in one
    `select`, woken only when a port holds all its replies (see `_WholeReplies`), when
    its reply timeout has passed, or, first, at once for a read whose replies cannot be
    counted (in turn) or a port that cannot be waited on (no termios, a dead port): its
    collect then waits as it always does. Links with nothing in flight are skipped."""
    reads = [(link, link.pending) for link in links if link.in_flight]
    return (link for link, _ in _whole(reads))


def _whole(reads: Iterable[tuple[Transport, PendingRead]]
           ) -> Iterator[tuple[Transport, PendingRead]]:
    """`replies_in` for (link, its read in flight) pairs; each read yielded is marked
    `awaited`, so its collect does not wait again."""
    waits: dict[int, tuple[Transport, PendingRead, float]] = {}
    with _WholeReplies() as whole:
        for link, pending in reads:
            fd = None
            if (not pending.awaited and pending.reply_bytes
                    and pending.sent == link.wire.COMM_SUCCESS):
                fd = whole.watch(link.port, pending.reply_bytes)
            if fd is None:
                pending.awaited = True
                yield link, pending
            else:
                port = link.port
                deadline_s = (port.packet_start_time + port.packet_timeout) / 1000.0
                waits[fd] = (link, pending, deadline_s)
        while waits:
            now_s = time.monotonic()
            due = [fd for fd, (*_, deadline_s) in waits.items() if deadline_s <= now_s]
            if not due:
                timeout_s = min(deadline_s for *_, deadline_s in waits.values()) - now_s
                try:
                    due = select.select(list(waits), [], [], timeout_s)[0]
                except (OSError, ValueError):  # a port closed under us: its collect says so
                    due = list(waits)
            for fd in due:
                link, pending, _ = waits.pop(fd)
                whole.release(fd)
                pending.awaited = True
                yield link, pending


class _WholeReplies:
    """Makes `select` wake for a port only once it holds a given number of bytes.

    A tty in non-canonical mode with VTIME 0 reports itself readable to select/poll only
    when VMIN bytes are waiting (Linux n_tty: `input_available_p`), while a read still
    returns what is there (the SDKs' ports are non-blocking). Without it a wait would wake
    for every chunk the adapter delivers (the simulator writes each servo's reply as its
    last byte would arrive; a USB adapter each USB frame), and with several buses each
    wake-up is a turn of Python taken from the others. VMIN is one byte (cc_t), so a
    longer reply wakes the wait at 255 and its collect takes the rest. `release` puts a
    port's VMIN back before its collect reads it: the SDKs' reads need it as pyserial set
    it; leaving the `with` block releases every port still watched."""

    def __init__(self):
        self._saved: dict[int, bytearray | list] = {}

    def __enter__(self) -> _WholeReplies:
        return self

    def __exit__(self, *exc_info) -> None:
        for fd in list(self._saved):
            self.release(fd)

    def watch(self, port, n_bytes: int) -> int | None:
        """The fd of `port` (an SDK PortHandler) set to wake at `n_bytes`; None if it cannot
        be (no termios here, a port not open, or settings pyserial did not make)."""
        if termios is None:
            return None
        try:
            fd = port.ser.fileno()
            settings = _tty_settings(fd)
            if type(settings) is bytearray:  # the kernel's struct termios
                vmin, vtime = settings[_CC_AT + termios.VMIN], settings[_CC_AT + termios.VTIME]
            else:
                vmin, vtime = (c if isinstance(c, int) else c[0] for c in (
                    settings[6][termios.VMIN], settings[6][termios.VTIME]))
            if vtime != 0 or vmin > 1:
                return None
            _set_tty(fd, _tty_with_cc(settings, termios.VMIN, min(n_bytes, 255)))
        except (*PORT_ERRORS, AttributeError, ValueError):
            return None
        self._saved[fd] = settings
        return fd

    def release(self, fd: int) -> None:
        saved = self._saved.pop(fd, None)
        if saved is not None:
            try:
                _set_tty(fd, saved)
            except PORT_ERRORS:  # a dead port: its collect says so
                return


# A port's tty settings, for `_WholeReplies`, as the kernel's own struct termios (ioctl
# TCGETS / TCSETS: one system call each) where its layout is the one checked below, else
# as the termios module's list (its tcsetattr costs three: it reads the settings first,
# and the C library reads them back after). Both set them at once (TCSANOW).
_CC_AT = 17  # c_cc's offset in the kernel's struct termios: four flag words, then c_line
_RAW_BYTES = 64  # room for the kernel's struct termios (36 bytes on x86 and arm)
_raw_layout: bool | None = None  # whether the kernel's struct is as `_CC_AT` says


def _tty_settings(fd: int) -> bytearray | list:
    global _raw_layout
    if _raw_layout is None and not hasattr(termios, "TCSETS"):  # not Linux
        _raw_layout = False
    if _raw_layout is None:  # once: the kernel struct checked against the termios module's
        attributes = termios.tcgetattr(fd)
        raw = fcntl.ioctl(fd, termios.TCGETS, bytes(_RAW_BYTES))
        cc = [c if isinstance(c, int) else c[0] for c in attributes[6]][:termios.VEOL2 + 1]
        _raw_layout = (list(struct.unpack("=4I", raw[:16])) == attributes[:4]
                       and list(raw[_CC_AT:_CC_AT + len(cc)]) == cc)
    if _raw_layout:  # read in place (a bytes argument would be copied, after an error)
        fcntl.ioctl(fd, termios.TCGETS, raw := bytearray(_RAW_BYTES))
        return raw
    return termios.tcgetattr(fd)


def _tty_with_cc(settings: bytearray | list, index: int, value: int) -> bytearray | list:
    if type(settings) is bytearray:
        changed = bytearray(settings)
        changed[_CC_AT + index] = value
        return changed
    cc = settings[6]
    return [*settings[:6], [*cc[:index], value, *cc[index + 1:]]]


def _set_tty(fd: int, settings: bytearray | list) -> None:
    if type(settings) is bytearray:
        fcntl.ioctl(fd, termios.TCSETS, settings)
    else:
        termios.tcsetattr(fd, termios.TCSANOW, settings)


class RecordedRequests:
    """SDK requests built once and replayed: the SDKs build every packet anew in Python
    (a 256-entry CRC table made on each call, a 1 KiB stuffing buffer, byte lists),
    about 45 µs of a sync read's 76 µs send (load 6; the rest is the port's write).
    A request the live loop sends every tick is the same bytes every tick, so the SDK
    builds it once against `_Recorder`, which keeps what it would write and the reply
    length it would arm the timeout with, and each send replays that on the real port
    exactly as the SDK's ``txPacket`` does (busy check, clear, write, then the timeout).
    `comm` holds the backend SDK's (success, port busy, transmit failed) codes."""

    MAX_KEPT = 64  # a caller making up new id sets every call gains nothing from keeping them

    def __init__(self, comm: tuple[int, int, int]):
        self._success, self._busy, self._failed = comm
        self._kept: dict[object, tuple[bytes, int]] = {}

    def send(self, port, key, build: Callable[[object], int]) -> int:
        """Send the request `build(port)` sends (an SDK ``*Tx`` call), `key` naming it."""
        kept = self._kept.get(key)
        if kept is None:
            recorder = _Recorder()
            if build(recorder) != self._success or recorder.reply_length is None:
                return build(port)  # not recordable: sent as the SDK sends it
            kept = (recorder.packet, recorder.reply_length)
            if len(self._kept) < self.MAX_KEPT:
                self._kept[key] = kept
        packet, reply_length = kept
        if port.is_using:
            return self._busy
        port.is_using = True
        port.clearPort()
        if port.writePort(packet) != len(packet):
            port.is_using = False
            return self._failed
        port.setPacketTimeout(reply_length)
        return self._success


class _Recorder:
    """What an SDK request call writes to its PortHandler, and the timeout it arms."""

    is_using = False

    def __init__(self):
        self.packet = b""
        self.reply_length: int | None = None

    def clearPort(self) -> None:
        pass

    def writePort(self, packet) -> int:
        self.packet = bytes(packet)
        return len(self.packet)

    def setPacketTimeout(self, packet_length) -> None:
        self.reply_length = packet_length

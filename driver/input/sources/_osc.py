"""The OSC receiver the ``osc`` sources share: one UDP socket per HOST:PORT, whatever the
number of layers it drives, read by the loop's polls and, when they do not, by its own
thread.

Each datagram is parsed (python-osc's types and messages; bundles walked here, for their
timetags) into, per source (`Inbox`), the newest target cursor per axis, the actions that
came since the source last collected them and whether an e-stop came. The loop's poll
handles what the socket holds itself (at most `POLL_DRAINS`), then takes those under a
lock: it never waits on the socket or on the thread. While the polls keep the socket
empty, the thread leaves it to them, so a datagram is taken by the first poll after it
arrives (a thread that had taken it off the socket could not parse it before the loop
gave up the interpreter: the tick after); when they stop or fall behind for
`HANDOFF_S`, the thread reads it, so a backlog never builds up and an e-stop never waits.

Addresses (``<layer>`` is a KEYS file's stem, `driver.session.layer_name`):

- ``/spatialkey/cursor fff``, ``/spatialkey/<layer>/cursor fff``: the cursor in cursor
  units (the first source attached, the run's first OSC layer, has the plain one);
- ``/spatialkey/axis/x f`` (``y``, ``z``; ``/spatialkey/<layer>/axis/x``): one fader,
  0..1 across the box;
- ``/spatialkey/action/<name>`` (`driver.input.mapping.ACTIONS`): fires with no argument
  or a non-zero one (a pad's press; its release, 0, does nothing);
- ``/spatialkey/estop``: always honoured, whatever its arguments or its bundle's time.

A bundle timed in the future runs at its time (at the first poll after it); one timed in
the past, or "immediately", at once. Nothing a sender does raises here: a datagram from a
sender not allowed, one too large, one that does not parse, an unknown address, wrong
argument types or counts, NaN or infinities, a time too far ahead or too many waiting
are each counted in `stats` under their kind (`PROBLEMS`), and the first of each kind is
kept in `first` for the source to report once.
"""

from __future__ import annotations

import heapq
import ipaddress
import math
import os
import select
import socket
import struct
import threading
import time
from collections.abc import Iterable

from driver.errors import InputError
from driver.input.mapping import ACTIONS

PREFIX = "/spatialkey"
ESTOP = f"{PREFIX}/estop"
#: Larger datagrams are dropped: a control message is tens of bytes.
MAX_DATAGRAM = 8192
#: Bundles nested deeper than this are refused (the spec allows any depth; no sender needs it).
MAX_DEPTH = 8
#: A bundle timed further ahead than this is dropped: a wrong clock, not a cue.
MAX_AHEAD_S = 60.0
#: Timed messages waiting at most; more are dropped.
MAX_WAITING = 4096
#: Datagrams a poll handles itself at most (the thread takes the rest).
POLL_DRAINS = 16
#: The thread reads the socket only when no poll has emptied it for this long (a loop at
#: 50 Hz or more keeps it to them).
HANDOFF_S = 0.025
#: Actions kept between two polls at most (a flood of presses is not a performer).
MAX_ACTIONS = 64
_NUMBER_TAGS = frozenset("ifdh")
_GET: dict = {}  # tag → python-osc's reader of it, filled at the first receiver
#: Each numeric tag's layout, as python-osc's readers unpack it (big-endian).
_STRUCT = {"i": "i", "f": "f", "d": "d", "h": "q"}
#: Message heads (address and type tags) a receiver remembers the layout of at most.
MAX_LAYOUTS = 64

#: Each kind of bad input, counted in `stats`, and what its report says.
PROBLEMS = {
    "denied": "a datagram from a sender not in [input.osc] allow",
    "oversized": f"a datagram over {MAX_DATAGRAM} bytes",
    "malformed": "a datagram that is no OSC message or bundle",
    "unknown": "a message to an address spatialkey does not have",
    "type": "a message with wrong argument types or count",
    "nonfinite": "a message with a NaN or infinite argument",
    "too_far": f"a bundle timed over {MAX_AHEAD_S:g} s ahead",
    "overflow": f"a timed message over {MAX_WAITING} waiting",
}


class Inbox:
    """What one source is owed since it last collected (guarded by the receiver's lock)."""

    def __init__(self, lo: Iterable[float], hi: Iterable[float]):
        self.lo, self.hi = tuple(lo), tuple(hi)
        self.target: list[float | None] = [None, None, None]
        self.fresh = False
        self.actions: list[str] = []
        self.estops = 0


class OscReceiver:
    """A UDP socket bound to (host, port), read by a daemon thread until `close`."""

    def __init__(self, host: str, port: int, allow: Iterable[str] | None = None):
        from pythonosc.parsing import osc_types

        _GET.update(i=osc_types.get_int, f=osc_types.get_float, d=osc_types.get_double,
                    h=osc_types.get_int64)
        self.host = host
        self.allow = None if allow is None else frozenset(_normal(a) for a in allow)
        self.stats: dict = {"reports": 0, "datagrams": 0, "skipped": 0, "ignored": 0,
                            "stale": 0, "estops": 0, "last_error": "",
                            **dict.fromkeys(PROBLEMS, 0)}
        self.first: dict[str, str] = {}
        self.reported: set[str] = set()  # the kinds of `first` a source has reported
        self._lock = threading.Lock()  # the inboxes and the timed messages
        self._reading = threading.Lock()  # the socket: the thread's, or a poll's if free
        self._routes: dict[str, tuple[Inbox, str, int | str]] = {}
        # A routed message's head (address and numeric type tags, as sent) → its address
        # and its arguments' layout: a sender repeats the same few heads, and python-osc
        # reads a string a byte at a time in Python.
        self._layouts: dict[bytes, tuple[str, struct.Struct]] = {}
        self._inboxes: list[Inbox] = []
        self._waiting: list[tuple[float, int, str, tuple]] = []  # (due, seq, address, args)
        self._seq = 0
        try:
            family = socket.AF_INET6 if ":" in host else socket.AF_INET
            self._sock = socket.socket(family, socket.SOCK_DGRAM)
        except OSError as exc:
            raise InputError(f"osc: cannot open a UDP socket ({exc.strerror})") from exc
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self._sock.bind((host, port))
        except (OSError, OverflowError) as exc:
            self._sock.close()
            why = getattr(exc, "strerror", None) or str(exc)
            raise InputError(f"osc: cannot listen on udp {host}:{port} ({why}); give another "
                             "port (--input osc:9001) or a host of this machine "
                             "(--input osc:0.0.0.0:9000)") from exc
        self._sock.setblocking(False)
        self.port = self._sock.getsockname()[1]
        self._wake_r, self._wake_w = os.pipe()
        self.users = 0
        self._thread = threading.Thread(target=self._run, name=f"osc-{self.port}", daemon=True)
        self._thread.start()

    # -- the sources' side ---------------------------------------------------------------

    def attach(self, layers: Iterable[str], lo, hi) -> Inbox:
        """A new source's inbox: the layers' addresses, and the plain ones if it is the
        first; the first also takes the actions."""
        inbox = Inbox(lo, hi)
        with self._lock:
            names = [f"{PREFIX}/{n}" for n in layers]
            if not self._inboxes:
                names.insert(0, PREFIX)
                for action in ACTIONS:
                    self._routes[f"{PREFIX}/action/{action}"] = (inbox, "action", action)
            for base in names:
                self._routes.setdefault(f"{base}/cursor", (inbox, "cursor", 0))
                for i, letter in enumerate("xyz"):
                    self._routes.setdefault(f"{base}/axis/{letter}", (inbox, "axis", i))
            self._inboxes.append(inbox)
            self.users += 1
        return inbox

    def collect(self, inbox: Inbox) -> tuple[list[float | None] | None, tuple[str, ...], int]:
        """(the newest target per axis, or None if none came; the actions since the last
        collect; e-stops in all), running the timed messages now due first."""
        # What came since the last poll, unless the thread is reading (the poll must not
        # wait for it); emptying the socket keeps the thread off it.
        if self._reading.acquire(blocking=False):
            try:
                if self._drain(POLL_DRAINS):
                    self._kept_up_s = time.monotonic()
            finally:
                self._reading.release()
        with self._lock:
            if self._waiting and self._waiting[0][0] <= time.monotonic():
                self._run_due(time.monotonic())
            target = None
            if inbox.fresh:
                target, inbox.target, inbox.fresh = inbox.target, [None, None, None], False
            actions: tuple[str, ...] = ()
            if inbox.actions:
                actions, inbox.actions = tuple(inbox.actions), []
            return target, actions, self._estops

    _estops = 0
    _kept_up_s = -math.inf  # when a poll last emptied the socket

    def close(self) -> None:
        """Stop the thread and close the socket (idempotent)."""
        if self._wake_w < 0:
            return
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=2.0)
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)
        self._wake_r = self._wake_w = -1
        self._sock.close()

    # -- the thread's side ---------------------------------------------------------------

    def _run(self) -> None:
        while True:
            try:
                ready, _, _ = select.select([self._sock.fileno(), self._wake_r], [], [])
            except (OSError, ValueError):  # closed under it
                return
            if self._wake_r in ready:
                return
            left_s = self._kept_up_s + HANDOFF_S - time.monotonic()
            if left_s > 0:  # the polls keep up: the next one takes it, in its own tick
                try:
                    if select.select([self._wake_r], [], [], left_s)[0]:
                        return
                except (OSError, ValueError):
                    return
                continue
            with self._reading:
                self._drain(None)

    def _drain(self, most: int | None) -> bool:
        """Handle the datagrams waiting on the socket (at most `most`); `_reading` held.
        Whether it left the socket empty."""
        n = 0
        while most is None or n < most:
            try:
                data, sender = self._sock.recvfrom(MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:  # an ICMP error left on the socket, say: not the show's end
                return True
            n += 1
            try:
                self.handle(data, sender[0])
            except Exception as exc:
                self._problem("malformed", f"{type(exc).__name__}: {exc}")
        return False

    def handle(self, data: bytes, sender: str) -> None:
        """One datagram from `sender` (an IP address)."""
        self.stats["datagrams"] += 1
        if self.allow is not None and _normal(sender) not in self.allow:
            return self._problem("denied", f"from {sender}")
        if len(data) > MAX_DATAGRAM:
            return self._problem("oversized", f"{len(data)}+ bytes from {sender}")
        now_s, wall_s = time.monotonic(), time.time()
        messages: list[tuple[float, bytes]] = []
        try:
            _walk(data, 0, 0.0, messages, self._estop)
        except _Malformed as exc:
            return self._problem("malformed", f"from {sender}: {exc}")
        parsed = [(tag_s, *self._parse(dgram)) for tag_s, dgram in messages]
        with self._lock:  # parsed first: the loop's poll never waits on a parse
            for tag_s, address, args in parsed:
                if address is None:
                    continue
                ahead_s = tag_s - wall_s if tag_s else 0.0
                if ahead_s <= 0.0:
                    self._apply(address, args)
                elif ahead_s > MAX_AHEAD_S:
                    self._problem("too_far", f"{address} timed {ahead_s:.0f} s ahead")
                elif len(self._waiting) >= MAX_WAITING:
                    self._problem("overflow", address)
                else:
                    self._seq += 1
                    heapq.heappush(self._waiting, (now_s + ahead_s, self._seq, address, args))

    def _estop(self) -> None:
        self._estops += 1
        self.stats["estops"] += 1

    def _parse(self, dgram: bytes) -> tuple[str | None, tuple]:
        """(address, numeric arguments) of a routed message, or (None, ()) counted."""
        # A head seen before: its arguments unpacked in one go. Anything else (a new
        # head, a length that does not fit it) is read as below, which says what is wrong.
        end = dgram.find(0)
        if end > 0:
            tags_at = (end + 4) & ~3
            end = dgram.find(0, tags_at)
            if end > 0:
                args_at = (end + 4) & ~3
                known = self._layouts.get(dgram[:args_at])
                if known is not None and len(dgram) == args_at + known[1].size:
                    return known[0], known[1].unpack_from(dgram, args_at)
        from pythonosc.parsing import osc_types

        try:
            address, index = osc_types.get_string(dgram, 0)
            tags, index = (osc_types.get_string(dgram, index) if index < len(dgram)
                           else (",", index))
        except Exception as exc:
            self._problem("malformed", f"a message: {exc}")
            return None, ()
        if address == ESTOP:
            return None, ()  # honoured while walking the datagram
        if address not in self._routes:
            self._problem("unknown", address[:80])
            return None, ()
        if not tags.startswith(",") or not set(tags[1:]) <= _NUMBER_TAGS | {"T", "F"}:
            self._problem("type", f"{address} {tags[:16]!r}: numbers only")
            return None, ()
        args_at = index
        try:  # python-osc's readers, one per numeric tag
            params: list = []
            for tag in tags[1:]:
                if tag in "TF":
                    params.append(tag == "T")
                else:
                    value, index = _GET[tag](dgram, index)
                    params.append(value)
        except Exception as exc:
            self._problem("malformed", f"{address}: {exc}")
            return None, ()
        if index != len(dgram):
            self._problem("malformed", f"{address}: {len(dgram) - index} bytes past its "
                                       "arguments")
            return None, ()
        if len(self._layouts) < MAX_LAYOUTS and "T" not in tags and "F" not in tags:
            layout = struct.Struct(">" + "".join(_STRUCT[t] for t in tags[1:]))
            self._layouts[dgram[:args_at]] = (address, layout)
        return address, tuple(params)

    def _apply(self, address: str, args: tuple) -> None:
        """Run one parsed message now (the lock held)."""
        inbox, op, which = self._routes[address]
        if op == "action":
            if len(args) > 1 or (args and not _is_number(args[0])):
                return self._problem("type", f"{address}: no argument, or one number")
            if args and not math.isfinite(args[0]):
                return self._problem("nonfinite", address)
            if not args or args[0]:
                self.stats["reports"] += 1
                if len(inbox.actions) < MAX_ACTIONS:
                    inbox.actions.append(str(which))
            return None
        want = 3 if op == "cursor" else 1
        if len(args) != want or not all(_is_number(a) for a in args):
            return self._problem("type", f"{address}: {want} number(s), got {len(args)} "
                                         f"argument(s)")
        values = [float(a) for a in args]
        if not all(math.isfinite(v) for v in values):
            return self._problem("nonfinite", address)
        self.stats["reports"] += 1
        if op == "cursor":
            target: list[float | None] = list(values)
            inbox.target = target
        else:
            i = int(which)
            share = min(1.0, max(0.0, values[0]))
            inbox.target[i] = inbox.lo[i] + share * (inbox.hi[i] - inbox.lo[i])
        inbox.fresh = True
        return None

    def _run_due(self, now_s: float) -> None:
        while self._waiting and self._waiting[0][0] <= now_s:
            _, _, address, args = heapq.heappop(self._waiting)
            self._apply(address, args)

    def _problem(self, kind: str, detail: str) -> None:
        self.stats[kind] += 1
        self.stats["skipped"] += 1
        text = f"{PROBLEMS[kind]} ({detail})"
        self.stats["last_error"] = text
        self.first.setdefault(kind, text)


class _Malformed(Exception):
    pass


def _walk(dgram: bytes, depth: int, tag_s: float, out: list, estop) -> None:
    """The messages of a packet into `out` as (time, message bytes), time 0 for at
    once; an e-stop is honoured (`estop()`) as soon as it is found."""
    if dgram.startswith(b"#bundle\x00"):
        from pythonosc.parsing import osc_types

        if depth >= MAX_DEPTH:
            raise _Malformed(f"bundles nested over {MAX_DEPTH} deep")
        try:
            own_s, index = osc_types.get_date(dgram, 8)
        except Exception as exc:
            raise _Malformed(f"a bundle's time tag: {exc}") from exc
        own_s = float(own_s) if math.isfinite(own_s) else 0.0
        while index < len(dgram):
            if index + 4 > len(dgram):
                raise _Malformed("a bundle element's size cut short")
            size = int.from_bytes(dgram[index:index + 4], "big", signed=True)
            index += 4
            if size <= 0 or size % 4 or index + size > len(dgram):
                raise _Malformed(f"a bundle element of {size} bytes in "
                                 f"{len(dgram) - index} left")
            _walk(dgram[index:index + size], depth + 1, max(own_s, tag_s), out, estop)
            index += size
    elif dgram.startswith(b"/"):
        if dgram.startswith(ESTOP.encode()) and dgram[len(ESTOP):len(ESTOP) + 1] == b"\0":
            estop()
        out.append((tag_s, dgram))
    else:
        raise _Malformed("neither a message (/...) nor a bundle (#bundle)")


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _normal(address: str) -> str:
    """An IP address as one spelling (an IPv4 one mapped into IPv6 as IPv4)."""
    ip = ipaddress.ip_address(address.split("%")[0])
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return str(ip)


_OPEN: dict[tuple[str, int], OscReceiver] = {}
_OPEN_LOCK = threading.Lock()


def receiver(host: str, port: int, allow: Iterable[str] | None) -> OscReceiver:
    """The receiver on (host, port), opened if none is (port 0: always a new one); the
    sources of one run share it (`release` when done)."""
    with _OPEN_LOCK:
        got = _OPEN.get((host, port)) if port else None
        if got is None:
            got = OscReceiver(host, port, allow)
            _OPEN[(host, port or got.port)] = got
        return got


def release(got: OscReceiver) -> None:
    """A source is done with `got`: the last one closes it."""
    with _OPEN_LOCK:
        got.users -= 1
        if got.users > 0:
            return
        for key, value in list(_OPEN.items()):
            if value is got:
                del _OPEN[key]
    got.close()

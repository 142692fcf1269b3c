"""What the protocol codecs and the bus server pass each other.

A codec's parser turns the byte stream into `Request`s stamped with the
arrival time of their first byte; its handler turns one request into the
`Segment`s the servos put on the wire, in bus order, each after its own
return delay (after the segment before it, or, for one marked `at_once`, after the
request: servos that answer together, whose replies overlap). The server owns the
clock and the timing. A protocol unit (`sim.protocols`) registers its codec and its
servo firmware as a `ProtocolUnit`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from sim.servo import Servo

BITS_PER_BYTE = 10  # start + 8 data + stop


# Request and Segment are immutable named tuples rather than frozen dataclasses: one of
# each is built per packet and per reply, and a named tuple builds in half the time.
class Request(NamedTuple):
    servo_id: int
    instruction: int
    params: bytes
    wire_bytes: int  # as sent, header and checksum included
    t_first_s: float  # arrival of the first byte
    checksum_ok: bool = True


class Segment(NamedTuple):
    servo_id: int
    data: bytes
    delay_s: float  # return delay before the first byte
    # Sent `delay_s` after the request, not after the segment before it: every servo
    # answering one broadcast at once (Protocol 1.0 PING), so their replies collide.
    at_once: bool = False


class Parser(Protocol):
    @property
    def garbage_bytes(self) -> int: ...

    def feed(self, data: bytes, now_s: float) -> list[Request]: ...


class FramedParser:
    """Packets out of a byte stream, for both protocols: find `header`, size the packet
    from its first `sized_by` bytes, cut it out; bytes between packets are garbage.

    A protocol gives `header`, `sized_by`, `size(buf)` (the packet's total bytes, or 0
    for a false header: the search then resumes one byte on) and `request(packet,
    t_first_s)`.
    """

    header: bytes
    sized_by: int

    def __init__(self):
        self._stream = StreamBuffer()

    @property
    def garbage_bytes(self) -> int:
        return self._stream.garbage_bytes

    def size(self, buf: bytearray) -> int:
        raise NotImplementedError

    def request(self, packet: bytes, t_first_s: float) -> Request:
        raise NotImplementedError

    def feed(self, data: bytes, now_s: float) -> list[Request]:
        s = self._stream
        # The usual chunk: one whole packet, alone.
        if (not s.buf and len(data) >= self.sized_by and data.startswith(self.header)
                and self.size(data) == len(data)):
            s.arrived(now_s)
            return [self.request(bytes(data), now_s)]
        s.append(data, now_s)
        found = []
        while True:
            start = s.buf.find(self.header)
            if start < 0:
                # Keep what may be the start of a header split across reads.
                s.drop(max(0, len(s.buf) - (len(self.header) - 1)))
                return found
            s.drop(start)
            if len(s.buf) < self.sized_by:
                return found
            total = self.size(s.buf)
            if not total:
                s.drop(1)
                continue
            if len(s.buf) < total:
                return found
            found.append(self.request(bytes(s.buf[:total]), s.time_at(0)))
            s.drop(total, garbage=False)


class Codec(Protocol):
    checksum_size: int  # bytes after the last data byte of a packet
    read_only: frozenset[int]  # instructions that change no servo's state
    broadcast_id: int  # every servo hears it; none answers it but a read_only instruction

    def parser(self) -> Parser: ...

    def handle(self, request: Request, servos: dict[int, Servo], now_s: float) -> list[Segment]: ...


@dataclass(frozen=True)
class ProtocolUnit:
    """One wire protocol as the simulator serves it: its name (a bus's ``protocol``), the
    codec a bus server speaks it with, and the servo firmware every servo on it runs."""

    name: str
    codec: Callable[[], Codec]
    servo: type[Servo]


class StreamBuffer:
    """Received bytes with the arrival time of each chunk, for the parsers.

    A partial packet is dropped when the line has been idle longer than
    `idle_reset_s`, as the servo firmware resets its receiver on a gap.
    """

    def __init__(self, idle_reset_s: float = 0.02):
        self.buf = bytearray()
        self._chunks: list[tuple[int, float]] = []  # (offset in buf, arrival)
        self._last_s = float("-inf")
        self.idle_reset_s = idle_reset_s
        self.garbage_bytes = 0

    def append(self, data: bytes, now_s: float) -> None:
        if self.buf and now_s - self._last_s > self.idle_reset_s:
            self.drop(len(self.buf))
        self._chunks.append((len(self.buf), now_s))
        self.buf += data
        self._last_s = now_s

    def arrived(self, now_s: float) -> None:
        """A chunk came in at `now_s` and was taken whole, nothing left over (as `append`
        then `drop` of all of it)."""
        self._chunks.clear()
        self._last_s = now_s

    def time_at(self, offset: int) -> float:
        t = self._chunks[0][1]
        for start, arrival in self._chunks:
            if start > offset:
                break
            t = arrival
        return t

    def drop(self, n: int, garbage: bool = True) -> None:
        if not n:
            return
        if garbage:
            self.garbage_bytes += n
        if n >= len(self.buf):  # the usual end of a feed: one whole packet taken
            self.buf.clear()
            self._chunks.clear()
            return
        del self.buf[:n]
        self._chunks = [(max(0, s - n), t) for s, t in self._chunks]
        # Keep only the newest chunk starting at or before 0.
        while len(self._chunks) > 1 and self._chunks[1][0] == 0:
            self._chunks.pop(0)
        if not self.buf:
            self._chunks.clear()

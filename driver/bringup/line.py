"""`Line`: one serial port at one protocol and baud rate, with no profile behind it.

Bring-up talks to servos whose ids, models and baud rates are not known yet, so
it cannot use `ServoBus.connect` (which checks every servo against a profile and
writes Return Delay Time). A `Line` reuses a bus backend (driver.bus: its SDK
PortHandler fixes, its length-checked exchanges and retries, its register tables)
for the port alone and adds the two things a search needs:

- `broadcast_ping()` (Dynamixel 2.0 only): one PING to the broadcast id; every servo
  answers with its model number and firmware. The SDK's own `broadcastPing` always
  waits for 252 replies' worth of wire time; we wait as long as its reply window
  (3 ms per id, the slot the SDK gives each servo) plus the wire time of the replies
  that did come, so an idle line costs the same at any baud.
- `sweep(ids)`: PING each id in turn with a short timeout, for the protocols with no
  usable broadcast ping (Feetech STS and SCS do not answer one; Protocol 1.0 servos all
  answer at once, with no per-id slot as in 2.0, so their replies collide, and
  dynamixel_sdk's 1.0 broadcastPing is "not available"). The three frame a PING alike.
  A reply that comes after its
  own window is still counted, by the id it carries, while the next id is asked
  (the pings are written without the SDK's clearing of the input first), so the
  window is the wire's alone: a slow host, or a USB adapter holding replies for its
  latency timer, costs nothing but a later count and, once, a longer wait at the end.

Replies that fail their checksum are counted as `garbled`: two servos answering as
one id collide on the wire, as do two at once on a broadcast.
"""

from __future__ import annotations

import time

from driver.bus import backend
from driver.bus.base import ServoBus
from driver.bus.sdkport import (
    PORT_ERRORS,
    is_pty,
    latency_timer_ms,
    reply_latency_ms,
)
from driver.errors import BusError, PortError
from driver.profile import BusSpec
from driver.protocols import MODELS, PROTOCOLS
from driver.protocols.dynamixel2.packet import crc16

INST_PING = 0x01
# The SDK's reply slot per id for a broadcast ping (protocol2_packet_handler.broadcastPing).
BROADCAST_SLOT_MS = 3.0
DXL_PING_STATUS_BYTES = 14
# Protocol 1.0 / Feetech PING, request and reply alike: FF FF ID LEN INST|ERR CHECKSUM.
STS_PING_BYTES = 6
# Return Delay Time 254 × 2 µs, the most any of them waits (an AX leaves the factory at 250).
STS_MAX_RETURN_DELAY_MS = 0.508
# Extra wait on a sweep's ping past its wire time: a real adapter sends the request in its
# next USB frame (1 ms at full speed), so the line may be busy that much later. A pty has no
# such frame: a simulator scheduled late answers late, and that reply is counted in the next
# id's window or the tail (see `sweep`), so there the window is the wire's alone.
SWEEP_SLACK_MS = {"pty": 0.0, "serial": 1.0}
# Reply timeouts for the reads after a servo was found. They cost only when a found
# servo goes silent, so a pty (a simulator process on a loaded machine) gets 4x the
# product's default.
READ_SLACK_MS = {"pty": 100.0, "serial": 5.0}
# After the last ping of a sweep, how long late replies are still waited for: on a pty
# the simulator may lag that much behind on a loaded machine (50 ms was seen to miss).
# It costs 0.2 s a rate, on a pty only.
SWEEP_TAIL_MS = {"pty": 200.0, "serial": 5.0}


def dxl_ping_packet(servo_id: int) -> bytes:
    body = bytes([0xFF, 0xFF, 0xFD, 0x00, servo_id, 3, 0, INST_PING])
    crc = crc16(body)
    return body + bytes([crc & 0xFF, crc >> 8])


def model_name(protocol: str, model_number: int) -> str | None:
    """The profile name of the model with this number, None if driver.protocols lacks it."""
    return next((m.name for m in MODELS.values()
                 if m.protocol == protocol and m.model_number == model_number), None)


def search_s(port: str, protocol: str, baudrate: int, ids: int | None = None) -> float:
    """About how long `scan.search` takes on an idle line (no servo answering): a broadcast
    PING's reply window, or a sweep of every id (`ids` of them) and its tail, as `Line`'s
    `broadcast_ping` and `sweep` wait. What answers adds its reads on top."""
    pty = is_pty(port)
    kind = "pty" if pty else "serial"
    latency_ms = reply_latency_ms(port, None if pty else latency_timer_ms(port))
    byte_ms = 10_000.0 / baudrate
    slack_ms = SWEEP_SLACK_MS[kind]
    spec = PROTOCOLS[protocol]
    if spec.broadcast_ping:
        wait_ms = (10 * byte_ms + BROADCAST_SLOT_MS * spec.max_id + 2.0 * latency_ms + slack_ms)
        return wait_ms / 1000.0
    ping_ms = 2 * STS_PING_BYTES * byte_ms + STS_MAX_RETURN_DELAY_MS + slack_ms
    n = spec.max_id + 1 if ids is None else ids
    tail_ms = max(4 * ping_ms, SWEEP_TAIL_MS[kind]) + 2.0 * latency_ms
    return (n * ping_ms + tail_ms) / 1000.0


class Line:
    """A port opened at `baudrate` for `protocol` (a context manager; `close()` is
    idempotent). Errors are `BusError`s naming the port and what to check."""

    def __init__(self, port: str, protocol: str, baudrate: int, *, retries: int = 2,
                 slack_ms: float | None = None):
        if protocol not in PROTOCOLS:
            raise BusError(f"unknown protocol {protocol!r}; use one of {', '.join(PROTOCOLS)}")
        self.port, self.protocol, self.baudrate = port, protocol, baudrate
        self.pty = is_pty(port)
        kind = "pty" if self.pty else "serial"
        self.latency_ms = reply_latency_ms(port, None if self.pty else latency_timer_ms(port))
        self.sweep_slack_ms = SWEEP_SLACK_MS[kind]
        self.sweep_tail_ms = SWEEP_TAIL_MS[kind]
        spec = BusSpec(f"{protocol} at {baudrate} baud", protocol, port, baudrate, 1)
        self.bus: ServoBus = backend(protocol)(spec, (), retries=retries)
        self.table = self.bus.table
        self.garbled = 0
        slack = READ_SLACK_MS[kind] if slack_ms is None else slack_ms
        try:
            self.bus._open_port(self.latency_ms, slack)
        except PORT_ERRORS as exc:
            if isinstance(exc, BusError):
                raise
            raise PortError(
                f"cannot open port {port!r} ({exc}); check that the USB adapter is plugged in "
                "and the path is right (`spatialkey scan` with no PORT searches every adapter), that you "
                "may use it (on Linux: the dialout group), and that no other program has it "
                "open") from exc
        self.bus._link.quiet_s = (2.0 * self.latency_ms + slack) / 1000.0
        ServoBus.open_buses.add(self.bus)

    def __enter__(self) -> Line:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.bus.close()

    @property
    def _port(self):
        return self.bus._port

    def byte_ms(self) -> float:
        return 10_000.0 / self.baudrate

    # ------------------------------------------------------------------ search

    def broadcast_ping(self) -> dict[int, tuple[int, int]]:
        """{id: (model number, firmware)} of every Dynamixel that answered a broadcast PING."""
        if not PROTOCOLS[self.protocol].broadcast_ping:
            raise BusError(f"{self.protocol} has no broadcast ping; use sweep()")
        port, ph = self._port, self.bus._ph
        found: dict[int, tuple[int, int]] = {}
        reply_ms = DXL_PING_STATUS_BYTES * self.byte_ms()
        window_ms = (10 * self.byte_ms() + BROADCAST_SLOT_MS * PROTOCOLS[self.protocol].max_id
                     + 2.0 * self.latency_ms + self.sweep_slack_ms)

        def run():
            comm = ph.txPacket(port, [0, 0, 0, 0, 0xFE, 3, 0, INST_PING, 0, 0])
            if comm != self.bus.COMM_SUCCESS:
                raise BusError(f"could not send on {self.port}: {self.bus._describe(comm)}")
            deadline = time.monotonic() + window_ms / 1000.0
            while (left := deadline - time.monotonic()) > 0:
                port.setPacketTimeoutMillis(left * 1000.0)
                servo_id, data, _, comm = self.bus._rx_status()
                if comm == self.bus.COMM_RX_TIMEOUT:
                    break
                if comm != self.bus.COMM_SUCCESS or len(data) != 3:
                    self.garbled += 1
                    continue
                found[servo_id] = (data[0] | data[1] << 8, data[2])
                deadline += reply_ms / 1000.0  # a full line takes the replies' wire time too

        self.bus._link.guard(run)
        return found

    def sweep(self, ids) -> set[int]:
        """The ids among `ids` that answer a PING, each asked once with a short timeout."""
        port, _ph = self._port, self.bus._ph
        found: set[int] = set()
        # The window is the wire's (request, return delay, reply) only: the adapter's latency
        # timer delays when the host sees a reply, not when the line is free again, and a
        # reply seen late still counts. Only the tail waits out the latency.
        wait_ms = (2 * STS_PING_BYTES * self.byte_ms() + STS_MAX_RETURN_DELAY_MS
                   + self.sweep_slack_ms)
        tail_ms = max(4 * wait_ms, self.sweep_tail_ms) + 2.0 * self.latency_ms

        def take_replies(wait: float) -> None:
            deadline = time.monotonic() + wait / 1000.0
            while (left := deadline - time.monotonic()) > 0:
                port.setPacketTimeoutMillis(left * 1000.0)
                servo_id, data, _, comm = self.bus._rx_status()
                if comm == self.bus.COMM_RX_TIMEOUT:
                    return
                if comm == self.bus.COMM_SUCCESS and not data:
                    found.add(servo_id)  # this id's or a late one: the packet says whose
                else:
                    self.garbled += 1

        def run():
            port.clearPort()
            for servo_id in ids:
                # Written as bytes, not through the SDK's txPacket: that clears the input
                # first, and would drop a late reply to the id before.
                if PROTOCOLS[self.protocol].framing == "dynamixel2":
                    packet = dxl_ping_packet(servo_id)
                else:
                    body = bytes([servo_id, 2, INST_PING])
                    packet = b"\xff\xff" + body + bytes([~sum(body) & 0xFF])
                if port.writePort(packet) != len(packet):
                    raise BusError(f"could not send on {self.port}; check the adapter")
                take_replies(wait_ms)
            take_replies(tail_ms)  # the last ones' late replies

        self.bus._link.guard(run)
        return found

    # ------------------------------------------------------------------ one servo

    def ping(self, servo_id: int) -> int:
        """The model number of `servo_id` (ServoTimeoutError if it does not answer)."""
        number, _ = self.bus._link.transact("ping", servo_id, lambda: self.bus._ping(servo_id))
        return number

    def read(self, servo_id: int, name: str) -> int:
        return self.bus._read_register(servo_id, name)

    def answers_ping_only(self, servo_id: int) -> bool:
        """Protocol 1.0: whether `servo_id` answers a PING though it answers no READ (its
        Status Return Level is 0), so a scan can name it rather than drop it."""
        try:
            self.ping_bare(servo_id)
        except BusError:
            return False
        return True

    def ping_bare(self, servo_id: int) -> None:
        """One PING and its status packet, nothing read after it (ServoTimeoutError if none)."""
        body = bytes([servo_id, 2, INST_PING])
        packet = b"\xff\xff" + body + bytes([~sum(body) & 0xFF])
        bus, link = self.bus, self.bus._link

        def op():
            link.port.clearPort()
            if link.port.writePort(packet) != len(packet):
                raise BusError(f"could not send on {self.port}; check the adapter")
            link.port.setPacketTimeout(STS_PING_BYTES)
            return link.exchange(bus.COMM_SUCCESS, servo_id, 0)

        link.transact("ping", servo_id, op)

    def read_as(self, servo_id: int, protocol: str, name: str) -> int:
        """Register `name` of `protocol`'s table, read over this line's framing (for a
        protocol that frames its packets alike: see `driver.protocols.same_framing`)."""
        table = backend(protocol).table
        reg = table[name]
        data, _ = self.bus._link.transact(f"read of {name}", servo_id,
                                          lambda: self.bus._link.read(servo_id, reg.address,
                                                                      reg.size))
        return table.decode(name, data)

    def write(self, servo_id: int, name: str, value: int) -> None:
        self.bus._write_register(servo_id, name, value)

    def send_write(self, servo_id: int, name: str, value: int) -> None:
        """Write `name` and do not wait for the reply: after an ID or Baud Rate write the
        servo answers under the old id / at the old rate, or not at all."""
        reg = self.table[name]
        data = self.table.encode(name, value)
        comm = self.bus._link.guard(self.bus._send_write, servo_id, reg.address, data)
        if comm != self.bus.COMM_SUCCESS:
            raise BusError(f"could not send on {self.port}: {self.bus._describe(comm)}",
                           servo_id=servo_id)
        self.bus._link.guard(self.bus._rx_status)  # its acknowledgement, if any, out of the way

    def baud_code(self, baudrate: int) -> int:
        for code, bps in self.table.baud_codes.items():
            if bps == baudrate:
                return code
        raise BusError(f"{self.protocol} servos have no baud rate {baudrate}; use one of "
                       f"{', '.join(str(b) for b in sorted(self.table.baud_codes.values()))}")

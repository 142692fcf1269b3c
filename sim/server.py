"""The bus server: one process that owns a pty, a codec and the servos on one bus.

It runs in its own process (``python -m sim CONFIG_JSON``, started by
`sim.SimulatedBus`) because the SDKs busy-poll the port and would starve a
thread. Control commands (peek, poke, hand_move, move, inject, clear_faults,
reset, ids, state, stats, stop) arrive as JSON lines on stdin and are answered as
JSON lines on stdout; the first line out is ``{"port": PATH, "priority": ...}``
(what `sim.priority.raise_priority` got for this process). The same
dispatch (`BusServer.control`) serves `sim.control`'s Unix socket, through
the `sim serve` process that owns this one.

Servos are given as ``{id: model}`` or as ``(id, model[, baudrate])`` pairs, so
several may share an id as on a real bus (all of them obey, and their replies
collide into garbage, see `collide`), as do the replies of Protocol 1.0 servos to a
broadcast PING, each sent its own Return Delay Time after the request. Every servo starts with its factory
EEPROM but for its ID and its Baud Rate register, set for its own baud rate or
else the bus's; a servo out of the box is id 1 at `factory_baudrate`.

Timing is the real bus's: each byte costs 10 bit times at the baud rate.
A request occupies the wire from the arrival of its first byte
(or from the end of the previous transaction, if the line was still busy);
each reply starts after its servo's Return Delay Time and is written to the
pty only at the moment its last byte would have arrived, so a client sees
replies no earlier than on hardware. Replies go out in batches, as a USB serial
adapter hands bytes over: an FTDI chip sends the host what it holds once its buffer is
full (62 bytes on the full-speed parts) or its latency timer runs out (1 ms at its
lowest, where Dynamixel users set it; 16 by default; FTDI AN232B-04). So a batch is the
replies due within `_BATCH_S` (1 ms) of the first queued, up to the one that brings it
to `_BATCH_BYTES` (62), written at the last one's moment: the earlier ones up to that
late, none early, a chain's last reply exactly on time. (A real host sees even that last
batch later, up to the latency timer; that lag is not modelled. A high-speed part, the
U2D2's FT232H, holds up to 510 bytes and hands over later still.) A 5-servo Fast Sync
Read at 1 Mbps (73 bytes in five slots ~130 µs apart) is one write and one wakeup where
each slot alone took one, each ending in a spin and a hand-over through the kernel's
pty work queue; a 20-servo sync read's replies at 4 Mbps go in fours of five, so a
client decodes one batch while the next comes. (The
`late_*` counters count that wait too.) Waits sleep in `select`, whose timeout
resolves microseconds (`poll`/`epoll` only resolve milliseconds), and spin
only the last `_SPIN_S`: a process that sleeps is woken promptly by the
scheduler, while one that spins is preempted for whole time slices on a busy
machine, and the SDK client is already spinning on the other core.

The process raises its own scheduling priority first (``"priority"`` in its config,
default ``"auto"``: real-time when permitted, see `sim.priority`): a real servo answers
from its own MCU, whatever else the host runs, and a simulator woken late by a busy
host is late on the wire. That changes when the work is done, never the reply times
reckoned from the wire, so no reply is any earlier for it.

A client that flushes its port's output (pypot's DxlIO: TCOFLUSH before every packet)
is served so as to leave the other core free while it may be writing: its flushes are no
longer watched once the first is seen (`sim.pty`), and its requests that no servo answers
wait in `BusServer.held` until it next waits on a reply (`BusServer.receive`;
docs/simulator.md, "A client that flushes its output").

The client's baud rate is read from the pty's termios on every chunk (on Linux a
rate with no Bnnn constant, such as the MX's 2 250 000, from termios2, where pyserial
sets it): a servo whose Baud Rate register says otherwise hears only framing errors
and stays silent, as on a real bus, and the wire time is reckoned at the
client's rate.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import fcntl
import json
import math
import os
import random
import select
import signal
import struct
import sys
import termios
import threading
import time
from collections.abc import Callable, Mapping, Sequence

from sim.priority import current as current_priority
from sim.priority import raise_priority
from sim.protocols import PROTOCOLS, make_servo
from sim.pty import FLUSH_READ, FLUSH_WRITE, open_pty, read_master, set_packet_mode
from sim.servo import HARDWARE_ERROR_BITS, Servo
from sim.tables import MODELS, model
from sim.wire import BITS_PER_BYTE, Codec, Parser, Request, Segment

FAULTS = ("absent", "corrupt_reply", "delay_reply", "hardware_error", "brownout", "blocked",
          "vanish_port", "corrupt_request", "supply_sag", "line_noise")
_FAULT_PARAMS = {"delay_reply": {"delay_s"}, "hardware_error": {"kind"},
                 "supply_sag": {"to_v", "volts_per_s"}, "line_noise": {"bit_error_rate"}}
# A hardware error named by its kind: ``inject("overload", 1)`` is
# ``inject("hardware_error", 1, kind="overload")``.
FAULT_ALIASES = tuple(HARDWARE_ERROR_BITS)
# The registers `state` reports, where the model has them.
_STATE_FIELDS = ("baud_rate", "torque_enable", "operating_mode", "present_position",
                 "goal_position", "present_velocity", "present_speed", "present_load",
                 "present_current", "present_temperature", "moving", "min_position_limit",
                 "max_position_limit", "min_angle_limit", "max_angle_limit", "homing_offset",
                 "drive_mode", "return_delay_time", "lock", "cw_angle_limit", "ccw_angle_limit")
ServoSpec = tuple[int, str, "int | None"]  # id, model, its own baud rate (None: the bus's)


def servo_specs(servos) -> list[ServoSpec]:
    """``{id: model}``, or an iterable of ``(id, model)`` / ``(id, model, baudrate)``, as a
    list of (id, model, baudrate or None) in bus order."""
    items = servos.items() if isinstance(servos, Mapping) else servos
    specs = []
    for item in items:
        servo_id, model_name, *rest = item
        if len(rest) > 1:
            raise ValueError(f"servo {item!r}: expected (id, model) or (id, model, baudrate)")
        specs.append((servo_id, model_name, rest[0] if rest else None))
    return specs


def factory_baudrate(protocol: str, model_name: str | None = None) -> int:
    """The rate a servo of this protocol (of this model, where models differ: an AX-12A
    leaves the factory at 1 Mbps, an MX at 57 600) leaves the factory at."""
    m = model(model_name, protocol) if model_name else next(
        m for m in MODELS.values() if m.protocol == protocol)
    return m.baud_rates[m.table["baud_rate"].default]
_SPIN_S = 0.00003  # a select() wakeup can still be a little late: spin the last bit
# A client that flushes its output: how long at most its unanswered broadcasts wait to be
# served while it sends no request that gets a reply (`BusServer.receive`).
_HOLD_MAX_S = 0.02
# Replies due this close together go out in one write, at the later one's time, until
# the write holds this many bytes: a USB adapter hands bytes over no sooner (an FTDI
# chip's latency timer is 1 ms at its lowest; a full-speed part's buffer holds 62 bytes).
_BATCH_S = 0.001
_BATCH_BYTES = 62
_PR_SET_TIMERSLACK = 29


def collide(replies: list[bytes], skew_bits: int = 1, start_bits: list[int] | None = None
            ) -> bytes:
    """What a UART hears when several servos transmit at once.

    A line driven low by any transmitter reads low (the TTL bus's open outputs), so the
    receiver sees the AND of the bit streams (start bit, 8 data bits LSB first, stop bit);
    no two servo clocks agree, so each further reply starts `skew_bits` later (or reply k
    at bit `start_bits[k]`, see `_start_bits`). The receiver re-frames what it hears from
    the first falling edge after an idle line; a byte whose stop bit reads low is a
    framing error, delivered as 0 (a raw-mode tty without PARMRK). Two identical replies
    still come out garbled; replies that do not overlap come out intact."""
    streams = []
    for k, data in enumerate(replies):
        bits = [1] * (k * skew_bits if start_bits is None else start_bits[k])
        for byte in data:
            bits += [0, *((byte >> b) & 1 for b in range(8)), 1]
        streams.append(bits)
    n = max(map(len, streams))
    line = [min(s[i] if i < len(s) else 1 for s in streams) for i in range(n)]
    out, i = bytearray(), 0
    while i < n:
        if line[i]:  # idle: wait for a start bit
            i += 1
            continue
        frame = line[i:i + 10] + [1] * max(0, i + 10 - n)
        out.append(sum(bit << b for b, bit in enumerate(frame[1:9])) if frame[9] else 0)
        i += 10
    return bytes(out)


def _start_bits(starts_s: list[float], baudrate: int, skew_bits: int = 1) -> list[int]:
    """The bit at which each reply starts, the earliest at 0, from when each starts (its
    servo's return delay); replies due at the same bit still start `skew_bits` apart, in
    bus order, as no two servo clocks agree."""
    first_s = min(starts_s)
    bits = [round((s - first_s) * baudrate) for s in starts_s]
    last = None
    for k in sorted(range(len(bits)), key=lambda k: bits[k]):  # stable: bus order on ties
        if last is not None and bits[k] < last + skew_bits:
            bits[k] = last + skew_bits
        last = bits[k]
    return bits


class BusServer:
    """Servos + codec + wire timing, free of I/O: `receive` takes the client's bytes and
    queues the replies in `outbox`, each with the moment it is due; `due` hands them out."""

    def __init__(self, protocol: str, servos, baudrate: int,
                 clock: Callable[[], float] = time.perf_counter):
        if protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol {protocol!r}; use one of {', '.join(PROTOCOLS)}")
        self.protocol = protocol
        self.clock = clock
        self.codec: Codec = PROTOCOLS[protocol].codec()
        self._specs = servo_specs(servos)
        self.baudrate = baudrate
        self.port_gone = False  # set by `serve` once the port is closed (vanish_port)
        self._fresh(clock())

    def _fresh(self, now: float) -> None:
        """Every servo as it started, the wire idle, nothing queued, every counter zero."""
        self.parser: Parser = self.codec.parser()
        self._servos = [make_servo(model(m, self.protocol), int(i), now, own or self.baudrate)
                        for i, m, own in self._specs]
        self.wire_free_s = float("-inf")
        self.bit_error_rate = 0.0  # fault "line_noise": each bit on the wire flips at this rate
        self._noise = random.Random(13)  # seeded: a noisy run can be replayed
        self.outbox: collections.deque[tuple[float, bytes]] = collections.deque()
        # A flushing client's requests that no servo answers, not served yet (`receive`).
        self.held: collections.deque[tuple[Request, int]] = collections.deque()
        # last_request_s: the arrival stamp of the last request; last_reply_s: when the
        # last reply of a transaction went to the pty (both on `clock`), so a client on the
        # same monotonic clock can tell its own scheduling from the simulator's.
        self.counters = dict(packets_in=0, packets_out=0, bytes_in=0, bytes_out=0,
                             checksum_errors=0, wire_time_s=0.0, last_transaction_s=0.0,
                             late_max_s=0.0, late_total_s=0.0, end_late_total_s=0.0,
                             last_request_s=None, last_reply_s=None,
                             client_input_flushes=0, client_flushes_output=False)

    @property
    def servos(self) -> dict[int, Servo]:
        # Keyed by the live ID register: a WRITE to ID re-addresses the servo.
        return {s.servo_id: s for s in self._servos}

    def servo(self, servo_id: int) -> Servo:
        found = [s for s in self._servos if s.servo_id == servo_id]
        if not found:
            raise KeyError(f"no simulated servo with id {servo_id} on this bus; its ids: "
                           f"{', '.join(map(str, sorted(self.servos)))}")
        if len(found) > 1:
            raise ValueError(f"{len(found)} simulated servos share id {servo_id}, so the id "
                             "names none of them; give one another id over the wire (as "
                             "on a real bus, with only that one connected)")
        return found[0]

    def receive(self, data: bytes, now_s: float, port_baudrate: int | None = None) -> None:
        """Bytes from the client, whose port runs at `port_baudrate` (None: as configured).

        From a client that flushes its output (``client_flushes_output``), a request no
        servo answers (a broadcast of anything but a read: a SYNC WRITE, a broadcast
        WRITE) is held, not served at once: the client, not waiting for a reply, is then
        writing its next packet, and this process busy on the other core is what sends
        the kernel's hand-over of that packet to the client's own core, where the
        client's flush can beat it (docs/simulator.md). Held requests are served, in
        order and at their own arrival times, before the next request that may be
        answered, before any control operation, and at the latest `_HOLD_MAX_S` after the
        first arrived, so no reply and nothing a test can peek differs from serving them
        at once."""
        self.counters["bytes_in"] += len(data)
        baudrate = port_baudrate or self.baudrate
        if self.bit_error_rate:
            data = self._flip_bits(data)
        hold = self.counters["client_flushes_output"]
        codec = self.codec
        for request in self.parser.feed(data, now_s):
            if (hold and request.servo_id == codec.broadcast_id
                    and request.instruction not in codec.read_only):
                self.held.append((request, baudrate))
                continue
            self.release()
            self._serve(request, baudrate)

    def release(self) -> None:
        """Serve the held requests (`receive`), in the order they came."""
        held = self.held
        while held:
            self._serve(*held.popleft())

    def release_s(self) -> float | None:
        """When the held requests must be served at the latest (None: none held)."""
        return self.held[0][0].t_first_s + _HOLD_MAX_S if self.held else None

    def _serve(self, req: Request, baudrate: int) -> None:
        c = self.counters
        c["packets_in"] += 1
        c["last_request_s"] = req.t_first_s
        c["checksum_errors"] += not req.checksum_ok
        byte_s = BITS_PER_BYTE / baudrate
        start = max(req.t_first_s, self.wire_free_s)
        t = start + req.wire_bytes * byte_s
        # Who hears it, as addressed before any ID write in this request. A servo set to
        # another baud rate hears only framing errors. Servos sharing an ID go in layers,
        # one servo per ID in each, so each obeys the request once.
        layers: list[dict[int, Servo]] = [{}]
        corrupt_target = False
        for s in self._servos:
            if not s.hears(t, baudrate):
                continue
            if s.corrupt_request:  # fault: this servo received the packet damaged
                if s.servo_id != req.servo_id:
                    continue  # not recognisably for it: dropped
                corrupt_target = True
            elif req.checksum_ok:
                s.heard(t)
            sid = s.servo_id
            layer = layers[0]
            if sid in layer:  # rare (ids shared): the first layer without this id, or a new one
                layer = next((m for m in layers if sid not in m), None)
                if layer is None:
                    layers.append(layer := {})
            layer[sid] = s
        if corrupt_target:  # its CRC fails: Dynamixel answers CRC Error, Feetech nothing
            req = req._replace(checksum_ok=False)
        # Every servo on an ID answers at once: the replies collide on the wire.
        # A read changes nothing, so a layer is asked it with the first layer around it,
        # and a Sync/Bulk Read chain reaches a servo sharing an id wherever it sits.
        primary = layers[0]
        echoes: dict[int, list[Segment]] = {}
        for layer in layers[1:]:
            heard = {**primary, **layer} if req.instruction in self.codec.read_only else layer
            for seg in self.codec.handle(req, heard, t):
                if seg.servo_id in layer:
                    echoes.setdefault(seg.servo_id, []).append(seg)
        at_once: list[Segment] = []  # replies sent together (a Protocol 1.0 broadcast PING)
        outbox = self.outbox
        for seg in self.codec.handle(req, primary, t):
            if seg.at_once:
                at_once.append(seg)
                continue
            data = seg.data
            if seg.servo_id in echoes:
                data = collide([data, *(echo.data for echo in echoes[seg.servo_id])])
            elif primary[seg.servo_id].corrupt_reply:
                data = self._corrupt(data)
            if self.bit_error_rate:
                data = self._flip_bits(data)
            t += seg.delay_s + len(data) * byte_s
            outbox.append((t, data))
            c["packets_out"] += 1
            c["bytes_out"] += len(data)
        if at_once:
            # Each servo starts its own return delay after the request, so the replies
            # overlap on the line; the client has all it heard at the last one's last byte.
            sent = []
            for seg in at_once:
                sid = seg.servo_id
                damaged = sid not in echoes and primary[sid].corrupt_reply
                sent += [seg._replace(data=self._corrupt(seg.data)) if damaged
                         else seg, *echoes.get(sid, ())]
            delays_s = [seg.delay_s for seg in sent]
            bits = _start_bits(delays_s, baudrate)
            data = collide([seg.data for seg in sent], start_bits=bits)
            if self.bit_error_rate:
                data = self._flip_bits(data)
            t += min(delays_s) + max(b + BITS_PER_BYTE * len(seg.data)
                                     for b, seg in zip(bits, sent, strict=True)) / baudrate
            self.outbox.append((t, data))
            c["packets_out"] += 1
            c["bytes_out"] += len(data)
        c["wire_time_s"] += t - start
        c["last_transaction_s"] = t - start
        self.wire_free_s = t

    def _corrupt(self, data: bytes) -> bytes:
        """Fault ``corrupt_reply``: one flipped bit in the last byte before the checksum."""
        k = len(data) - self.codec.checksum_size - 1
        return data[:k] + bytes([data[k] ^ 0x01]) + data[k + 1:]

    def _flip_bits(self, data: bytes) -> bytes:
        """`data` with each bit flipped at `bit_error_rate`, independently (the gaps
        between flips are geometric, so a clean stretch costs one draw)."""
        p, out = self.bit_error_rate, bytearray(data)
        n_bits, k = 8 * len(out), -1
        while True:
            u = self._noise.random()
            k += 1 + (int(math.log(1.0 - u) / math.log(1.0 - p)) if p < 1.0 else 0)
            if k >= n_bits:
                return bytes(out)
            out[k // 8] ^= 1 << (k % 8)

    def next_write_s(self) -> float:
        """When the serve loop writes next: when the first queued reply is due or, if more
        are due within `_BATCH_S` of it, the last of those, up to the one that brings the
        write to `_BATCH_BYTES` (one write for them all)."""
        first_s = target_s = self.outbox[0][0]
        held = 0
        for due_s, data in self.outbox:
            if due_s > first_s + _BATCH_S or held >= _BATCH_BYTES:
                break
            target_s = due_s
            held += len(data)
        return target_s

    def due(self, now_s: float) -> list[bytes]:
        """Replies whose last byte is on the wire by `now_s`, oldest first."""
        out = []
        while self.outbox and self.outbox[0][0] <= now_s:
            due_s, data = self.outbox.popleft()
            out.append(data)
            late = now_s - due_s  # how far behind the real bus the host let us fall
            self.counters["late_max_s"] = max(self.counters["late_max_s"], late)
            self.counters["late_total_s"] += late
            if not self.outbox:  # a transaction's last reply: what a waiting client sees
                self.counters["end_late_total_s"] += late
                self.counters["last_reply_s"] = now_s
        return out

    # --- control -------------------------------------------------------------------------
    def control(self, op: str, args: dict):
        now = self.clock()
        handler = getattr(self, f"_op_{op}", None)
        if handler is None:
            raise ValueError(f"unknown control operation {op!r}")
        return handler(now, **args)

    def _op_peek(self, now, servo_id, field):
        s = self.servo(servo_id)
        s.refresh(now)
        return s.get(field)

    def _op_poke(self, now, servo_id, field, value):
        s = self.servo(servo_id)
        s.refresh(now)
        s.set(field, value)  # a present_* value holds only until the motion moves on

    def _op_hand_move(self, now, servo_id, position_ticks):
        self.servo(servo_id).hand_move(position_ticks, now)

    def _op_move(self, now, servo_id, position_ticks=None, angle_deg=None):
        """A person turns the horn to `position_ticks`, or `angle_deg` from the middle of
        the encoder's turn: freely with torque off; with torque on, against the motor,
        holding it there (as the ``blocked`` fault does) until `clear_faults`."""
        s = self.servo(servo_id)
        if (position_ticks is None) == (angle_deg is None):
            raise TypeError("move takes position_ticks or angle_deg (one of them)")
        if angle_deg is not None:
            tpr = s.model.ticks_per_rev
            position_ticks = round(s.model.position_ticks / 2 + float(angle_deg) * tpr / 360.0)
        s.advance(now)
        if s.torque_on:
            s.hold_by_hand(int(position_ticks), now)
        else:
            s.hand_move(int(position_ticks), now)
        s.refresh(now)
        return s.get("present_position")

    def _op_ids(self, now):
        return [s.servo_id for s in self._servos]

    def _op_state(self, now):
        """Every servo, in bus order: its registers of interest and the faults injected."""
        out = []
        for s in self._servos:
            s.refresh(now)
            row = {"id": s.servo_id, "model": s.model.name, "baudrate": s.baudrate,
                   "hardware_error": s.hardware_error_bits}
            row.update((name, s.get(name)) for name in _STATE_FIELDS if name in s.table.by_name)
            row.update(absent=s.absent, unplugged=s.unplugged, corrupt_reply=s.corrupt_reply,
                       corrupt_request=s.corrupt_request, delay_reply_s=s.delay_reply_s,
                       blocked=s.blocked, supply_sag=s.sag is not None)
            out.append(row)
        return out

    def _op_stats(self, now):
        return dict(self.counters, garbage_bytes=self.parser.garbage_bytes,
                    baudrate=self.baudrate, cpu_s=time.process_time(),
                    scheduling=current_priority())

    def _chosen(self, servo_id) -> list[Servo]:
        return list(self._servos) if servo_id is None else [self.servo(servo_id)]

    def _op_inject(self, now, fault, servo_id=None, **params):
        if fault in FAULT_ALIASES and not params:
            fault, params = "hardware_error", {"kind": fault}
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r}; use one of "
                             f"{', '.join(FAULTS + FAULT_ALIASES)}")
        expected = _FAULT_PARAMS.get(fault, set())
        if set(params) != expected:
            raise ValueError(f"fault {fault!r} takes parameters {sorted(expected) or 'none'}, "
                             f"got {sorted(params) or 'none'}")
        if fault == "vanish_port":
            if servo_id is not None:
                raise ValueError("vanish_port is a fault of the whole bus; give no servo id "
                                 "(on the command line: all)")
            return "vanish_port"
        if fault == "line_noise":
            if servo_id is not None:
                raise ValueError("line_noise is a fault of the whole bus's wire; give no servo id "
                                 "(on the command line: all)")
            rate = params["bit_error_rate"]
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"line_noise needs 0 <= bit_error_rate <= 1, got {rate!r}")
            self.bit_error_rate = float(rate)
            return None
        if fault == "supply_sag" and not (params["volts_per_s"] > 0 and params["to_v"] >= 0):
            raise ValueError("supply_sag needs volts_per_s > 0 and to_v >= 0, got "
                             f"{params['volts_per_s']!r} and {params['to_v']!r}")
        if fault == "delay_reply" and not params["delay_s"] >= 0:
            raise ValueError(f"delay_reply needs delay_s >= 0, got {params['delay_s']!r}")
        for s in self._chosen(servo_id):
            if fault == "absent":
                s.absent = True
            elif fault == "corrupt_reply":
                s.corrupt_reply = True
            elif fault == "corrupt_request":
                s.corrupt_request = True
            elif fault == "supply_sag":
                s.advance(now)
                s.sag = (now, float(params["volts_per_s"]), float(params["to_v"]))
            elif fault == "delay_reply":
                s.delay_reply_s = float(params["delay_s"])
            elif fault == "hardware_error":
                s.advance(now)
                s.latch_hardware_error(params["kind"])
            elif fault == "blocked":
                s.advance(now)
                s.blocked = True
            else:
                s.brownout(now)
        return None

    def _op_plug(self, now, plugged: bool, slot=None):
        """Plug in (a power-up: it boots with its RAM at the defaults) or unplug the servo in
        bus order `slot` (1 is the first, as `state` lists them; None: every one). By slot,
        not id: servos fresh from the factory all share id 1, and are plugged in one at a
        time to be told apart."""
        if slot is not None and not 1 <= slot <= len(self._servos):
            raise ValueError(f"no servo in slot {slot}: this bus has slots 1.."
                             f"{len(self._servos)}, in the order `sim state` lists them")
        for s in self._servos if slot is None else [self._servos[slot - 1]]:
            if plugged and s.unplugged:
                s.brownout(now)  # powered up as it is plugged in
            s.advance(now)
            s.unplugged = not plugged

    def _op_reset(self, now):
        """A fresh bus on the same port: every servo back to how it started (its factory
        EEPROM but for id and baud rate, RAM at the defaults, no latched error), every fault
        cleared, nothing queued, every counter zero. For tests that share one process."""
        if self.port_gone:
            raise ValueError("its port is gone (vanish_port): start another bus")
        self._fresh(now)

    def _op_clear_faults(self, now, servo_id=None):
        for s in self._chosen(servo_id):
            s.advance(now)
            s.absent = s.corrupt_reply = s.corrupt_request = s.blocked = False
            s.delay_reply_s = 0.0
            s.sag = None  # the supply is back (a latched input-voltage error stays)
        if servo_id is None:
            self.bit_error_rate = 0.0


def serve(servers: BusServer | Sequence[BusServer], control_in: int, control_out: int,
          hello: dict | None = None) -> None:
    """Run until stopped: each server's pty bytes in, timed replies out, control lines
    answered. The first line out is ``{"port": PATH, "ports": [PATH, ...]}`` (one pty a
    server, in order; "port" the first) and what `hello` adds.

    Several buses in one process (a figure's, `SimulatedBus.start_together`): each keeps
    its own pty, servos and wire clock, so their timing is each one's own bus; what they
    share is one core instead of taking turns on the machine's. On a 2-core host, four
    simulator processes and the client took turns, and a simulator that got a core late
    stamped its request late: the stamp is when the bytes are read, and the wire's
    schedule is reckoned from it. So every turn of the loop writes what is due, then reads
    and stamps whatever has come in on any port, and only then serves one request. And
    each port signals its arrivals (SIGIO, `_Arrivals`): the handler reads and
    stamps them wherever the loop is, so a request that comes while another bus's is being
    served (a 5-servo SYNC READ takes 0.1 to 0.2 ms of Python here) is stamped when it
    came, not once that serve is done.

    The wire comes first: while a reply is queued or a request waits, the control pipe is
    not even watched, and control lines are answered one per turn of the loop, between
    transactions, so a busy control client can delay only the arrival stamp of a request
    that comes in while one of its operations runs (tens of µs), never a reply already due.
    A line's ``"bus"`` (default 0) picks the server it is for."""
    if isinstance(servers, BusServer):
        servers = [servers]
    ptys = [open_pty() for _ in servers]
    _send(control_out, {"port": ptys[0].path, "ports": [p.path for p in ptys], **(hello or {})})
    live = {p.master_fd: k for k, p in enumerate(ptys)}  # buses whose port is there
    inbox: collections.deque[tuple[int, bytes, float, int | None]] = collections.deque()
    pending = b""
    watching = [p.packet for p in ptys]  # the pty in packet mode: its flushes seen
    taking = False  # `take` is running: a signal's must not run inside it

    def take(fd: int) -> None:
        """Read what has come in on `fd`, stamp it, put it in the inbox. A signal's `take`
        does nothing while one runs: between this one's read and its append, it would
        put the next chunk in first (a READ served before the SYNC WRITE sent ahead)."""
        nonlocal taking
        k = live.get(fd)
        if k is None or taking:
            return
        taking = True
        try:
            try:
                data, status = read_master(fd, watching[k])
            except (BlockingIOError, InterruptedError):
                return
            if status:  # the client flushed its port (see `sim.pty`)
                c = servers[k].counters
                c["client_input_flushes"] += bool(status & FLUSH_READ)
                if status & FLUSH_WRITE:
                    # Known now; watching on would wake this process at each flush,
                    # just before the client's next write (docs/simulator.md).
                    c["client_flushes_output"] = True
                    watching[k] = set_packet_mode(fd, False)
            if data:
                inbox.append((k, data, servers[k].clock(), _port_baudrate(ptys[k].slave_fd)))
        finally:
            taking = False

    arrivals = _Arrivals.start(ptys, live, take) if len(servers) > 1 else None
    wake = arrivals.fd if arrivals is not None else None
    try:
        while not _term_requested:
            now = servers[0].clock()
            next_s = None
            release_s = None  # the first moment a held request must be served
            for server in servers:
                until_s = server.release_s()
                if until_s is None:
                    continue
                if now >= until_s:
                    server.release()
                else:
                    release_s = until_s if release_s is None else min(release_s, until_s)
            for k, server in enumerate(servers):
                if not server.outbox:
                    continue
                data = b"".join(server.due(now))
                if data and ptys[k].master_fd in live:
                    # Nobody reading the port: the bytes are lost, as on a bus.
                    with contextlib.suppress(BlockingIOError):
                        os.write(ptys[k].master_fd, data)
                if server.outbox:
                    due_s = server.next_write_s()
                    next_s = due_s if next_s is None else min(next_s, due_s)
            quiet = not inbox and next_s is None
            if release_s is not None and (next_s is None or release_s < next_s):
                next_s = release_s
            if inbox:
                timeout_s = 0.0
            elif next_s is not None:
                wait_s = next_s - now
                timeout_s = wait_s - _SPIN_S if wait_s > _SPIN_S else 0.0
            else:
                # Bounded, so a SIGTERM is noticed promptly; no wait with a line to answer.
                timeout_s = 0.0 if b"\n" in pending else 0.2
            listen = [*live, control_in] if quiet else list(live)
            if wake is not None:
                listen.append(wake)
            for fd in select.select(listen, [], [], timeout_s)[0]:
                if fd == control_in:
                    chunk = os.read(control_in, 65536)
                    if not chunk:  # the parent is gone
                        return
                    pending += chunk
                elif fd == wake:  # a signal's `take` put something in the inbox
                    with contextlib.suppress(BlockingIOError, InterruptedError):
                        os.read(wake, 4096)
                else:
                    take(fd)
            if inbox:
                k, data, stamp_s, baudrate = inbox.popleft()
                servers[k].receive(data, stamp_s, baudrate)
                continue
            if b"\n" in pending and not any(server.outbox for server in servers):
                line, pending = pending.split(b"\n", 1)
                for server in servers:
                    server.release()  # what a control operation sees has been served
                action, k = _handle_control(servers, line, control_out)
                for j, server in enumerate(servers):  # a reset: watched again
                    if (ptys[j].packet and not watching[j] and ptys[j].master_fd in live
                            and not server.counters["client_flushes_output"]):
                        taking = True  # no signal's read between the mode and its flag
                        watching[j] = set_packet_mode(ptys[j].master_fd, True)
                        taking = False
                if action == "stop":
                    return
                if action in ("vanish_port", "close") and ptys[k].master_fd in live:
                    servers[k].port_gone = True
                    del live[ptys[k].master_fd]
                    ptys[k].close()
                    servers[k].outbox.clear()
    finally:
        if arrivals is not None:
            arrivals.stop()
        for p in ptys:
            p.close()


class _Arrivals:
    """Several buses in one process: each port signals its arrivals (SIGIO), and the
    handler takes them in (`take`) wherever the loop is, so a request that comes while
    another bus's is being served is stamped when it came, not once that serve is done
    (a 5-servo SYNC READ takes this process 0.1 to 0.2 ms). `fd` is readable after each
    signal, so a wait in `select` ends on it."""

    def __init__(self, wake_r: int, wake_w: int):
        self.fd, self._wake_w = wake_r, wake_w

    @classmethod
    def start(cls, ptys, live: dict[int, int], take: Callable[[int], None]) -> _Arrivals | None:
        """Signalled from now on; None where there is no SIGIO, or this is not the main
        thread (where Python runs signal handlers)."""
        if (not hasattr(signal, "SIGIO") or not hasattr(os, "O_ASYNC")
                or threading.current_thread() is not threading.main_thread()):
            return None
        arrivals = cls(*os.pipe())
        for fd in (arrivals.fd, arrivals._wake_w):
            os.set_blocking(fd, False)

        def on_io(*_) -> None:
            for fd in list(live):
                take(fd)
            with contextlib.suppress(BlockingIOError, InterruptedError):
                os.write(arrivals._wake_w, b"\0")

        signal.signal(signal.SIGIO, on_io)
        for p in ptys:
            fcntl.fcntl(p.master_fd, fcntl.F_SETOWN, os.getpid())
            fcntl.fcntl(p.master_fd, fcntl.F_SETFL,
                        fcntl.fcntl(p.master_fd, fcntl.F_GETFL) | os.O_ASYNC)
        return arrivals

    def stop(self) -> None:
        """No handler from now on (a signal still pending is then ignored), and the wake
        pipe closed; the ports stop signalling as they close."""
        signal.signal(signal.SIGIO, signal.SIG_IGN)
        for fd in (self.fd, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)


_term_requested = False
_TERMIOS_SPEEDS = {getattr(termios, f"B{bps}"): bps
                   for m in MODELS.values() for bps in m.baud_rates.values()
                   if hasattr(termios, f"B{bps}")}
# Linux: a rate with no Bnnn constant (the MX's 2 250 000) is set as BOTHER with the bits
# per second in termios2's c_ospeed (pyserial does so); TCGETS2 reads it back. By hand, as
# Python's termios has no termios2; the request number and the 44-byte layout (4 flag
# words, c_line, 19 c_cc, c_ispeed, c_ospeed) are x86's and ARM's; elsewhere it fails
# and the rate is unknown (None), as before.
_BOTHER = 0o010000
_TCGETS2 = 0x802C542A
_TERMIOS2 = struct.Struct("=4I B19B I I")


def _port_baudrate(slave_fd: int) -> int | None:
    """The baud rate the client set on its end of the pty (None if not one we can read)."""
    code = termios.tcgetattr(slave_fd)[5]
    bps = _TERMIOS_SPEEDS.get(code)
    if bps is None and code == _BOTHER and sys.platform == "linux":
        buf = bytearray(_TERMIOS2.size)
        try:
            fcntl.ioctl(slave_fd, _TCGETS2, buf)
        except OSError:
            return None
        return _TERMIOS2.unpack(buf)[-1] or None
    return bps


def _on_term(*_):
    global _term_requested
    _term_requested = True


def _handle_control(servers: Sequence[BusServer], line: bytes, out: int
                    ) -> tuple[str | None, int]:
    """Answer one control line: (what the serve loop must do, the bus it is for).
    ``stop`` stops the process; with a ``bus``, it closes that bus's port ("close")."""
    msg = json.loads(line)
    op = msg.pop("op")
    k = msg.pop("bus", None)
    if k is not None and not (isinstance(k, int) and 0 <= k < len(servers)):
        _send(out, {"error": f"no bus {k!r} in this process; it serves buses 0.."
                             f"{len(servers) - 1}", "type": "ValueError"})
        return None, 0
    if op == "stop":
        _send(out, {"ok": None})
        return ("stop", 0) if k is None else ("close", k)
    try:
        result = servers[k or 0].control(op, msg)
    except (KeyError, ValueError, TypeError) as exc:
        text = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
        _send(out, {"error": str(text), "type": type(exc).__name__})
        return None, 0
    _send(out, {"ok": None if result == "vanish_port" else result})
    return (result if result == "vanish_port" else None), k or 0


def _send(fd: int, obj) -> None:
    """One line to the parent. A closed pipe (BrokenPipeError) means the parent has gone:
    `main` ends quietly on it."""
    os.write(fd, (json.dumps(obj) + "\n").encode())


def _refuse(obj) -> int:
    """Tell the parent why the server cannot start (if it is still there to hear): 1."""
    with contextlib.suppress(BrokenPipeError):
        _send(1, obj)
    return 1


def main(argv: list[str]) -> int:
    """``python -m sim CONFIG``: CONFIG is JSON, one bus ``{"protocol", "baudrate",
    "servos", "priority"}`` or several, ``{"buses": [{"protocol", "baudrate", "servos"},
    ...], "priority"}``, served by this one process (`serve`).

    The parent gone (its end of the control pipe closed, read or write) ends the server
    quietly, 0: there is nobody left to serve or to tell."""
    try:
        return _main(argv)
    except BrokenPipeError:
        # Nothing more may reach the pipe, the interpreter's exit flush included.
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.close(null)
        return 0


def _main(argv: list[str]) -> int:
    try:
        config = json.loads(argv[0]) if len(argv) == 1 else None
    except json.JSONDecodeError:
        config = None
    if not isinstance(config, dict):  # a person, not `SimulatedBus`: point them at the CLI
        print("python -m sim takes one JSON bus configuration from `sim.SimulatedBus`; "
              "to serve simulated buses yourself, run `spatialkey sim serve --help`",
              file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _on_term)
    specs = config.get("buses", [config])
    servers = []
    for k, spec in enumerate(specs):
        try:
            servers.append(BusServer(spec["protocol"], [tuple(s) for s in spec["servos"]],
                                     int(spec["baudrate"])))
        except (KeyError, ValueError) as exc:
            return _refuse({"error": str(exc), "bus": k})
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when we stop
    _tighten_timer_slack()
    try:
        priority = raise_priority(config.get("priority", "auto"))
    except ValueError as exc:
        return _refuse({"error": str(exc)})
    serve(servers, 0, 1, {"priority": priority.to_json()})
    return 0


def _tighten_timer_slack() -> None:
    """Linux lets a sleeping process wake up to 50 µs late (timer slack) to batch wakeups;
    a reply due in 150 µs cannot spare that. 1 ns for this process only; elsewhere a no-op."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0)


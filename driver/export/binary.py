"""The exported show's binary (docs/export.md): `ShowImage` in, bytes out, and back.

Little-endian throughout. A 48-byte header (magic ``SKSH``, version, the bus's framing,
byte order, baud, tick period, the torque policies and the protocol's registers), a
servo table (id, limits, speed clamp per tick in 1/16 ticks, start tolerance), a cue
table, a take table (data offset, tick count, the first pose), then each take's goal
ticks as a stream of 4-bit codes, tick after tick, servo after servo: how much a servo's
step (its goal minus the tick before's) changed from the step before (the second
difference: smooth motion and a ramp at the speed limit give small numbers, holding gives
zeros), zigzagged (0..14: -7..+7), 15 then n < 15: n + 2 zeros, 15 15 then three nibbles:
a 12-bit zigzagged value. `decode` reads it all back (the tests' oracle
and `describe`'s source).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

MAGIC = b"SKSH"
VERSION = 1
HEADER_BYTES = 48
SERVO_BYTES = 10
CUE_BYTES = 12
NO_TAKE = 0xFFFF
#: The largest change of step one tick may carry (12-bit zigzag).
MAX_DELTA_TICKS = 2047
#: Torque actions, as the profile names them.
ACTIONS = ("hold", "torque_off")

_HEADER = struct.Struct("<4sBBBBIII5BBHHBBHHBBBBHHHH")
assert _HEADER.size == HEADER_BYTES


@dataclass(frozen=True)
class Registers:
    """Where the player finds what it reads and writes, from the protocol's control table."""

    framing: int  # 2: Dynamixel Protocol 2.0; 1: Protocol 1.0 framing (Dynamixel 1.0, Feetech)
    big_endian: bool
    goal_address: int
    goal_bytes: int
    present_address: int
    present_bytes: int
    torque_address: int
    feedback_address: int
    feedback_bytes: int
    feedback_torque: int  # offset of Torque Enable in the feedback block
    feedback_error: int  # offset of the hardware error register; 0xFF: the status error byte
    error_mask: int  # the hardware error bits


@dataclass(frozen=True)
class ServoEntry:
    id: int
    low_ticks: int
    high_ticks: int
    step_q4: int  # the speed clamp: 1/16 ticks per tick
    tolerance_ticks: int  # how far outside its limits a servo may start


@dataclass(frozen=True)
class CueEntry:
    name: str  # not in the binary: show_data.h's comment and the report
    take: int
    loops: int  # plays; 0: until the next GO
    wait_go: bool
    wait_ms: int


@dataclass(frozen=True)
class TakeEntry:
    name: str  # not in the binary
    goal_ticks: np.ndarray  # (T, N) int: what goes on the wire each tick


@dataclass(frozen=True)
class Policies:
    on_exit: str
    on_stop: str
    on_fault: str
    on_torque_lost: str
    on_stall: str


@dataclass(frozen=True)
class ShowImage:
    period_us: int
    baudrate: int
    stall_us: int
    registers: Registers
    policies: Policies
    servos: tuple[ServoEntry, ...]
    takes: tuple[TakeEntry, ...]
    cues: tuple[CueEntry, ...]
    idle: int | None  # the idle take's index


def _zigzag(d: np.ndarray) -> np.ndarray:
    return (d << 1) ^ (d >> 63)


def encode_deltas(goal_ticks: np.ndarray) -> bytes:
    """The nibble stream of ticks 1.. of a (T, N) take (tick 0 is the first pose; the step
    before tick 1 counts as 0)."""
    ticks = np.asarray(goal_ticks, dtype=np.int64)
    steps = np.diff(ticks, axis=0)
    deltas = np.diff(np.vstack([np.zeros((1, ticks.shape[1]), np.int64), steps]),
                     axis=0).ravel()
    if deltas.size and np.abs(deltas).max() > MAX_DELTA_TICKS:
        k = int(np.argmax(np.abs(deltas) > MAX_DELTA_TICKS))
        raise ValueError(f"a goal's step changes by {int(deltas[k])} ticks in one tick (tick "
                         f"{k // ticks.shape[1] + 1}, servo {k % ticks.shape[1]}); the format "
                         f"carries at most {MAX_DELTA_TICKS}")
    z = _zigzag(deltas)
    out: list[int] = []
    i, n = 0, len(z)
    while i < n:
        if z[i] == 0:
            run = 1
            while i + run < n and z[i + run] == 0 and run < 16:
                run += 1
            if run >= 2:
                out += [15, run - 2]
                i += run
                continue
        if z[i] < 15:
            out.append(int(z[i]))
        else:
            v = int(z[i])
            out += [15, 15, v >> 8, (v >> 4) & 15, v & 15]
        i += 1
    if len(out) % 2:
        out.append(0)
    nib = np.array(out, dtype=np.uint8).reshape(-1, 2)
    return ((nib[:, 0] << 4) | nib[:, 1]).astype(np.uint8).tobytes()


def decode_deltas(data: bytes, first: np.ndarray, n_ticks: int) -> np.ndarray:
    """(n_ticks, N) goal ticks from a take's first pose and its nibble stream."""
    first = np.asarray(first, dtype=np.int64)
    n = len(first)
    nibbles = [b >> s & 15 for b in data for s in (4, 0)]
    deltas: list[int] = []
    at, want = 0, (n_ticks - 1) * n
    while len(deltas) < want:
        z = nibbles[at]
        at += 1
        if z == 15:
            x = nibbles[at]
            at += 1
            if x < 15:
                deltas += [0] * (x + 2)
                continue
            z = nibbles[at] << 8 | nibbles[at + 1] << 4 | nibbles[at + 2]
            at += 3
        deltas.append((z >> 1) ^ -(z & 1))
    changes = np.array(deltas[:want], dtype=np.int64).reshape(n_ticks - 1, n)
    steps = np.cumsum(changes, axis=0)
    return np.vstack([first[None, :], first + np.cumsum(steps, axis=0)])


def encode(image: ShowImage) -> bytes:
    r, p = image.registers, image.policies
    n = len(image.servos)
    streams = [encode_deltas(t.goal_ticks) for t in image.takes]
    take_table = HEADER_BYTES + SERVO_BYTES * n + CUE_BYTES * len(image.cues)
    offset = take_table + (8 + 2 * n) * len(image.takes)
    header = _HEADER.pack(
        MAGIC, VERSION, r.framing, int(r.big_endian), n, image.period_us, image.baudrate,
        image.stall_us, *(ACTIONS.index(a) for a in (p.on_exit, p.on_stop, p.on_fault,
                                                     p.on_torque_lost, p.on_stall)),
        r.goal_bytes, r.goal_address, r.present_address, r.present_bytes, r.feedback_bytes,
        r.torque_address, r.feedback_address, r.feedback_torque, r.feedback_error,
        r.error_mask, 0, len(image.cues), len(image.takes),
        NO_TAKE if image.idle is None else image.idle, 0)
    out = bytearray(header)
    for s in image.servos:
        out += struct.pack("<BBHHHH", s.id, 0, s.low_ticks, s.high_ticks, s.step_q4,
                           s.tolerance_ticks)
    for c in image.cues:
        out += struct.pack("<HHIB3x", c.take, c.loops, c.wait_ms, int(c.wait_go))
    for take, stream in zip(image.takes, streams, strict=True):
        ticks = np.asarray(take.goal_ticks, dtype=np.int64)
        out += struct.pack("<II", offset, len(ticks))
        out += struct.pack(f"<{n}H", *ticks[0])
        offset += len(stream)
    for stream in streams:
        out += stream
    return bytes(out)


def decode(data: bytes) -> dict:
    """The binary read back: header fields, servos, cues and each take's goal ticks."""
    if data[:4] != MAGIC:
        raise ValueError("not a spatialkey show (its first bytes are not SKSH)")
    f = _HEADER.unpack_from(data)
    keys = ("magic", "version", "framing", "big_endian", "n", "period_us", "baudrate",
            "stall_us", "on_exit", "on_stop", "on_fault", "on_torque_lost", "on_stall",
            "goal_bytes", "goal_address", "present_address", "present_bytes",
            "feedback_bytes", "torque_address", "feedback_address", "feedback_torque",
            "feedback_error", "error_mask", "reserved", "cues", "takes", "idle", "reserved2")
    head = dict(zip(keys, f, strict=True))
    n = head["n"]
    at = HEADER_BYTES
    servos = [dict(zip(("id", "bus", "low", "high", "step_q4", "tolerance"),
                       struct.unpack_from("<BBHHHH", data, at + SERVO_BYTES * i), strict=True))
              for i in range(n)]
    at += SERVO_BYTES * n
    cues = [dict(zip(("take", "loops", "wait_ms", "wait_go"),
                     struct.unpack_from("<HHIB", data, at + CUE_BYTES * c), strict=True))
            for c in range(head["cues"])]
    at += CUE_BYTES * head["cues"]
    entries = []
    for _ in range(head["takes"]):
        offset, ticks = struct.unpack_from("<II", data, at)
        first = struct.unpack_from(f"<{n}H", data, at + 8)
        entries.append((offset, ticks, first))
        at += 8 + 2 * n
    takes = []
    for k, (offset, ticks, first) in enumerate(entries):
        end = entries[k + 1][0] if k + 1 < len(entries) else len(data)
        takes.append(decode_deltas(data[offset:end], np.array(first), ticks))
    return {"header": head, "servos": servos, "cues": cues, "takes": takes}

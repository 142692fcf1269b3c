"""A Dynamixel Protocol 2.0 SYNC_WRITE packet built once and patched per tick.

Why not the SDK's GroupSyncWrite every tick: per call it rebuilds Python lists
of parameters (clearParam/addParam per servo), copies them into a fresh packet,
runs byte stuffing through a 1 KiB scratch list and a byte-at-a-time CRC loop
in Python. This builder keeps the packet (header, ids, register address) in a
numpy buffer made once, and per tick writes only the goal bytes and the CRC, in
one numba-compiled function (numba is already the live loop's compiler; the goal
bytes and the CRC are written in one pass over the buffer). A packet checked
whole (a reply) goes through `anycrc`'s CRC-16/BUYPASS, in C (binascii's crc_hqx is
a different polynomial). `spatialkey bench --only packet` measures
both; tests check the bytes equal GroupSyncWrite's. The SDK's PortHandler still
does the I/O.

No byte stuffing is ever needed: a goal below 2**20 has its top two bytes at
most 0x0F and 0x00, and an id is at most 0xFC, so FF FF FD cannot appear.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import anycrc
import numpy as np

from spatialkey.jit import kernel

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
INST_SYNC_WRITE = 0x83
MAX_GOAL = (1 << 20) - 1


def _crc_table() -> np.ndarray:
    table = np.zeros(256, dtype=np.uint16)
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        table[i] = crc & 0xFFFF
    return table


CRC_TABLE = _crc_table()


@kernel
def _crc16(packet, end, table):
    crc = 0
    for i in range(end):
        crc = ((crc << 8) ^ table[((crc >> 8) ^ packet[i]) & 0xFF]) & 0xFFFF
    return crc


@kernel
def _patch(packet, first_goal, stride, size, values, max_goal, table):
    """Write `values` into the goal slots and the CRC; False if a value is out of range."""
    for k in range(values.shape[0]):
        v = values[k]
        if v < 0 or v > max_goal:
            return False
        at = first_goal + k * stride
        for b in range(size):
            packet[at + b] = (v >> (8 * b)) & 0xFF
    end = packet.shape[0] - 2
    crc = _crc16(packet, end, table)
    packet[end] = crc & 0xFF
    packet[end + 1] = crc >> 8
    return True


_BUYPASS = anycrc.Model("CRC16-BUYPASS")  # poly 0x8005, init 0, no reflection: the e-manual's


def crc16(data: bytes | bytearray | memoryview | np.ndarray) -> int:
    """Dynamixel Protocol 2.0 CRC (CRC-16/BUYPASS: polynomial 0x8005, init 0)."""
    if isinstance(data, np.ndarray):
        data = data.tobytes()
    return _BUYPASS.calc(data)


class SyncWriteBuilder:
    """SYNC_WRITE of one `size`-byte register at `address` to `ids`, in that order."""

    def __init__(self, address: int, size: int, ids: Sequence[int]):
        if not ids:
            raise ValueError("a sync write needs at least one servo id")
        self.ids = tuple(ids)
        self.size = size
        n = len(self.ids)
        length = 7 + n * (1 + size)  # instruction .. CRC
        head = HEADER + bytes([BROADCAST_ID, length & 0xFF, length >> 8, INST_SYNC_WRITE,
                               address & 0xFF, address >> 8, size & 0xFF, size >> 8])
        self._packet = np.zeros(len(head) + n * (1 + size) + 2, dtype=np.uint8)
        self._packet[:len(head)] = np.frombuffer(head, dtype=np.uint8)
        self._packet[len(head):-2:1 + size] = self.ids
        self._first_goal = len(head) + 1
        self._values = np.zeros(n, dtype=np.int64)

    def build(self, goals: Mapping[int, int] | Sequence[int] | np.ndarray) -> bytes:
        """The packet for these goals: a mapping id → value, or values in `ids` order."""
        values = self._values
        if isinstance(goals, Mapping):
            for k, servo_id in enumerate(self.ids):
                values[k] = goals[servo_id]
        else:
            values[:] = goals  # numpy checks the length
        if not _patch(self._packet, self._first_goal, 1 + self.size, self.size, values,
                      MAX_GOAL, CRC_TABLE):
            raise ValueError(f"sync write goals must lie in 0..{MAX_GOAL}; got {values.tolist()}")
        return self._packet.tobytes()


def warm() -> None:
    """Compile (or load from the cache) and run this module's kernels once, so the first
    goal write of a run compiles nothing: the bus calls it when it opens its port,
    before any servo is touched."""
    SyncWriteBuilder(116, 4, [1]).build([2048])
    crc16(b"\xff\xff\xfd\x00")

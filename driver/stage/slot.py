"""The one place the running loop and the stage meet: a slot in shared memory.

The loop (or teach) writes its latest state into the slot after each tick:
a few array copies, O(1) in the run's length, no lock, no queue, no system
call. The stage, in its own process, reads the slot when it draws a frame and
keeps only the newest: a slow stage or browser can skip states, never hold the
loop up. A separate process, not a thread: viser's server and the scene updates
are Python, and a thread would take the GIL from the loop at the moment a tick
wakes (up to the 5 ms switch interval), which shows in the tick's p99.

Consistency is a sequence lock: the writer makes the counter odd, writes, and
makes it even again; a reader that saw an odd counter, or a different one after
copying, copies again. Stdlib `multiprocessing.shared_memory` holds the bytes
(numpy views on them); no library does a lock-free single-writer slot better.

The page writes back into its own small region the same way: the cursor it is
dragging (for `spatialkey view`) and nothing else; what the page changes in a
teach session goes through commands (`driver.stage.process`).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

# Header fields (float64 each).
SEQ, T_S, TICKS, COUNT, STATE, NOTE_LEN, HEADER = range(7)
#: STATE values: nothing published yet, running, stopped (the note says why).
IDLE, RUNNING, STOPPED = 0.0, 1.0, 2.0
NOTE_BYTES = 1024
#: Servo arrays, each (N,): command ticks, present ticks, goal at read, load %, °C,
#: hardware error bits, torque (1 on, 0 off, NaN unknown).
SERVO_FIELDS = ("command", "present", "goal_at_read", "load", "temperature", "error", "torque")


@dataclass(frozen=True)
class Frame:
    """One consistent copy of the slot."""

    t_s: float
    ticks: int
    state: float
    note: str
    cursors: np.ndarray  # (L, 3)
    servo: dict  # field of SERVO_FIELDS -> (N,) float
    start_s: np.ndarray  # tick stats ring, as `driver.tickstats.TickStats` keeps it
    busy_s: np.ndarray
    read: np.ndarray
    count: int  # ticks added to the ring


class Slot:
    """The shared block for `n_servos` servos and `n_layers` layers. ``name=None`` makes
    one (the owner unlinks it at `close`); a name attaches to an existing one."""

    def __init__(self, n_servos: int, n_layers: int, ring: int, name: str | None = None):
        self.n_servos, self.n_layers, self.ring = n_servos, n_layers, ring
        n = HEADER + 3 * ring + 3 * n_layers + len(SERVO_FIELDS) * n_servos
        page = 1 + 4 * n_layers  # seq, then per layer: dragged yet, cursor
        size = 8 * (n + page) + NOTE_BYTES
        self.owner = name is None
        self._shm = shared_memory.SharedMemory(name=name, create=self.owner,
                                               size=size if self.owner else 0)
        buf = self._shm.buf
        self._a = np.ndarray((n,), dtype=np.float64, buffer=buf)
        self._page = np.ndarray((page,), dtype=np.float64, buffer=buf, offset=8 * n)
        self._note = np.ndarray((NOTE_BYTES,), dtype=np.uint8, buffer=buf,
                                offset=8 * (n + page))
        if self.owner:
            self._a[:] = 0.0
            self._page[:] = 0.0
            self._a[HEADER + 3 * ring + 3 * n_layers:] = np.nan
        at = HEADER
        self._start = self._a[at:at + ring]
        self._busy = self._a[at + ring:at + 2 * ring]
        self._read = self._a[at + 2 * ring:at + 3 * ring]
        at += 3 * ring
        self._cursors = self._a[at:at + 3 * n_layers].reshape(n_layers, 3)
        at += 3 * n_layers
        self._servo = {f: self._a[at + k * n_servos:at + (k + 1) * n_servos]
                       for k, f in enumerate(SERVO_FIELDS)}

    @property
    def name(self) -> str:
        return self._shm.name

    def spec(self) -> tuple[int, int, int, str]:
        """What another process needs to attach: Slot(*spec)."""
        return self.n_servos, self.n_layers, self.ring, self.name

    # --- the writer's side (the loop's thread) -------------------------------------------

    @contextlib.contextmanager
    def writing(self):
        """Write the slot's arrays inside this; readers never see half of it."""
        self._a[SEQ] += 1.0
        try:
            yield self
        finally:
            self._a[SEQ] += 1.0

    def set_tick(self, t_s: float, ticks: int, count: int) -> None:
        self._a[T_S], self._a[TICKS], self._a[COUNT] = t_s, ticks, count
        self._a[STATE] = RUNNING

    def set_ring(self, i: int, start_s: float, busy_s: float, read: bool) -> None:
        self._start[i], self._busy[i], self._read[i] = start_s, busy_s, read

    @property
    def cursors(self) -> np.ndarray:
        return self._cursors

    @property
    def servo(self) -> dict:
        return self._servo

    def set_note(self, text: str, stopped: bool = False) -> None:
        data = text.encode()[:NOTE_BYTES]
        self._note[:len(data)] = np.frombuffer(data, dtype=np.uint8)
        self._a[NOTE_LEN] = len(data)
        if stopped:
            self._a[STATE] = STOPPED

    # --- the reader's side (the stage's process) -----------------------------------------

    def seq(self) -> float:
        return float(self._a[SEQ])

    def read(self, tries: int = 100, ring: bool = False) -> Frame | None:
        """A consistent copy, or None if the writer kept it busy for `tries` copies. The
        tick stats ring (large) only with `ring`; else its arrays are empty."""
        at, n_l, n_s = HEADER + 3 * self.ring, self.n_layers, self.n_servos
        for _ in range(tries):
            before = self._a[SEQ]
            if before % 2:
                continue
            head = self._a[:HEADER].copy()
            rest = self._a[at:].copy()
            stats = self._a[HEADER:at].copy() if ring else np.zeros(0)
            note = bytes(self._note[:int(head[NOTE_LEN])])
            if self._a[SEQ] != before:
                continue
            n = len(stats) // 3
            return Frame(
                t_s=float(head[T_S]), ticks=int(head[TICKS]), state=float(head[STATE]),
                note=note.decode(errors="replace"),
                cursors=rest[:3 * n_l].reshape(n_l, 3),
                servo={f: rest[3 * n_l + k * n_s:3 * n_l + (k + 1) * n_s]
                       for k, f in enumerate(SERVO_FIELDS)},
                start_s=stats[:n], busy_s=stats[n:2 * n], read=stats[2 * n:].astype(bool),
                count=int(head[COUNT]))
        return None

    # --- the page's region: a cursor dragged on the page ---------------------------------

    def put_page_cursor(self, cursor, layer: int = 0) -> None:
        at = 1 + 4 * layer
        self._page[0] += 1.0
        self._page[at] = 1.0
        self._page[at + 1:at + 4] = cursor
        self._page[0] += 1.0

    def page_cursor(self, layer: int = 0) -> np.ndarray | None:
        """The cursor last dragged on the page for `layer`, or None before it was."""
        at = 1 + 4 * layer
        for _ in range(100):
            before = self._page[0]
            if before % 2:
                continue
            got = self._page.copy()
            if self._page[0] == before:
                return got[at + 1:at + 4] if got[at] else None
        return None

    def close(self) -> None:
        # Views first: SharedMemory.close refuses while numpy arrays export the buffer.
        self._a = self._page = self._note = self._start = self._busy = self._read = None
        self._cursors = None
        self._servo = {}
        with contextlib.suppress(BufferError):
            self._shm.close()
        if self.owner:
            with contextlib.suppress(FileNotFoundError):
                self._shm.unlink()

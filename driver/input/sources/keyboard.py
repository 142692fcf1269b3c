"""``keyboard``: arrows move the cursor in x and y, PgUp/PgDn in z, in the terminal;
space/Enter capture a key. Also the terminal's ``q`` beside any other source (`QuitKey`).

Arrow keys nudge a target the cursor slews to, so no key press is a jump; Shift makes a
press a fine step, Alt or Ctrl a coarse one. The terminal is left as it was found on
close and at exit.
"""

from __future__ import annotations

import atexit
import os
from collections.abc import Callable

import numpy as np

from driver.errors import InputError
from driver.input import mapping
from driver.input.base import InputSource, InputState, WithAction
from driver.input.config import InputConfig

SPEC = "keyboard"


def make(arg: str, config: InputConfig, clock: Callable[[], float], backend) -> InputSource:
    return KeyboardSource(config.settings_for("keyboard"), clock)


KEY_SEQUENCES = {
    b"\x1b[A": "up", b"\x1b[B": "down", b"\x1b[C": "right", b"\x1b[D": "left",
    b"\x1bOA": "up", b"\x1bOB": "down", b"\x1bOC": "right", b"\x1bOD": "left",
    b"\x1b[5~": "pgup", b"\x1b[6~": "pgdn", b"\x1b[3~": "delete",
    b" ": "space", b"\r": "enter", b"\n": "enter", b"\x7f": "backspace",
}
# The same keys with a modifier, as xterm-style terminals send them (CSI 1;m A, CSI 5;m ~):
# Shift (m = 2) moves a fine step, Alt (3) or Ctrl (5) a coarse one.
KEY_MODIFIERS = {2: "fine", 3: "coarse", 5: "coarse"}
for _mod, _size in KEY_MODIFIERS.items():
    for _final, _name in zip("ABCD", ("up", "down", "right", "left"), strict=True):
        KEY_SEQUENCES[f"\x1b[1;{_mod}{_final}".encode()] = f"{_size}-{_name}"
    for _code, _name in (("5", "pgup"), ("6", "pgdn")):
        KEY_SEQUENCES[f"\x1b[{_code};{_mod}~".encode()] = f"{_size}-{_name}"
KEY_NUDGES = {"left": (0, -1), "right": (0, 1), "down": (1, -1), "up": (1, 1),
              "pgdn": (2, -1), "pgup": (2, 1)}
KEY_ACTIONS = {"space": "set_key", "enter": "set_key", "delete": "delete_key",
               "backspace": "delete_key", "r": "record", "t": "teach", "c": "recenter",
               "h": "set_home", "e": "estop", "q": "quit",
               # teach's keyboard-only edits (the terminal is the cursor's; see driver.teach)
               "u": "undo", "m": "move_key", "l": "list_keys", "w": "where",
               # teach --sim / calibrate --sim: a simulated servo moved by hand (driver.bringup.posing)
               "[": "pose_prev", "]": "pose_next", ",": "pose_minus", ".": "pose_plus",
               "<": "pose_minus10", ">": "pose_plus10"}
KEYBOARD_STEP_BOX = 0.05  # one arrow press moves the target this share of the box width
#: How much a Shift (fine) or Alt/Ctrl (coarse) press moves, against a plain one.
KEYBOARD_STEP_SCALE = {"": 1.0, "fine": 0.1, "coarse": 5.0}


def _read_waiting(fd: int) -> bytes:
    """Every byte the terminal `fd` holds now, without waiting for more."""
    import select

    data = b""
    while select.select([fd], [], [], 0)[0]:
        chunk = os.read(fd, 1024)
        if not chunk:
            break
        data += chunk
    return data


def decode_keys(buffer: bytes) -> tuple[list[str], bytes]:
    """Terminal bytes → key names, and the tail of an escape sequence cut off mid-read."""
    keys, i = [], 0
    while i < len(buffer):
        for seq, name in KEY_SEQUENCES.items():
            if buffer.startswith(seq, i):
                keys.append(name)
                i += len(seq)
                break
        else:
            if buffer[i] == 0x1B:
                rest = buffer[i:]
                if any(seq.startswith(rest) for seq in KEY_SEQUENCES):
                    return keys, rest  # incomplete sequence: finish it next read
                # an unknown escape sequence: skip through its final byte
                j = i + 2 if rest[1:2] in (b"[", b"O") else i + 1
                while j < len(buffer) and not 0x40 <= buffer[j] <= 0x7E:
                    j += 1
                i = j + 1
                continue
            char = chr(buffer[i])
            if char.isprintable():
                keys.append(char.lower())
            i += 1
    return keys, b""


class KeyboardSource(InputSource):
    """Arrow keys nudge a target; the cursor slews to it, so no key press is a jump."""

    kind = "keyboard"
    description = "the keyboard"
    estop = "the e key"
    quit_key = True

    def __init__(self, settings: mapping.MapSettings, clock: Callable[[], float],
                 fd: int | None = None):
        super().__init__(settings, clock)
        import termios
        import tty

        self._fd, self._saved = (0 if fd is None else fd), None
        if not os.isatty(self._fd):
            raise InputError("the keyboard input needs a terminal; run spatialkey in one, "
                             "or use --input figure8 / script:FILE")
        self._saved = termios.tcgetattr(self._fd)
        tty.setcbreak(self._fd)
        atexit.register(self.close)  # a crash must not leave the terminal without echo
        self._pending = b""
        self.target = self.state.cursor

    def poll(self, now_s: float) -> InputState:
        keys, self._pending = decode_keys(self._pending + _read_waiting(self._fd))
        step = 2.0 * self.settings.half_box * KEYBOARD_STEP_BOX
        target = self.target.copy()
        for key in keys:
            size, _, base = key.rpartition("-")
            if base in KEY_NUDGES and size in KEYBOARD_STEP_SCALE:
                axis, sign = KEY_NUDGES[base]
                target[axis] += sign * step[axis] * KEYBOARD_STEP_SCALE[size]
        if keys:
            target = self._on_grid(target, step * KEYBOARD_STEP_SCALE["fine"])
        actions = tuple(KEY_ACTIONS[k] for k in keys if k in KEY_ACTIONS)
        return self._slew(now_s, mapping.clamp(target, self.settings), actions)

    def _on_grid(self, target: np.ndarray, fine: np.ndarray) -> np.ndarray:
        """`target` on the fine step's grid about the box's centre, and without float
        dust (ten 0.1 steps are 1.0, not 0.9999999999999999): a key taught there is
        stored at the place the performer stepped to."""
        center = (self.settings.lo + self.settings.hi) / 2.0
        on = center + np.round((target - center) / fine) * fine
        return np.round(on, 9)

    def close(self) -> None:
        if self._saved is not None:
            saved, self._saved = self._saved, None
            atexit.unregister(self.close)
            _restore(self._fd, saved)


def _restore(fd: int, saved: list) -> None:
    """Put the terminal `fd` back in the mode `saved` (``termios.tcgetattr``)."""
    import errno
    import termios

    try:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
    except termios.error as exc:
        if exc.args[:1] != (errno.EIO,):
            raise  # EIO: the terminal hung up (its window closed): no mode to restore


class QuitKey:
    """The terminal's ``q`` for a run whose input is not the keyboard (a 3D mouse, a script,
    a recording), so every live screen quits the same way. Off a terminal it reads
    nothing; it leaves the terminal as it found it (`close`, also at exit)."""

    def __init__(self, fd: int = 0):
        self._fd, self._saved, self._pending = fd, None, b""
        if not os.isatty(fd):
            return
        import termios
        import tty

        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)  # single keys, no echo over the status panel
        atexit.register(self.close)

    @property
    def active(self) -> bool:
        return self._saved is not None

    def pressed(self) -> bool:
        """True if q was pressed since the last call."""
        return "q" in self.keys()

    def keys(self) -> list[str]:
        """The keys (`KEY_SEQUENCES`' names, or the character) pressed since the last call."""
        if self._saved is None:
            return []
        keys, self._pending = decode_keys(self._pending + _read_waiting(self._fd))
        return keys

    def wrap(self, source):
        """`source` with ``quit`` among its actions when q is pressed."""
        return _WithQuitKey(source, "quit", self.pressed)

    def close(self) -> None:
        if self._saved is not None:
            saved, self._saved = self._saved, None
            atexit.unregister(self.close)
            _restore(self._fd, saved)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _WithQuitKey(WithAction):
    """An input source, and the terminal's q (`QuitKey`) as its ``quit`` action."""

    quit_key = True

"""The performer's 3D cursor: every input source behind one `poll(now_s)`.

`open_source(spec, config, clock)` returns an `InputSource`; each tick the
live loop calls ``poll(now_s)`` and gets an `InputState` (cursor, button
bitmask, edge-triggered actions). Specs:

- ``spacemouse[:SELECTOR]``: a 3Dconnexion 3D mouse, rate mode by default.
- ``joystick[:SELECTOR]``: any HID joystick or gamepad, read through its report
  descriptor (`driver.input.hid`), position mode by default.
  SELECTOR is ``vvvv:pppp`` (hex ids) or a device path; default: the first found.
- ``keyboard``: arrows, PgUp/PgDn in the terminal; space/Enter capture a key.
- ``script:FILE``: a cursor path from CSV or JSON Lines (`t, x, y, z, buttons`).
- ``figure8``: a smooth, deterministic 3D figure-eight inside the cursor box.

Sources never raise on a bad report: it is skipped and counted in `stats`.
A device that vanishes raises `InputError`, because a cursor that silently
freezes (or keeps integrating) while the figure moves is worse than a stop.
A 3D mouse that stops reporting while deflected, without vanishing (a stalled
device or wireless link), has its axes taken as at rest after `stale_after_s`
(0.25 s by default), counted in ``stats["stale"]``: a real one reports every
8 ms while deflected, held still or not. Over evdev the kernel drops repeated
values, which is why spacenavd needs a repeat; hidraw passes every report on.
"""

from __future__ import annotations

import atexit
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from driver.errors import InputError
from driver.input import mapping
from driver.input.config import InputConfig
from driver.input.devices import (
    PRO_LAYOUT,
    REPORT_QUIRKS,
    SPACEMOUSE_AXES,
    SPACEMOUSE_FULL_SCALE,
    DeviceInfo,
    HidapiBackend,
    HidBackend,
    HidHandle,
    recognise,
    spacemouse_decoder,
    spacemouse_model,
)
from driver.input.hid import parse_descriptor

__all__ = ["InputSource", "InputState", "open_source"]


@dataclass(frozen=True)
class InputState:
    cursor: np.ndarray  # (3,), inside the cursor box
    buttons: int  # bit n-1 = button n held
    actions: tuple[str, ...]  # bound actions whose button was pressed since the last poll


class InputSource:
    """Base: a context manager with an idempotent `close`."""

    kind = "source"
    description = ""
    quit_key = False  # q on the terminal quits (the keyboard, or a `QuitKey` beside it)
    duration_s: float | None = None  # a scripted path's length; None = open-ended

    def __init__(self, settings: mapping.MapSettings, clock: Callable[[], float]):
        self.settings = settings
        self.state = mapping.initial_state(settings)
        self._last_s = clock()
        self.stats = {"reports": 0, "skipped": 0, "ignored": 0, "stale": 0, "last_error": ""}

    def poll(self, now_s: float) -> InputState:
        raise NotImplementedError

    @property
    def estop(self) -> str:
        """How the performer stops the figure from this input ("" if it cannot)."""
        return mapping.binding_of(self.settings, "estop")

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _advance(self, now_s: float, defl: np.ndarray, buttons: int,
                 extra: tuple[str, ...] = ()) -> InputState:
        dt_s, self._last_s = now_s - self._last_s, now_s
        self.state, actions = mapping.step(self.settings, self.state, defl, buttons, dt_s, extra)
        return InputState(self.state.cursor, buttons, actions)


class HidSource(InputSource):
    """A HID device: drain every pending report, merge the values, map them."""

    def __init__(self, handle: HidHandle, decode: Callable[[bytes], dict | None],
                 ranges: dict[str, tuple[float, float]], settings: mapping.MapSettings,
                 clock: Callable[[], float], kind: str, description: str,
                 stale_after_s: float = 0.0):
        super().__init__(settings, clock)
        self._handle, self._decode, self._ranges = handle, decode, ranges
        self.kind, self.description = kind, description
        self.values: dict[str, int | None] = {}
        self._buttons = 0
        self._used = tuple(a.source for a in settings.axes)
        self._stale_after_s, self._axes_at_s = stale_after_s, self._last_s

    def poll(self, now_s: float) -> InputState:
        if self._handle is None:
            raise InputError(f"{self.description}: polled after close()")
        for report in self._handle.drain():
            try:
                decoded = self._decode(report)
            except InputError as exc:
                self.stats["skipped"] += 1
                self.stats["last_error"] = str(exc)
                continue
            if decoded is None:
                self.stats["ignored"] += 1
                continue
            self.stats["reports"] += 1
            self.values.update(decoded)
            if any(name in decoded for name in self._used):
                self._axes_at_s = now_s
            if any(k.startswith("button") for k in decoded):
                self._buttons = sum(v << (int(k[6:]) - 1) for k, v in self.values.items()
                                    if k.startswith("button") and v)
        if (self._stale_after_s and now_s - self._axes_at_s > self._stale_after_s
                and any(self.values.get(name) for name in self._used)):
            for name in self._used:
                self.values.pop(name, None)
            self.stats["stale"] += 1
        normalized = {}
        for name in self._used:
            value = self.values.get(name)
            if value is not None:
                normalized[name] = mapping.normalize(value, *self._ranges[name])
        return self._advance(now_s, mapping.deflection(self.settings, normalized), self._buttons)

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


# --- keyboard ------------------------------------------------------------------------------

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
               "u": "undo", "m": "move_key", "l": "list_keys",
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
    description = "keyboard (arrows x/y, PgUp/PgDn z, space/Enter set key)"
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
        self.target = mapping.clamp(target, self.settings)
        actions = tuple(KEY_ACTIONS[k] for k in keys if k in KEY_ACTIONS)
        # Deflection that reaches the target this tick without overshoot, capped at full speed.
        dt_s = min(max(now_s - self._last_s, 1e-6), mapping.MAX_STEP_S)
        defl = np.clip((self.target - self.state.cursor) / (self.settings.full_speed * dt_s),
                       -1.0, 1.0)
        out = self._advance(now_s, defl, 0, actions)
        if "recenter" in actions or "set_home" in actions:
            self.target = self.state.cursor
        return out

    def _on_grid(self, target: np.ndarray, fine: np.ndarray) -> np.ndarray:
        """`target` on the fine step's grid about the box's centre, and without float
        dust (ten 0.1 steps are 1.0, not 0.9999999999999999): a key taught there is
        stored at the place the performer stepped to."""
        center = (self.settings.lo + self.settings.hi) / 2.0
        on = center + np.round((target - center) / fine) * fine
        return np.round(on, 9)

    def close(self) -> None:
        if self._saved is not None:
            import errno
            import termios

            saved, self._saved = self._saved, None
            atexit.unregister(self.close)
            try:
                termios.tcsetattr(self._fd, termios.TCSADRAIN, saved)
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
        if self._saved is None:
            return False
        keys, self._pending = decode_keys(self._pending + _read_waiting(self._fd))
        return "q" in keys

    def wrap(self, source):
        """`source` with ``quit`` among its actions when q is pressed."""
        return _WithQuitKey(source, self)

    def close(self) -> None:
        KeyboardSource.close(self)  # the same restore, EIO-tolerant

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _WithQuitKey:
    """An input source, and the terminal's q (`QuitKey`) as its ``quit`` action."""

    quit_key = True

    def __init__(self, source, keys: QuitKey):
        self._source, self._keys = source, keys

    def __getattr__(self, name):
        return getattr(self._source, name)

    def poll(self, now_s: float) -> InputState:
        state = self._source.poll(now_s)
        if self._keys.pressed():
            return InputState(state.cursor, state.buttons, (*state.actions, "quit"))
        return state


# --- scripted paths ------------------------------------------------------------------------

class PathSource(InputSource):
    """A cursor that is a function of time; buttons still fire actions.

    Time 0 is the first poll, not the open: setup between the two (starting a
    simulator, a bumpless start) must not eat the start of the path.
    """

    def __init__(self, settings: mapping.MapSettings, clock: Callable[[], float],
                 path: Callable[[float], tuple[np.ndarray, int]], kind: str, description: str,
                 duration_s: float | None):
        super().__init__(settings, clock)
        self._t0_s: float | None = None
        self._path = path
        self.kind, self.description, self.duration_s = kind, description, duration_s

    def poll(self, now_s: float) -> InputState:
        if self._t0_s is None:
            self._t0_s = now_s
        cursor, buttons = self._path(now_s - self._t0_s)
        actions = mapping.bound_actions(self.settings, mapping.edges(self.state.buttons, buttons),
                                        buttons)
        cursor = mapping.clamp(cursor, self.settings)
        self.state = mapping.MapState(cursor=cursor, home=self.state.home, buttons=buttons)
        self._last_s = now_s
        return InputState(cursor, buttons, actions)


def figure8_path(settings: mapping.MapSettings, period_s: float = 8.0):
    """x = sin ωt, y = sin 2ωt, z = -cos 2ωt / 2, scaled into the box: smooth and periodic."""
    center = (settings.lo + settings.hi) / 2.0
    amp = 0.8 * settings.half_box
    omega = 2.0 * math.pi / period_s

    def at(t_s: float) -> tuple[np.ndarray, int]:
        a = omega * t_s
        return center + amp * np.array([math.sin(a), math.sin(2 * a), -0.5 * math.cos(2 * a)]), 0

    return at


def load_script(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A cursor script → (t (n,), xyz (n,3), buttons (n,)); errors name the file and line.

    CSV: a header naming t, x, y, z and optionally buttons, then one row per
    sample; JSON Lines: one object per line with those keys. Lines starting
    with ``#`` and blank lines are skipped. Times must increase.
    """
    from spatialkey.files import parse_json

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the cursor script ({exc.strerror})") from exc
    rows: list[tuple[int, dict]] = []
    lines = [(n, s.strip()) for n, s in enumerate(text.splitlines(), 1)]
    lines = [(n, s) for n, s in lines if s and not s.startswith("#")]
    if not lines:
        raise InputError(f"{path}: the cursor script has no samples; add lines of t, x, y, z")
    if lines[0][1].startswith("{"):
        for n, s in lines:
            try:
                row = parse_json(s)
            except json.JSONDecodeError as exc:
                raise InputError(f"{path} line {n}: not valid JSON ({exc.msg})") from exc
            if not isinstance(row, dict):
                raise InputError(f"{path} line {n}: expected an object with t, x, y, z")
            rows.append((n, row))
    else:
        header = [h.strip() for h in lines[0][1].split(",")]
        missing = [k for k in ("t", "x", "y", "z") if k not in header]
        if missing:
            raise InputError(f"{path} line {lines[0][0]}: the CSV header must name t, x, y, z "
                             f"(and optionally buttons); missing {', '.join(missing)}")
        for n, s in lines[1:]:
            cells = [c.strip() for c in s.split(",")]
            if len(cells) != len(header):
                raise InputError(f"{path} line {n}: {len(cells)} values, the header has "
                                 f"{len(header)}")
            rows.append((n, dict(zip(header, cells, strict=True))))
        if not rows:
            raise InputError(f"{path}: the cursor script has a header but no samples; add "
                             f"lines of {', '.join(header)} after it")
    t, xyz, buttons = [], [], []
    for n, row in rows:
        try:
            values = [float(row[k]) for k in ("t", "x", "y", "z")]
            pressed = int(row.get("buttons", 0) or 0)
        except KeyError as exc:
            raise InputError(f"{path} line {n}: missing {exc.args[0]!r}") from exc
        except (TypeError, ValueError) as exc:
            raise InputError(f"{path} line {n}: t, x, y, z must be numbers and buttons an "
                             f"integer bitmask ({exc})") from exc
        if not all(math.isfinite(v) for v in values) or pressed < 0:
            raise InputError(f"{path} line {n}: values must be finite, buttons >= 0")
        if t and values[0] <= t[-1]:
            raise InputError(f"{path} line {n}: t = {values[0]:g} does not increase "
                             f"(previous {t[-1]:g})")
        t.append(values[0])
        xyz.append(values[1:])
        buttons.append(pressed)
    return np.array(t), np.array(xyz), np.array(buttons, dtype=np.int64)


def script_path(t: np.ndarray, xyz: np.ndarray, buttons: np.ndarray):
    """Linear in time between samples, held before the first and after the last; buttons step."""

    def at(t_s: float) -> tuple[np.ndarray, int]:
        cursor = np.array([np.interp(t_s, t, xyz[:, i]) for i in range(3)])
        index = int(np.searchsorted(t, t_s, side="right")) - 1
        return cursor, int(buttons[max(index, 0)]) if index >= 0 else 0

    return at


# --- opening -------------------------------------------------------------------------------

def _matches(info: DeviceInfo, selector: str) -> bool:
    return selector.lower() == info.ids or selector.encode() == info.path


def _open_hid(kind: str, selector: str | None, config: InputConfig,
              clock: Callable[[], float], backend: HidBackend) -> HidSource:
    infos = backend.enumerate()
    if selector:
        infos = [i for i in infos if _matches(i, selector)]
        if not infos:
            raise InputError(f"no HID device matches {selector!r}; `spatialkey devices` lists "
                             "what is attached (vvvv:pppp in hex, or a path)")
    if kind == "spacemouse":
        found = [i for i in infos if spacemouse_model(i) is not None]
        if not found:
            raise InputError("no 3Dconnexion 3D mouse found; plug one in and check "
                             "`spatialkey devices`, or use --input joystick, keyboard or figure8")
        # One mouse may show several interfaces; the multi-axis controller one carries motion.
        info = sorted(found, key=lambda i: (i.usage_page, i.usage) != (1, 8))[0]
        model = spacemouse_model(info)
        defaults = "spacemouse-pro" if (info.vendor_id, info.product_id) in PRO_LAYOUT \
            else "spacemouse"
        handle = backend.open(info)
        try:
            descriptor = _descriptor(handle, info)
            decode = spacemouse_decoder(descriptor, info.ids)
            handle.read_size = descriptor.max_report_bytes
            settings = config.settings_for(defaults, SPACEMOUSE_AXES)
        except Exception:
            handle.close()  # a bad descriptor or [input] table must not leak the device
            raise
        full = (-SPACEMOUSE_FULL_SCALE, SPACEMOUSE_FULL_SCALE)
        return HidSource(handle, decode, dict.fromkeys(SPACEMOUSE_AXES, full), settings,
                         clock, "spacemouse", f"{model} {info.ids}",
                         config.stale_after_for(defaults))
    candidates = [i for i in infos if spacemouse_model(i) is None or selector]
    denied = refused = 0
    for info in candidates:
        if not selector:
            found = recognise(info, backend)
            denied += found.denied
            refused += bool(found.problem) and not found.denied
            if found.kind != "joystick":
                continue
        handle = backend.open(info)
        try:
            return _joystick_source(handle, info, config, clock)
        except Exception:
            handle.close()  # a bad descriptor or [input] table must not leak the device
            raise
    hints = []
    if denied:
        hints.append(f"{denied} HID device(s) could not be opened: install the udev rule "
                     "`spatialkey devices` prints")
    if refused:
        hints.append(f"{refused} HID device(s) declare a report descriptor spatialkey "
                     "refuses, which no permission changes: `spatialkey devices` says why")
    hint = f" ({'; '.join(hints)})" if hints else ""
    raise InputError(f"no HID joystick or gamepad found{hint}; plug one in and check "
                     "`spatialkey devices`, or use --input keyboard or figure8")


def _descriptor(handle: HidHandle, info: DeviceInfo):
    """The device's parsed report descriptor; a refusal names the device."""
    data = handle.report_descriptor()  # its errors name the device already
    try:
        return parse_descriptor(data)
    except InputError as exc:
        raise InputError(f"HID device {info.ids} ({info.product or 'no name'}): {exc}") from exc


def _joystick_source(handle: HidHandle, info: DeviceInfo, config: InputConfig,
                     clock: Callable[[], float]) -> HidSource:
    descriptor = _descriptor(handle, info)
    if not descriptor.axes:
        raise InputError(f"HID device {info.ids} has no axes in its report descriptor; "
                         "it cannot move the cursor")
    handle.read_size = descriptor.max_report_bytes
    settings = config.settings_for("joystick", descriptor.axes,
                                   [int(b[6:]) for b in descriptor.buttons])
    ranges = {a: descriptor.logical_range(a) for a in descriptor.axes}
    quirk = REPORT_QUIRKS.get((info.vendor_id, info.product_id))
    decode = descriptor.decode if quirk is None else (
        lambda report: descriptor.decode(quirk(report)))
    return HidSource(handle, decode, ranges, settings, clock, "joystick",
                     f"{info.product or 'joystick'} {info.ids}",
                     config.stale_after_for("joystick"))


def open_source(spec: str | None, config: InputConfig | None = None,
                clock: Callable[[], float] = time.monotonic, *,
                backend: HidBackend | None = None) -> InputSource:
    """Open the input named by `spec` (default: the config's `source`, else spacemouse)."""
    config = config or InputConfig()
    spec = spec or config.source or "spacemouse"
    name, _, arg = spec.partition(":")
    if name in ("spacemouse", "joystick"):
        return _open_hid(name, arg or config.device, config, clock,
                         backend if backend is not None else HidapiBackend())
    if name == "keyboard":
        return KeyboardSource(config.settings_for("keyboard"), clock)
    settings = config.settings_for("script")
    if name == "figure8":
        return PathSource(settings, clock, figure8_path(settings), "figure8",
                          "built-in figure-eight", None)
    if name == "script" and arg:
        t, xyz, buttons = load_script(arg)
        return PathSource(settings, clock, script_path(t, xyz, buttons), "script",
                          f"script {arg}", float(t[-1]))
    raise InputError(f"unknown input {spec!r}; use spacemouse, joystick, keyboard, figure8, "
                     "script:FILE or recording:FILE[#LAYER] (perform and teach)")

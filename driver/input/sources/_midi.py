"""What the MIDI sources share (`midi`, `midi-file`): the ``[input.midi]`` table
(`parse_midi_table`, a `MidiMap`), the byte framing (`MidiReader`: running status,
SysEx and real-time bytes, stray and undefined bytes) and `MidiSource`, which maps what
arrived to the cursor.

A control is written ``cc:CH:N`` (channel 1-16, controller 0-127), ``cc14:CH:N`` (a
14-bit pair: MSB controller N 0-31, LSB N + 32), ``pitch:CH`` (pitch bend) or
``note:CH:N``. Axes are absolute: 0..127 (0..16383, -8192..8191) spans the cursor box on
that axis; a control not yet heard leaves its axis at home, and one that goes quiet
leaves it where it is. A jump is slewed: the cursor moves at most ``speed_box_per_s``
box widths per second. A note is held from note-on to note-off (or velocity 0), a CC
while its value is 64 or more; buttons fire the mapping's actions, chords included.

Bad input never raises: each kind of thing not used is counted in ``stats["midi"]`` and
the first of each kind kept, in words, in `MidiSource.problems`, and said once, on
standard error, when the source closes.
"""

from __future__ import annotations

import difflib
import math
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from driver.errors import InputError, ProfileError
from driver.input import mapping
from driver.input.base import InputSource, InputState
from driver.input.config import CURSOR_AXES, InputConfig

#: The [input.midi] keys besides the axes and the controls bound to actions.
TABLE_KEYS = ("port", "speed_box_per_s")
#: A jump in a control reaches the cursor at this many box widths per second, at most.
DEFAULT_SPEED_BOX_PER_S = 8.0
#: Without an [input.midi] table: x from the modulation wheel on channel 1.
DEFAULT_AXES = MappingProxyType({"x": "cc:1:1"})

CC, NOTE_ON, NOTE_OFF, PITCH = 0xB0, 0x90, 0x80, 0xE0
# Data bytes after each channel status (its high nibble) and system common status.
_DATA_LEN = {0x80: 2, 0x90: 2, 0xA0: 2, 0xB0: 2, 0xC0: 1, 0xD0: 1, 0xE0: 2,
             0xF1: 1, 0xF2: 2, 0xF3: 1, 0xF6: 0}
_SYSEX, _SYSEX_END = 0xF0, 0xF7
_REALTIME = frozenset((0xF8, 0xFA, 0xFB, 0xFC, 0xFE, 0xFF))  # clock, start ... reset

#: The kinds of unused input `MidiSource` counts, and what each is in words.
PROBLEMS = MappingProxyType({
    "unmapped": "a message no [input.midi] key names",
    "sysex": "a SysEx message (ignored)",
    "realtime": "a real-time message (clock, start, stop: ignored)",
    "system": "a system common message (ignored)",
    "stray": "a data byte with no status before it (dropped)",
    "undefined": "an undefined status byte (dropped)",
    "truncated": "a message cut short by a new status byte (dropped)",
})


@dataclass(frozen=True)
class Control:
    """One MIDI control: ``kind`` cc, cc14, pitch or note; ``channel`` 0-15."""

    kind: str
    channel: int
    number: int = 0

    @property
    def text(self) -> str:
        if self.kind == "pitch":
            return f"pitch:{self.channel + 1}"
        return f"{self.kind}:{self.channel + 1}:{self.number}"

    @property
    def span(self) -> tuple[float, float]:
        """The raw values that span the box (pitch bend: -8191 and +8191, so 0 is centre)."""
        return {"cc": (0.0, 127.0), "cc14": (0.0, 16383.0), "pitch": (-8191.0, 8191.0),
                "note": (0.0, 127.0)}[self.kind]


def parse_control(text: str) -> Control:
    """``cc:CH:N``, ``cc14:CH:N``, ``pitch:CH`` or ``note:CH:N`` → a `Control`;
    ValueError saying what is allowed."""
    kind, *rest = str(text).split(":")
    limits = {"cc": 127, "cc14": 31, "note": 127}
    if kind not in (*limits, "pitch") or len(rest) != (1 if kind == "pitch" else 2) \
            or not all(r.isdigit() for r in rest):
        raise ValueError(f"{text!r} is no MIDI control; write cc:CH:N, cc14:CH:N, pitch:CH "
                         "or note:CH:N (channel 1-16)")
    channel = int(rest[0])
    if not 1 <= channel <= 16:
        raise ValueError(f"{text!r}: MIDI channels are 1 to 16")
    number = int(rest[1]) if len(rest) > 1 else 0
    if kind in limits and number > limits[kind]:
        extra = " (its LSB is N + 32)" if kind == "cc14" else ""
        raise ValueError(f"{text!r}: {kind} numbers are 0 to {limits[kind]}{extra}")
    return Control(kind, channel - 1, number)


@dataclass(frozen=True)
class MidiMap:
    """The [input.midi] table, checked: axes, buttons (numbered 1.. in `buttons`'s order,
    as the mapping numbers buttons), the port and the slew speed."""

    axes: Mapping[int, Control] = field(default_factory=dict)  # cursor axis → control
    buttons: tuple[Control, ...] = ()  # button n is buttons[n - 1]
    bindings: Mapping[tuple[int, ...], str] = field(default_factory=dict)
    port: str = ""
    speed_box_per_s: float = DEFAULT_SPEED_BOX_PER_S

    def words(self, keys: Iterable[int]) -> str:
        """The controls of button numbers `keys`, in words (``note:10:36+note:10:37``)."""
        return "+".join(self.buttons[n - 1].text for n in keys)


def parse_midi_table(table: Any, path: str | None) -> MidiMap:
    """Check an [input.midi] table (None: the defaults); errors name the file and key."""
    def fail(key: str, message: str):
        raise ProfileError(message, path=path, key=f"input.midi{'.' + key if key else ''}")

    if table is None:
        table = dict(DEFAULT_AXES)
    if not isinstance(table, Mapping):
        fail("", f"expected a table [input.midi] of x = \"cc:1:7\" and \"note:10:36\" = "
                 f"\"set_key\" lines, got {table!r}")
    axes: dict[int, Control] = {}
    bound: dict[tuple[Control, ...], str] = {}
    port, speed = "", DEFAULT_SPEED_BOX_PER_S
    for key, value in table.items():
        if key == "port":
            if not isinstance(value, str):
                fail(key, f"expected a port name (or part of one), got {value!r}")
            port = value
        elif key == "speed_box_per_s":
            if (not isinstance(value, int | float) or isinstance(value, bool)
                    or not math.isfinite(value) or not 0 < value <= 1000):
                fail(key, f"expected a number of box widths per second, above 0, got {value!r}")
            speed = float(value)
        elif key in CURSOR_AXES:
            try:
                control = parse_control(value)
            except ValueError as exc:
                fail(key, str(exc))
            if control.kind == "note":
                fail(key, f"{value!r}: a note is a button; an axis is cc:CH:N, cc14:CH:N or "
                          "pitch:CH")
            axes[CURSOR_AXES.index(key)] = control
        else:
            try:
                chord = tuple(parse_control(part) for part in str(key).split("+"))
            except ValueError as exc:
                hint = difflib.get_close_matches(str(key), [*TABLE_KEYS, *CURSOR_AXES], n=1)
                fail(key, f"unknown key {key!r}" + (f"; did you mean {hint[0]!r}?" if hint
                                                     else f": {exc}"))
            if any(c.kind in ("cc14", "pitch") for c in chord):
                fail(key, "a button is a note:CH:N or a cc:CH:N (held at 64 and over)")
            if len(set(chord)) < len(chord):
                fail(key, "a chord names each control once")
            if value not in mapping.ACTIONS:
                close = difflib.get_close_matches(str(value), mapping.ACTIONS, n=1)
                fail(key, f"unknown action {value!r}; " + (f"did you mean {close[0]!r}?" if close
                                                           else f"use one of "
                                                                f"{', '.join(mapping.ACTIONS)}"))
            bound[chord] = value
    for axis, on_axis in axes.items():
        if any(on_axis in chord for chord in bound):
            fail(CURSOR_AXES[axis], f"{on_axis.text} is both an axis and a button")
    # The e-stop rule of every input with buttons: it has one (a MIDI controller has no
    # standard button to default to, so the table must name it).
    if bound and "estop" not in bound.values():
        fail("", "binds buttons but no e-stop; bind one control to \"estop\", e.g. "
                 "\"note:10:36\" = \"estop\" (`spatialkey devices --watch midi` shows a "
                 "pad's numbers)")
    controls = tuple(sorted({c for chord in bound for c in chord},
                            key=lambda c: (c.kind, c.channel, c.number)))
    numbers = {c: i + 1 for i, c in enumerate(controls)}
    bindings = {tuple(sorted(numbers[c] for c in chord)): action
                for chord, action in bound.items()}
    return MidiMap(MappingProxyType(axes), controls, MappingProxyType(bindings), port, speed)


def midi_settings(config: InputConfig, midi: MidiMap) -> mapping.MapSettings:
    """The mapping settings of a MIDI source: absolute axes, the table's buttons."""
    lo, hi = config.box_min, config.box_max
    center = tuple((a + b) / 2 for a, b in zip(lo, hi, strict=True))
    return mapping.MapSettings(
        mode="position", axes=(), buttons=midi.bindings, box_min=lo, box_max=hi,
        home=config.home if config.home is not None else center,  # type: ignore[arg-type]
        speed_box_per_s=midi.speed_box_per_s, range_box=1.0)


class MidiReader:
    """Frames a MIDI byte stream into channel messages: running status, SysEx (dropped,
    however long, real-time bytes inside it too), real-time bytes between a message's
    data bytes. `feed(data, on_message, on_problem)` calls ``on_message(status, d1, d2)``
    for each channel message (d2 0 when it has one data byte) and ``on_problem(kind,
    bytes)`` for the rest (a SysEx: ``[its length]``); it never raises on any byte
    values 0-255."""

    def __init__(self):
        self._status = 0  # the running status: 0 = none
        self._need = 0
        self._data: list[int] = []
        self._sysex = 0  # inside a SysEx: its length so far, else 0

    def feed(self, data: Iterable[int], on_message: Callable[[int, int, int], None],
             on_problem: Callable[[str, list[int]], None]) -> None:
        for byte in data:
            byte &= 0xFF
            if byte >= 0xF8:
                if byte in _REALTIME:
                    on_problem("realtime", [byte])  # inside a message or not: no reset
                else:
                    on_problem("undefined", [byte])
                continue
            if self._sysex:
                if byte < 0x80:
                    self._sysex += 1
                    continue
                length, self._sysex = self._sysex + (byte == _SYSEX_END), 0
                on_problem("sysex", [length])  # a status byte ends an unterminated one too
                if byte == _SYSEX_END:
                    continue
            if byte < 0x80:
                if not self._status:
                    on_problem("stray", [byte])
                    continue
                self._data.append(byte)
                if len(self._data) == self._need:
                    status, data_bytes = self._status, self._data
                    self._data = []
                    if status >= 0xF0:
                        self._status = 0  # system common messages set no running status
                        on_problem("system", [status, *data_bytes])
                    else:
                        on_message(status, data_bytes[0], data_bytes[1] if self._need > 1 else 0)
                continue
            if self._data:
                on_problem("truncated", [self._status, *self._data])
                self._data = []
            if byte == _SYSEX:
                self._sysex, self._status = 1, 0
            elif byte >= 0xF0:
                need = _DATA_LEN.get(byte)
                self._status = 0
                if need is None:
                    on_problem("undefined", [byte])  # F4, F5, or a lone F7
                elif need == 0:
                    on_problem("system", [byte])
                else:
                    self._status, self._need = byte, need
            else:
                self._status, self._need = byte, _DATA_LEN[byte & 0xF0]


class MidiSource(InputSource):
    """A MIDI input: what `take(now_s)` hands over since the last poll (byte chunks),
    framed, mapped to axes and buttons, the cursor slewed to the axes' place."""

    def __init__(self, config: InputConfig, midi: MidiMap, clock: Callable[[], float],
                 take: Callable[[float], Iterable[Iterable[int]]], kind: str,
                 description: str, duration_s: float | None = None):
        settings = midi_settings(config, midi)
        super().__init__(settings, clock)
        self.midi, self.kind, self.description = midi, kind, description
        self.duration_s = duration_s
        self._take = take
        self._reader = MidiReader()
        self.stats["midi"] = dict.fromkeys(PROBLEMS, 0)
        self.problems: dict[str, str] = {}  # the first of each kind, in words
        self.heard: list[str] = []  # with `listening`: each message and what it did
        self.listening = False
        # (status, data1) → what the message moves: ("axis", i, control) or ("button", bit)
        self._routes: dict[tuple[int, int], list[tuple[str, int, Control]]] = {}
        for axis, control in midi.axes.items():
            for key in _keys(control):
                self._routes.setdefault(key, []).append(("axis", axis, control))
        for n, control in enumerate(midi.buttons, 1):
            for key in _keys(control):
                self._routes.setdefault(key, []).append(("button", n, control))
        self._raw = [0.0, 0.0, 0.0]  # per axis, the control's value (cc14: MSB and LSB)
        self._target = self.state.cursor.copy()
        self._buttons = 0
        self._tapped = 0  # pressed since the last poll (and maybe released again)
        self._span = 2.0 * settings.half_box
        self._full_speed = settings.full_speed
        self._on_message, self._on_problem = self._message, self._problem

    shows_estop = True  # a file's notes are played, not pressed: no e-stop to show

    @property
    def estop(self) -> str:
        if not self.shows_estop:
            return ""
        keys = next((k for k, a in sorted(self.midi.bindings.items(), key=lambda kv: -len(kv[0]))
                     if a == "estop"), ())
        return self.midi.words(keys) + (" together" if len(keys) > 1 else "")

    def poll(self, now_s: float) -> InputState:
        for chunk in self._take(now_s):
            self._reader.feed(chunk, self._on_message, self._on_problem)
        dt_s = min(max(now_s - self._last_s, 0.0), mapping.MAX_STEP_S)
        self._last_s = now_s
        s, state = self.settings, self.state
        max_step = self._full_speed * dt_s
        cursor = state.cursor + np.clip(self._target - state.cursor, -max_step, max_step)
        # A tap inside one poll (note-on and note-off together) still fires its action.
        buttons, tapped, self._tapped = self._buttons, self._tapped, 0
        actions = mapping.bound_actions(s, mapping.edges(state.buttons, buttons | tapped),
                                        buttons | tapped)
        cursor = mapping.clamp(cursor, s)
        self.state = mapping.MapState(cursor=cursor, home=state.home, buttons=buttons)
        return InputState(cursor, buttons, actions)

    def _message(self, status: int, d1: int, d2: int) -> None:
        routes = self._routes.get((status, d1 if status & 0xF0 != PITCH else -1))
        if routes is None:
            self._problem("unmapped", [status, d1, d2])
            return
        self.stats["reports"] += 1
        for what, n, control in routes:
            if what == "axis":
                self._move(n, control, status, d1, d2)
                did = f"{CURSOR_AXES[n]} = {self._target[n]:+.3f}"
            else:
                held = d2 >= 64 if control.kind == "cc" else status & 0xF0 == NOTE_ON and d2 > 0
                bit = 1 << (n - 1)
                if held:
                    self._buttons |= bit
                    self._tapped |= bit & ~self.state.buttons
                else:
                    self._buttons &= ~bit
                action = self.settings.buttons.get((n,), "")
                did = f"{control.text} {'down' if held else 'up'}" + (
                    f" ({action})" if action and held else "")
            if self.listening:
                self.heard.append(f"{_words([status, d1, d2])}  →  {did}")

    def _move(self, axis: int, control: Control, status: int, d1: int, d2: int) -> None:
        if control.kind == "pitch":
            raw = float((d2 << 7 | d1) - 8192)
        elif control.kind == "cc14":
            old = int(self._raw[axis])
            # The MSB clears the LSB (the MIDI spec's rule), so an MSB alone is exact.
            raw = float(d2 << 7 if d1 == control.number else (old & ~0x7F) | d2)
        else:
            raw = float(d2)
        self._raw[axis] = raw
        lo, hi = control.span
        frac = min(1.0, max(0.0, (raw - lo) / (hi - lo)))
        self._target[axis] = self.settings.lo[axis] + frac * self._span[axis]

    def _problem(self, kind: str, data: list[int]) -> None:
        self.stats["midi"][kind] += 1
        self.stats["ignored"] += 1
        if kind not in self.problems or self.listening:
            what = f"SysEx, {data[0]} bytes" if kind == "sysex" else _words(data)
            if kind not in self.problems:
                self.problems[kind] = f"{PROBLEMS[kind]}: {what}"
                self.stats["last_error"] = self.problems[kind]
            if self.listening:
                self.heard.append(f"{what}  →  nothing: {PROBLEMS[kind]}")

    def close(self) -> None:
        """Says once, on standard error, what arrived and was not used (``devices --watch``
        shows it as it comes)."""
        if self.problems and not self.listening:
            from driver import signals

            signals.printed(f"{self.description}: not used: {self.report()}", file=sys.stderr)
        self.problems = {}

    def take_heard(self) -> list[str]:
        """What arrived since the last call, one line each (for ``devices --watch``)."""
        out, self.heard = self.heard, []
        return out

    def report(self) -> str:
        """The unused input, one line: each kind counted, the first of each shown."""
        counts = self.stats["midi"]
        return "; ".join(f"{counts[k]} × {text}" for k, text in self.problems.items())


def _keys(control: Control) -> list[tuple[int, int]]:
    ch = control.channel
    if control.kind == "cc":
        return [(CC | ch, control.number)]
    if control.kind == "cc14":
        return [(CC | ch, control.number), (CC | ch, control.number + 32)]
    if control.kind == "pitch":
        return [(PITCH | ch, -1)]
    return [(NOTE_ON | ch, control.number), (NOTE_OFF | ch, control.number)]


def _words(data: list[int]) -> str:
    """A message in mido's words (``control_change channel=0 control=7 value=64``), or
    its bytes in hex if mido cannot read it."""
    import mido

    status = data[0] if data else 0
    if status & 0xF0 in (0x80, 0x90, 0xA0, 0xB0, 0xE0) and status < 0xF0:
        data = data[:3]
    elif status & 0xF0 in (0xC0, 0xD0):
        data = data[:2]
    try:
        return str(mido.Message.from_bytes(data))
    except (ValueError, TypeError, KeyError, IndexError):
        return " ".join(f"{b:02x}" for b in data)


def midi_table(config: InputConfig) -> MidiMap:
    """The profile's [input.midi] table, checked."""
    return parse_midi_table(config.tables.get("midi"), config.path)


def need_mido() -> None:
    try:
        import mido  # noqa: F401
    except ImportError as exc:
        raise InputError("MIDI input needs the mido package; install it with "
                         "`pip install mido`") from exc

"""The `[input]` table of a rig profile: validated settings and per-device defaults.

`parse_input_config(table, path)` checks every key (a `ProfileError` names the
file and the dotted key path, e.g. ``input.axes.z.gain``, and says what is
allowed) and returns an `InputConfig` holding only what the user set.
`InputConfig.settings_for(device_kind, available)` fills the rest from the
defaults of that kind of device and returns the complete `MapSettings` the
pure mapping runs on. The cursor box comes from the profile's `[cursor]`
table (`with_box`), not from `[input]`.

Example::

    [input]
    source = "spacemouse"          # a `driver.input.sources` spec: joystick, script:FILE ...
    device = "256f:c62e"           # vendor:product in hex, or a device path
    mode = "rate"                  # rate | position
    speed_box_per_s = 0.5          # rate: box widths per second at full deflection
    stale_after_s = 0.25           # axes at rest after this long without a report (0 = never)
    range_box = 1.0                # position: full deflection reaches home ± range × half box
    deadzone = 0.05                # every axis, unless the axis says otherwise
    expo = 0.3
    home = [0.0, 0.0, 0.0]
    [input.axes.z]                 # cursor axis x, y or z
    from = "rz"                    # device usage: x y z rx ry rz slider dial wheel
    invert = true
    gain = 0.8
    [input.buttons]
    button1 = "set_key"            # set_key delete_key record estop teach recenter set_home
    "button1+button2" = "estop"    # a chord: both pressed together
    [input.osc]                    # a table named after a source kind is that kind's own:
    allow = ["127.0.0.1"]          # kept as written here, checked by its module when opened

A table named after a source kind (``[input.midi]``) is kept as written in
`InputConfig.tables`, for that source to check.

Every HID device gets an e-stop unless the table binds one itself: Start
(button 10 on DirectInput gamepads) where the device has it, else buttons 1
and 2 pressed together, else its only button; SpaceMouse Pro-style models use
Esc. A table that takes the default e-stop's button for another action and
binds no e-stop is an error.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from driver.errors import ProfileError
from driver.input import kinds
from driver.input.bindings import ACTIONS, MODES, AxisBinding, MapSettings
from driver.input.hid import AXIS_NAMES

CURSOR_AXES = "xyz"
_TOP_KEYS = ("source", "device", "mode", "speed_box_per_s", "stale_after_s", "range_box",
             "deadzone", "expo",
             "home", "axes", "buttons")
_AXIS_KEYS = ("from", "invert", "gain", "deadzone", "expo")


@dataclass(frozen=True)
class DeviceDefaults:
    mode: str
    deadzone: float
    expo: float
    speed_box_per_s: float
    range_box: float
    # cursor axis → (device axes to try in order, invert)
    axes: Mapping[str, tuple[tuple[str, ...], bool]]
    buttons: Mapping[tuple[int, ...], str]  # buttons pressed together → action
    # Where the e-stop goes, first choice first: the first the device has all buttons of.
    estop: tuple[tuple[int, ...], ...] = ()
    # A deflected 3D mouse reports every ~8 ms, even when held still; this long a silence
    # means the device or its link stalled. 0 for sticks: they report only on change.
    stale_after_s: float = 0.0


def _singles(numbered: dict[int, str]) -> Mapping[tuple[int, ...], str]:
    return MappingProxyType({(n,): action for n, action in numbered.items()})


_TWO_BUTTONS = _singles({1: "set_key", 2: "record"})
# SpaceMouse Pro / Enterprise bit numbers: 1 Menu, 2 Fit, 13-16 keys "1"-"4", 23 Esc.
_PRO_BUTTONS = _singles({13: "set_key", 14: "delete_key", 15: "record", 16: "teach",
                         2: "recenter", 1: "set_home"})
_GAMEPAD_BUTTONS = _singles({1: "set_key", 2: "delete_key", 3: "record", 4: "teach",
                             5: "recenter", 6: "set_home"})
# Start is button 10 on DirectInput pads (Logitech F310/F710 in D mode, DualShock 4's
# Options, most generic USB pads); a small stick falls back to a chord, then its one button.
_PAD_ESTOP = ((10,), (1, 2), (1,))
# Both buttons of a two-button 3D mouse at once: hard to do by accident, quick to do at once.
_PUCK_ESTOP = ((1, 2), (1,))
# 3D mouse frame: +y toward the user, +z pushing down; cursor: +y away, +z up.
_PUCK_AXES = MappingProxyType({"x": (("x",), False), "y": (("y",), True),
                               "z": (("z",), True)})
# HID sticks report +y when pulled back; the second stick's vertical is rz, ry or slider.
_STICK_AXES = MappingProxyType({"x": (("x",), False), "y": (("y",), True),
                                "z": (("rz", "ry", "slider", "z"), True)})

DEFAULTS: Mapping[str, DeviceDefaults] = MappingProxyType({
    "spacemouse": DeviceDefaults("rate", 0.03, 0.3, 0.5, 1.0, _PUCK_AXES, _TWO_BUTTONS,
                                 _PUCK_ESTOP, stale_after_s=0.25),
    "spacemouse-pro": DeviceDefaults("rate", 0.03, 0.3, 0.5, 1.0, _PUCK_AXES, _PRO_BUTTONS,
                                     ((23,),), stale_after_s=0.25),
    "joystick": DeviceDefaults("position", 0.08, 0.2, 0.5, 1.0, _STICK_AXES, _GAMEPAD_BUTTONS,
                               _PAD_ESTOP),
    # keyboard and scripted sources feed x, y, z directly; the keyboard's e-stop is its e key
    "keyboard": DeviceDefaults("rate", 0.0, 0.0, 0.5, 1.0, MappingProxyType(
        {a: ((a,), False) for a in CURSOR_AXES}), MappingProxyType({})),
    "script": DeviceDefaults("position", 0.0, 0.0, 0.5, 1.0, MappingProxyType(
        {a: ((a,), False) for a in CURSOR_AXES}), _GAMEPAD_BUTTONS, _PAD_ESTOP),
    # a remote control sends where the cursor goes; it slews there at most this fast
    "osc": DeviceDefaults("rate", 0.0, 0.0, 2.0, 1.0, MappingProxyType(
        {a: ((a,), False) for a in CURSOR_AXES}), MappingProxyType({})),
    # a performer's host sends its cursor, already shaped there; a silent one goes stale
    "zenoh": DeviceDefaults("rate", 0.0, 0.0, 4.0, 1.0, MappingProxyType(
        {a: ((a,), False) for a in CURSOR_AXES}), MappingProxyType({}), stale_after_s=0.5),
})


@dataclass(frozen=True)
class AxisOverride:
    source: str | None = None
    invert: bool | None = None
    gain: float | None = None
    deadzone: float | None = None
    expo: float | None = None


@dataclass(frozen=True)
class InputConfig:
    """What the `[input]` table set; None means "the device's default"."""

    path: str | None = None
    source: str | None = None
    device: str | None = None
    mode: str | None = None
    speed_box_per_s: float | None = None
    stale_after_s: float | None = None
    range_box: float | None = None
    deadzone: float | None = None
    expo: float | None = None
    home: tuple[float, float, float] | None = None
    axes: Mapping[str, AxisOverride] = field(default_factory=lambda: MappingProxyType({}))
    buttons: Mapping[tuple[int, ...], str] | None = None
    box_min: tuple[float, float, float] = (-1.0, -1.0, -1.0)
    box_max: tuple[float, float, float] = (1.0, 1.0, 1.0)
    # [input.KIND] tables, as written: a source kind's own settings, checked by its module
    tables: Mapping[str, Mapping[str, Any]] = field(default_factory=lambda: MappingProxyType({}))
    # The layers (KEYS files' stems) the input drives, the run's first of them first; a
    # source that is addressed by layer (osc) needs them. Empty: not told.
    layers: tuple[str, ...] = ()
    # The figure (the profile's name) the input drives: a source addressed by figure
    # (zenoh) needs it. Empty: not told.
    figure: str = ""

    def with_layers(self, names: Iterable[str]) -> InputConfig:
        """A copy for an input that drives the layers `names`."""
        return replace(self, layers=tuple(names))

    def with_box(self, box: tuple[Iterable[float], Iterable[float]] | None) -> InputConfig:
        """A copy clamping the cursor to `box` = (min, max), e.g. `Profile.cursor_box`."""
        if box is None:
            return self
        lo, hi = (tuple(float(v) for v in b) for b in box)
        if len(lo) != 3 or len(hi) != 3 or not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise ProfileError(f"cursor box {list(lo)}..{list(hi)} must be 3 numbers each, "
                               "min below max", path=self.path, key="cursor")
        return replace(self, box_min=lo, box_max=hi)

    def settings_for(self, kind: str, available: Sequence[str] | None = None,
                     buttons: Sequence[int] | None = None) -> MapSettings:
        """Complete mapping settings for a device of `kind` (a key of DEFAULTS).

        `available` lists the device's axis names; a default axis the device
        lacks is dropped, an explicitly configured one is an error. `buttons`
        lists its button numbers (None: unknown), which picks the default e-stop.
        """
        d = DEFAULTS[kind]
        axes = []
        for letter in CURSOR_AXES:
            o = self.axes.get(letter, AxisOverride())
            candidates, invert = d.axes[letter]
            if o.source is not None:
                if available is not None and o.source not in available:
                    raise ProfileError(
                        f"the device has no {o.source!r} axis; it has "
                        f"{', '.join(available) or 'none'}", path=self.path,
                        key=f"input.axes.{letter}.from")
                source = o.source
            else:
                present = [c for c in candidates if available is None or c in available]
                if not present:
                    continue
                source = present[0]
            axes.append(AxisBinding(
                cursor_axis=CURSOR_AXES.index(letter), source=source,
                invert=invert if o.invert is None else o.invert,
                gain=1.0 if o.gain is None else o.gain,
                deadzone=_first(o.deadzone, self.deadzone, d.deadzone),
                expo=_first(o.expo, self.expo, d.expo)))
        lo, hi = self.box_min, self.box_max
        center = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2)
        return MapSettings(
            mode=_first(self.mode, d.mode), axes=tuple(axes),
            buttons=MappingProxyType(self._bindings(d, buttons)),
            box_min=self.box_min, box_max=self.box_max,
            home=self.home if self.home is not None else center,
            speed_box_per_s=_first(self.speed_box_per_s, d.speed_box_per_s),
            range_box=_first(self.range_box, d.range_box))


    def stale_after_for(self, kind: str) -> float:
        """Seconds without a report after which a HID source's axes count as at rest (0: never)."""
        return _first(self.stale_after_s, DEFAULTS[kind].stale_after_s)

    def _bindings(self, d: DeviceDefaults, buttons: Sequence[int] | None
                  ) -> dict[tuple[int, ...], str]:
        """The configured (else default) bindings, with the device's e-stop if they lack one."""
        out = dict(d.buttons if self.buttons is None else self.buttons)
        fits = [keys for keys in d.estop if buttons is None or set(keys) <= set(buttons)]
        if "estop" in out.values() or not fits:
            return out
        keys = fits[0]
        taken = out.get(keys)
        if taken is not None and self.buttons is not None:
            name = "+".join(f"button{n}" for n in keys)
            raise ProfileError(
                f"no button is bound to \"estop\", and {name}, this device's default e-stop, "
                f"is bound to {taken!r}; bind an e-stop, e.g. {name} = \"estop\"",
                path=self.path, key="input.buttons")
        out[keys] = "estop"  # over a default action: a device's only button stops it
        return out


def _first(*values):
    return next(v for v in values if v is not None)


def parse_input_config(table: Mapping[str, Any] | None, path: str | Path | None) -> InputConfig:
    """Validate a profile's `[input]` table; every error names `path` and the key."""
    where = str(path) if path is not None else None
    table = dict(table or {})

    def fail(key: str, message: str):
        raise ProfileError(message, path=where, key=key)

    _check_keys(table, _TOP_KEYS + tuple(kinds.kinds()), "input", fail)
    out: dict[str, Any] = {"path": where}
    tables = {}
    for name in kinds.kinds():
        if name in table:
            if not isinstance(table[name], dict):
                fail(f"input.{name}", f"expected a table [input.{name}] of the {name} "
                                      f"input's settings, got {table[name]!r}")
            tables[name] = MappingProxyType(dict(table[name]))
    if tables:
        out["tables"] = MappingProxyType(tables)
    if "source" in table:
        source = _typed(table, "source", str, "input", fail)
        name, _, arg = source.partition(":")
        kind = kinds.kinds().get(name)
        if kind is None or not kind.accepts(arg):
            fail("input.source", f"unknown source {source!r}; use one of "
                                 f"{', '.join(kinds.specs())}")
        out["source"] = source
    if "device" in table:
        out["device"] = _typed(table, "device", str, "input", fail)
    if "mode" in table:
        mode = _typed(table, "mode", str, "input", fail)
        if mode not in MODES:
            fail("input.mode", f"unknown mode {mode!r}; use {' or '.join(MODES)}")
        out["mode"] = mode
    for key, lo, hi in (("speed_box_per_s", 0.0, 100.0), ("stale_after_s", 0.0, 10.0),
                        ("range_box", 0.0, 10.0),
                        ("deadzone", 0.0, 0.95), ("expo", 0.0, 1.0)):
        if key in table:
            out[key] = _number(table, key, lo, hi, "input", fail)
    if "home" in table:
        home = table["home"]
        if (not isinstance(home, list) or len(home) != 3
                or not all(_is_number(v) and math.isfinite(v) for v in home)):
            fail("input.home", f"expected a list of 3 numbers [x, y, z], got {home!r}")
        out["home"] = tuple(float(v) for v in home)
    if "axes" in table:
        out["axes"] = MappingProxyType(_parse_axes(table["axes"], fail))
    if "buttons" in table:
        out["buttons"] = MappingProxyType(_parse_buttons(table["buttons"], fail))
    return InputConfig(**out)


def _parse_axes(axes: Any, fail) -> dict[str, AxisOverride]:
    if not isinstance(axes, dict):
        fail("input.axes", f"expected a table [input.axes.x] etc., got {axes!r}")
    _check_keys(axes, tuple(CURSOR_AXES), "input.axes", fail)
    out = {}
    for letter, spec in axes.items():
        prefix = f"input.axes.{letter}"
        if not isinstance(spec, dict):
            fail(prefix, f"expected a table [{prefix}] with from/invert/gain/..., got {spec!r}")
        _check_keys(spec, _AXIS_KEYS, prefix, fail)
        o: dict[str, Any] = {}
        if "from" in spec:
            source = _typed(spec, "from", str, prefix, fail)
            if source not in AXIS_NAMES:
                fail(f"{prefix}.from", f"unknown device axis {source!r}; use one of "
                                       f"{', '.join(AXIS_NAMES)}")
            o["source"] = source
        if "invert" in spec:
            o["invert"] = _typed(spec, "invert", bool, prefix, fail)
        if "gain" in spec:
            o["gain"] = _number(spec, "gain", -100.0, 100.0, prefix, fail)
        if "deadzone" in spec:
            o["deadzone"] = _number(spec, "deadzone", 0.0, 0.95, prefix, fail)
        if "expo" in spec:
            o["expo"] = _number(spec, "expo", 0.0, 1.0, prefix, fail)
        out[letter] = AxisOverride(**o)
    return out


def _parse_buttons(buttons: Any, fail) -> dict[tuple[int, ...], str]:
    if not isinstance(buttons, dict):
        fail("input.buttons", f"expected a table like {{button1 = \"set_key\"}}, got {buttons!r}")
    out = {}
    for key, action in buttons.items():
        numbers = [part[6:] if part.startswith("button") else "" for part in key.split("+")]
        if not all(n.isdigit() and int(n) >= 1 for n in numbers) or len(set(numbers)) < len(numbers):
            fail(f"input.buttons.{key}", "button keys are button1, button2, ..., or a chord "
                                         f"like \"button1+button2\"; got {key!r}")
        if action not in ACTIONS:
            close = difflib.get_close_matches(str(action), ACTIONS, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"use one of {', '.join(ACTIONS)}"
            fail(f"input.buttons.{key}", f"unknown action {action!r}; {hint}")
        out[tuple(sorted(int(n) for n in numbers))] = action
    return out


def _check_keys(table: Mapping, allowed: tuple[str, ...], prefix: str, fail) -> None:
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"known keys: {', '.join(allowed)}"
            fail(f"{prefix}.{key}", f"unknown key {key!r}; {hint}")


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _typed(table: Mapping, key: str, kind: type, prefix: str, fail):
    value = table[key]
    if not isinstance(value, kind):
        fail(f"{prefix}.{key}", f"expected {'true or false' if kind is bool else 'a string'}, "
                                f"got {value!r}")
    return value


def _number(table: Mapping, key: str, lo: float, hi: float, prefix: str, fail) -> float:
    value = table[key]
    if not _is_number(value) or not math.isfinite(value) or not lo <= value <= hi:
        fail(f"{prefix}.{key}", f"expected a number from {lo:g} to {hi:g}, got {value!r}")
    return float(value)

"""Device values → the performer's cursor: pure functions, time passed in.

Owns the shaping of one axis (normalise to -1..1, deadzone, expo, gain,
invert), the two cursor modes (rate: the deflection is a velocity that is
integrated over time; position: cursor = home + deflection × range), the
recenter / set-home buttons, the clamp to the cursor box, and button edge
detection (an action fires on the press, not while held). A binding may be a
chord, buttons pressed together (how a two-button 3D mouse gets an e-stop): it
fires when its last button goes down, and that press fires nothing else.

Nothing here reads a device or a clock: `step(settings, state, deflection,
buttons, dt_s)` returns the next state, so rate integration is tested with
simulated time.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

# The settings' types are numpy-free, for what reads a profile without the loop.
from driver.input.bindings import (  # noqa: F401 - re-exported: the mapping's own names
    ACTIONS,
    MAX_STEP_S,
    MODES,
    AxisBinding,
    MapSettings,
    binding_of,
    chords_first,
)


@dataclass(frozen=True)
class MapState:
    cursor: np.ndarray  # (3,)
    home: np.ndarray  # (3,)
    buttons: int  # bit n-1 = button n, as of the last step


def initial_state(settings: MapSettings) -> MapState:
    home = clamp(np.asarray(settings.home, dtype=float), settings)
    return MapState(cursor=home, home=home, buttons=0)


def normalize(value: float, lo: float, hi: float) -> float:
    """A logical value in [lo, hi] → [-1, 1], centre of the range at 0, clamped."""
    half = (hi - lo) / 2.0
    if half <= 0:
        return 0.0
    return min(1.0, max(-1.0, (value - (lo + hi) / 2.0) / half))


def shape(x: float, deadzone: float, expo: float) -> float:
    """Deadzone (rescaled so motion starts at zero just past it), then expo."""
    mag = abs(x)
    if mag <= deadzone:
        return 0.0
    mag = min(1.0, (mag - deadzone) / (1.0 - deadzone))
    mag = (1.0 - expo) * mag + expo * mag**3
    return mag if x > 0 else -mag


def deflection(settings: MapSettings, normalized: Mapping[str, float | None]) -> np.ndarray:
    """Per cursor axis, the sum of its shaped device axes (missing or None = at rest)."""
    out = np.zeros(3)
    for axis in settings.axes:
        value = normalized.get(axis.source)
        if value is None:
            continue
        shaped = shape(value, axis.deadzone, axis.expo) * axis.gain
        out[axis.cursor_axis] += -shaped if axis.invert else shaped
    return out


def clamp(cursor: np.ndarray, settings: MapSettings) -> np.ndarray:
    """A new, read-only array: cursors are handed out, and state must not be edited."""
    out = np.minimum(np.maximum(cursor, settings.lo), settings.hi)
    out.setflags(write=False)
    return out


def edges(previous: int, current: int) -> int:
    """Bits that went from released to pressed."""
    return current & ~previous


def bound_actions(settings: MapSettings, pressed: int, held: int) -> tuple[str, ...]:
    """Actions whose buttons are all `held`, one of them just `pressed` and not yet claimed
    by a chord that fired on the same press."""
    fired, claimed = [], 0
    for mask, action in settings.masks:
        if held & mask == mask and pressed & mask & ~claimed:
            fired.append(action)
            claimed |= pressed & mask
    return tuple(fired)


def step(settings: MapSettings, state: MapState, defl: np.ndarray, buttons: int,
         dt_s: float, extra_actions: tuple[str, ...] = ()) -> tuple[MapState, tuple[str, ...]]:
    """Advance the cursor by one poll; returns the new state and the actions fired.

    `extra_actions` are actions that arrived as events rather than buttons
    (keyboard keys); they are applied the same way.
    """
    actions = bound_actions(settings, edges(state.buttons, buttons), buttons) + extra_actions
    home, cursor = state.home, state.cursor
    if "recenter" in actions:
        home = clamp(np.asarray(settings.home, dtype=float), settings)
        cursor = home
    if "set_home" in actions:
        home = cursor
    if settings.mode == "rate":
        dt_s = min(max(dt_s, 0.0), MAX_STEP_S)
        cursor = cursor + defl * (settings.full_speed * dt_s)
    else:
        cursor = home + np.clip(defl, -1.0, 1.0) * settings.half_box * settings.range_box
    return MapState(cursor=clamp(cursor, settings), home=home, buttons=buttons), actions

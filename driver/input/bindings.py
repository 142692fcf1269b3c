"""How a device's axes and buttons are bound to the cursor and the actions: the settings
`driver.input.mapping` runs on, built by `driver.input.config` from a profile.

Free of numpy (its cached arrays import it when first asked for), so that what reads a
profile without running the loop (`sim serve`, the set-up commands) does not pay for it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

ACTIONS = ("set_key", "delete_key", "record", "estop", "teach", "recenter", "set_home",
           "go", "back", "stop")  # the last three: the show's cue list (`driver.show`)
MODES = ("rate", "position")
# A stalled loop must not turn into a jump: rate integration covers at most this.
MAX_STEP_S = 0.1


@dataclass(frozen=True)
class AxisBinding:
    """One device axis driving one cursor axis (0 = x, 1 = y, 2 = z)."""

    cursor_axis: int
    source: str  # usage name, e.g. "x", "rz", "slider"
    invert: bool = False
    gain: float = 1.0
    deadzone: float = 0.0  # fraction of full deflection ignored around rest
    expo: float = 0.0  # 0 = linear, 1 = cubic: finer control near rest


@dataclass(frozen=True)
class MapSettings:
    """Everything `step` needs; built by `driver.input.config` per device."""

    mode: str
    axes: tuple[AxisBinding, ...]
    buttons: Mapping[tuple[int, ...], str]  # button numbers (1-based) held together → action
    box_min: tuple[float, float, float]
    box_max: tuple[float, float, float]
    home: tuple[float, float, float]
    speed_box_per_s: float  # rate mode: box widths per second at full deflection
    range_box: float  # position mode: full deflection reaches home ± range_box × half box

    # Cached arrays: `step` runs once per tick and small-array construction dominates it.
    @cached_property
    def lo(self) -> np.ndarray:
        import numpy as np

        return np.asarray(self.box_min, dtype=float)

    @cached_property
    def hi(self) -> np.ndarray:
        import numpy as np

        return np.asarray(self.box_max, dtype=float)

    @cached_property
    def half_box(self) -> np.ndarray:
        return (self.hi - self.lo) / 2.0

    @cached_property
    def masks(self) -> tuple[tuple[int, str], ...]:
        """(button bitmask, action), chords first: a chord claims its buttons' press."""
        return tuple((sum(1 << (n - 1) for n in set(keys)), action)
                     for keys, action in chords_first(self.buttons))

    @cached_property
    def full_speed(self) -> np.ndarray:
        """Rate mode: cursor units per second per axis at full deflection."""
        return 2.0 * self.half_box * self.speed_box_per_s


def binding_of(settings: MapSettings, action: str) -> str:
    """The buttons bound to `action`, in words ("button10", "button1+button2 together"; the
    first binding, chords first), or "" if none is."""
    keys = next((k for k, a in chords_first(settings.buttons) if a == action), ())
    return "+".join(f"button{n}" for n in keys) + (" together" if len(keys) > 1 else "")


def chords_first(buttons: Mapping[tuple[int, ...], str]) -> list[tuple[tuple[int, ...], str]]:
    """The bindings, chords (several buttons) first: a chord claims its buttons' press."""
    return sorted(buttons.items(), key=lambda kv: (-len(kv[0]), kv[0]))

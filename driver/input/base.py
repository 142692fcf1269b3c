"""What every input source is: `InputSource`, polled each tick for an `InputState`, and
`PathSource`, a cursor that is a function of time (a figure-eight, a script, a recording).

Each tick the live loop calls ``poll(now_s)`` and gets an `InputState` (cursor, button
bitmask, edge-triggered actions). A source is a context manager with an idempotent
`close`. The kinds of source and how a spec opens one: `driver.input.sources`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from driver.input import mapping


@dataclass(frozen=True)
class InputState:
    cursor: np.ndarray  # (3,), inside the cursor box
    buttons: int  # bit n-1 = button n held
    actions: tuple[str, ...]  # bound actions whose button was pressed since the last poll


class CursorSource(Protocol):
    """What the live loop asks of a layer's source: an `InputSource`, or any object that
    has these (the stage's page cursor, a source with the terminal's q beside it)."""

    kind: str
    description: str

    @property
    def duration_s(self) -> float | None: ...

    def poll(self, now_s: float) -> InputState: ...

    def close(self) -> None: ...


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
        self.stats: dict[str, Any] = {"reports": 0, "skipped": 0, "ignored": 0, "stale": 0,
                                      "last_error": ""}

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

    def _slew(self, now_s: float, target: np.ndarray, actions: tuple[str, ...]) -> InputState:
        """The cursor moved toward `target` (in the box), at most at full speed: a source
        that says where the cursor goes (keys, a remote control) never makes it jump.
        After recenter or set_home the target is where the cursor is (`self.target`)."""
        self.target = target
        # Deflection that reaches the target this tick without overshoot, capped at full speed.
        dt_s = min(max(now_s - self._last_s, 1e-6), mapping.MAX_STEP_S)
        defl = np.clip((target - self.state.cursor) / (self.settings.full_speed * dt_s),
                       -1.0, 1.0)
        out = self._advance(now_s, defl, 0, actions)
        if "recenter" in actions or "set_home" in actions:
            self.target = self.state.cursor
        return out


class WithAction:
    """An input source, and `action` among its actions at each poll while `pressed()` says
    so (the terminal's q as ``quit``, a remote e-stop as ``estop``); everything else is the
    source's. `pressed_description()`, if given, is its description once pressed."""

    def __init__(self, source, action: str, pressed: Callable[[], bool],
                 pressed_description: Callable[[], str] | None = None):
        self._source, self._action, self._pressed = source, action, pressed
        self._pressed_description = pressed_description

    def __getattr__(self, name):
        return getattr(self._source, name)

    @property
    def description(self) -> str:
        if self._pressed_description is not None and self._pressed():
            return self._pressed_description()
        return self._source.description

    def poll(self, now_s: float) -> InputState:
        state = self._source.poll(now_s)
        if self._pressed():
            return InputState(state.cursor, state.buttons, (*state.actions, self._action))
        return state


class PathSource(InputSource):
    """A cursor that is a function of time; buttons still fire actions.

    Time 0 is the first poll, not the open: setup between the two (starting a
    simulator, a bumpless start) must not eat the start of the path.
    """

    def __init__(self, settings: mapping.MapSettings, clock: Callable[[], float],
                 path: Callable[[float], tuple[np.ndarray, int]], kind: str, description: str,
                 duration_s: float | None, *, buttons: bool = True):
        super().__init__(settings, clock)
        self._t0_s: float | None = None
        self._path = path
        self.kind, self.description, self.duration_s = kind, description, duration_s
        self.buttons = buttons  # the path presses buttons (a script's column); else never

    @property
    def estop(self) -> str:
        return super().estop if self.buttons else ""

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

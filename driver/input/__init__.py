"""The performer's 3D cursor: every input source behind one `poll(now_s)`.

`open_source(spec, config, clock)` returns an `InputSource` (`driver.input.base`); each
tick the live loop calls ``poll(now_s)`` and gets an `InputState` (cursor, button
bitmask, edge-triggered actions). Each kind of source is one module of
`driver.input.sources`, its registry: ``spacemouse[:SELECTOR]``, ``joystick[:SELECTOR]``,
``keyboard``, ``figure8``, ``script:FILE``, ``recording:FILE[#LAYER]``, ...

The names below are imported from here as before, each from its module when first
used, so that importing the package (for `driver.input.kinds`, which the commands'
help reads) does not load numpy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from driver.input.base import InputSource, InputState, PathSource
    from driver.input.sources import open_source
    from driver.input.sources._hid import HidSource
    from driver.input.sources.figure8 import figure8_path
    from driver.input.sources.keyboard import (
        KEY_ACTIONS,
        KEY_MODIFIERS,
        KEY_NUDGES,
        KEY_SEQUENCES,
        KEYBOARD_STEP_BOX,
        KEYBOARD_STEP_SCALE,
        KeyboardSource,
        QuitKey,
        decode_keys,
    )
    from driver.input.sources.script import load_script, script_path

__all__ = ["KEYBOARD_STEP_BOX", "KEYBOARD_STEP_SCALE", "KEY_ACTIONS", "KEY_MODIFIERS",
           "KEY_NUDGES", "KEY_SEQUENCES", "HidSource", "InputSource", "InputState",
           "KeyboardSource", "PathSource", "QuitKey", "decode_keys", "figure8_path",
           "load_script", "open_source", "script_path"]

_HOME = {
    **dict.fromkeys(("InputSource", "InputState", "PathSource"), "driver.input.base"),
    "open_source": "driver.input.sources",
    "HidSource": "driver.input.sources._hid",
    "figure8_path": "driver.input.sources.figure8",
    **dict.fromkeys(("load_script", "script_path"), "driver.input.sources.script"),
    **dict.fromkeys(("KEY_ACTIONS", "KEY_MODIFIERS", "KEY_NUDGES", "KEY_SEQUENCES",
                     "KEYBOARD_STEP_BOX", "KEYBOARD_STEP_SCALE", "KeyboardSource", "QuitKey",
                     "decode_keys"), "driver.input.sources.keyboard"),
}


def __getattr__(name: str):
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

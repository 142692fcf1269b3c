"""``recording:FILE[#LAYER]``: one layer of a performance recording (layer 0 unless
given) as an input source, so a second pass can be recorded over a first; `play`
plays recordings through `recording_source` too, time-scaled by its ``speed``.

A recording replays a take, so it is no live input (``devices --watch`` leaves it out).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from driver.errors import InputError
from driver.input.base import PathSource
from driver.input.config import InputConfig
from driver.input.sources.script import script_path
from spatialkey.performance import Performance, read_performance

SPEC = "recording:FILE[#LAYER]"
LIVE = False


def make(arg: str, config: InputConfig, clock: Callable[[], float], backend) -> PathSource:
    path, layer = parse_recording_spec(arg)
    return recording_source(read_performance(path), layer, config, clock)


def check_speed(speed: float) -> float:
    """A playback speed factor: positive and finite (0 would never end, < 0 runs backwards)."""
    if not 0 < speed < math.inf:
        raise InputError(f"--speed must be a positive number (0.5 = half speed, 2 = twice as "
                         f"fast), got {speed!r}")
    return speed


def recording_settings(config):
    """The input settings a recording's cursors are mapped through when played (a path
    source's: no deadzone or rate, only the box), live and by `servo_tracks` alike."""
    return config.settings_for("script")


def recording_source(perf: Performance, layer: int, config, clock, speed: float = 1.0):
    """Layer `layer` of a recording as an input source, ``speed`` times as fast."""
    path, duration_s = recording_path(perf, layer, speed)
    return PathSource(recording_settings(config), clock, path, "recording",
                      f"recording {perf.path} layer {perf.header.layers[layer].name!r}",
                      duration_s)


def recording_path(perf: Performance, layer: int, speed: float = 1.0):
    """(the cursor and buttons of layer `layer` as a function of seconds from its first
    tick (`script_path`), its length in seconds), ``speed`` times as fast."""
    check_speed(speed)
    if not 0 <= layer < len(perf.header.layers):
        raise InputError(f"{perf.path}: has {len(perf.header.layers)} layer(s) "
                         f"(0..{len(perf.header.layers) - 1}); there is no layer {layer}")
    if not perf.ticks:
        raise InputError(f"{perf.path}: the recording has no ticks to play")
    t = perf.times_s / speed
    t, keep = np.unique(t, return_index=True)  # script_path needs increasing times
    xyz = perf.cursor_path(layer)[keep]
    buttons = perf.buttons_of(layer)[keep]
    return script_path(t - t[0], xyz, buttons), float(t[-1] - t[0])


def parse_recording_spec(arg: str) -> tuple[str, int]:
    """``FILE`` or ``FILE#N`` (layer N, default 0) of a ``recording:`` input."""
    path, sep, layer = arg.rpartition("#")
    if sep and layer.isdigit():
        return path, int(layer)
    return arg, 0

"""What the commands share around a run: the connected rig (or the simulator's), the
cursor box (`cursor_box`; `playback_box` for a path played as it was recorded, and
`playback_config`, the input settings with it), the input source (a device, a script,
or a recording), layer names and a recording's header. `perform`, `play`, `teach`, `demo` and `reboot` build their runs from these;
the loop itself is `driver.live`, which imports none of them.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from driver import __version__
from driver.tickmath import TickMath
from spatialkey.performance import servo_key

if TYPE_CHECKING:
    from driver.profile import Profile


@contextlib.contextmanager
def connected_rig(profile: Profile, *, sim: bool = False, control=None,
                  say: Callable[[str], None] | None = None):
    """(profile, connected RigBus); with `sim`, against a simulator child for the profile,
    listening on the control socket `control` (a path) if given. `say` is told each phase
    as it begins (about a second each), so the user knows what the wait is for."""
    from driver.bus import RigBus
    from driver.simlaunch import simulated_ports

    say = say or (lambda text: None)
    say("preparing the tick math")
    TickMath(profile, [])  # the tick's compiled code ready (compiled once, then cached) first
    with contextlib.ExitStack() as stack:
        if sim:
            say("starting the simulator")
            profile = stack.enter_context(simulated_ports(profile, control=control))
        say("connecting to " + "; ".join(
            f"bus {b.name!r} ({b.port}, {b.baudrate} baud, "
            f"{len(profile.servos_on(b.name))} servos)" for b in profile.buses))
        bus = stack.enter_context(RigBus(profile))
        yield profile, bus


#: Without a profile [cursor] box, the keys' bounding box grown by this share of its size.
KEYS_BOX_PAD = 0.1


class CursorBoxWarning(UserWarning):
    """Keys lie outside the profile's cursor box: the cursor can never reach them."""


#: Which box an input keeps the cursor in: the profile's (or, without one, around the keys
#: with room to spare), or the keys' own, where the pose is never extrapolated. The
#: built-in figure-eight, which sweeps its whole box, takes the keys' own by default.
BOXES = ("profile", "keys")


def default_box(spec: str | None) -> str:
    return "keys" if spec == "figure8" else "profile"


def cursor_box(profile: Profile, key_sets: Sequence = (), box: str = "profile"
               ) -> tuple[np.ndarray, np.ndarray] | None:
    """The box the cursor is kept in. ``box="profile"``: the profile's [cursor] box, else
    the bounding box of the keys of `key_sets` (KeyframeSets), padded by KEYS_BOX_PAD of
    its largest side on every side, else None (the input's default -1..1). Warns
    (CursorBoxWarning) naming the keys the profile's box leaves out. ``box="keys"``: the
    keys' own bounding box, unpadded (inside the profile's box, where it has one), so the
    blend never extrapolates past what was taught; a side the keys do not span gets
    KEYS_BOX_PAD of the largest side either way (a box must have room on every side)."""
    if box not in BOXES:
        raise ValueError(f"unknown cursor box {box!r}; use one of {', '.join(BOXES)}")
    keys = [(k.name, k.cursor) for ks in key_sets for k in ks.keys]
    if box == "keys" and keys:
        cursors = np.array([c for _, c in keys])
        lo, hi = cursors.min(axis=0), cursors.max(axis=0)
        if profile.cursor_box is not None:
            plo, phi = (np.asarray(b, dtype=float) for b in profile.cursor_box)
            lo, hi = np.clip(lo, plo, phi), np.clip(hi, plo, phi)
        flat = hi <= lo  # a side the keys do not span (a jaw's two keys on x): some room
        if flat.any():
            pad = KEYS_BOX_PAD * (float(np.max(hi - lo)) or 1.0)
            lo, hi = np.where(flat, lo - pad, lo), np.where(flat, hi + pad, hi)
        return lo, hi
    if profile.cursor_box is not None:
        lo, hi = (np.asarray(b, dtype=float) for b in profile.cursor_box)
        outside = [name for name, c in keys if np.any(c < lo) or np.any(c > hi)]
        if outside:
            warnings.warn(CursorBoxWarning(
                f"{profile.path}: key(s) {', '.join(outside)} lie outside the [cursor] box "
                f"{lo.tolist()}..{hi.tolist()}, so the cursor cannot reach them; widen the box "
                "(or remove [cursor] to use the keys' bounding box)"), stacklevel=2)
        return lo, hi
    if not keys:
        return None
    cursors = np.array([c for _, c in keys])
    lo, hi = cursors.min(axis=0), cursors.max(axis=0)
    pad = KEYS_BOX_PAD * (float(np.max(hi - lo)) or 1.0)  # a flat side gets room too
    return lo - pad, hi + pad


def input_config(profile: Profile, key_sets: Sequence = (), box: str = "profile"):
    """The profile's [input] settings, with the cursor box of `cursor_box`."""
    from driver.input.config import parse_input_config

    config = parse_input_config(profile.input, profile.path)
    return replace(config, figure=profile.name).with_box(cursor_box(profile, key_sets, box))


def open_input(spec: str | None, profile: Profile, clock=time.monotonic, key_sets: Sequence = (),
               box: str | None = None, layers: Sequence[str] = ()):
    """An input source (a `driver.input.sources` spec, a recording's included) whose
    cursor box is `cursor_box(profile, key_sets, box)` (default: `default_box(spec)`),
    for the layers named `layers` (`layer_name`s, the run's first first)."""
    from driver.input.sources import open_source

    chosen = default_box(spec) if box is None else box
    return open_source(spec, input_config(profile, key_sets, chosen).with_layers(layers), clock)


def playback_box(profile: Profile, keyframe_sets, recorded) -> tuple[np.ndarray, np.ndarray] | None:
    """The cursor box a playback clamps to: the profile's [cursor] box if it has one (as
    `perform` did), else one around the keys (`cursor_box`) and every recorded
    cursor, so a path recorded around keys since edited is still played as recorded."""
    box = cursor_box(profile, keyframe_sets)
    if profile.cursor_box is not None or box is None:
        return box
    path = np.vstack([perf.cursor_path(i) for perf, i in recorded])
    # fmin/fmax pass over a NaN cursor (an edited file): it is the tick's to refuse, as
    # not finite, not the box's to turn into a box of NaN.
    return (np.fmin(box[0], np.fmin.reduce(path, axis=0)),
            np.fmax(box[1], np.fmax.reduce(path, axis=0)))


def playback_config(profile: Profile, keyframe_sets, recorded):
    """The input settings a playback's recording sources map through (`input_config`
    with `playback_box`'s box): the live `play` and its `--export` clamp the recorded
    cursors with these, so both render the same goals."""
    return input_config(profile).with_box(playback_box(profile, keyframe_sets, recorded))


def layer_name(keys_path: str, taken: Sequence[str]) -> str:
    """A layer's name: its keys file's stem, made unique."""
    stem = base = Path(keys_path).stem
    n = 2
    while stem in taken:
        stem, n = f"{base}{n}", n + 1
    return stem


def recording_header(profile: Profile, layers: Sequence, rate_hz: float | None, sound=None):
    """The header of a recording of a run of `layers` (`driver.live.Layer`s), timed on
    `sound` (a `driver.sound.Sound`) if given."""
    from spatialkey.performance import RecordedLayer, file_sha256, new_header

    timed = None if sound is None else sound.info.recorded()
    return new_header(
        profile=profile.name, profile_path=str(profile.path), rate_hz=rate_hz,
        servos=[servo_key(s.bus, s.id) for s in profile.servos], version=__version__,
        layers=[RecordedLayer(la.name, la.keys_path, file_sha256(la.keys_path), la.keys.joints,
                              la.input_spec) for la in layers], sound=timed)

"""Playback: a recorded cursor path re-rendered through the CURRENT keys.

A recording keeps the cursor of every layer at every tick, so an edited key
set re-renders the same performance. One layer of a recording as an input source,
time-scaled by ``speed``, is `driver.input.sources.recording` (also the
``recording:FILE[#LAYER]`` input of `perform`, so a second pass can be
recorded over a first); this owns `recorded_cursors` (the layers of several
recordings, matched to the key sets given), `recording_notes` (a recording
made on another profile, layers given in the wrong order, edited keys),
`servo_ticks` / `servo_tracks` / `export_csv`
(the per-servo angle tracks the current keys give, offline, for other tools),
and the comparisons a recording allows: tracking error (goal vs present) and
how closely one recording's goals follow another's.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from driver import safety
from driver.errors import InputError
from driver.input import mapping
from driver.input.sources.recording import check_speed, recording_settings
from driver.session import playback_config
from driver.tickmath import Ticker, TickMath
from spatialkey.files import atomic_write_text
from spatialkey.performance import Performance, file_sha256, read_performance, servo_key

if TYPE_CHECKING:
    from driver.profile import Profile
    from driver.sound import SoundInfo


def recorded_cursors(paths: Sequence[str | os.PathLike], n_sets: int):
    """[(Performance, layer index)] for `n_sets` key sets, from the recordings' layers in order.

    A layered recording supplies one entry per layer, so ``play RIG head.json arms.json
    both.jsonl`` and ``play RIG head.json arms.json head.jsonl arms.jsonl`` both work; a
    single recorded layer drives every set (one cursor for all, as in `perform`)."""
    perfs = [read_performance(p) for p in paths]
    for perf in perfs:
        if not perf.ticks:
            raise InputError(f"{perf.path}: the recording has no ticks to play")
    layers = [(perf, i) for perf in perfs for i in range(len(perf.header.layers))]
    if len(layers) == 1:
        return layers * n_sets
    if len(layers) != n_sets:
        names = ", ".join(f"{p.path} ({len(p.header.layers)})" for p in perfs)
        raise InputError(f"{n_sets} key set(s) need {n_sets} recorded layer(s) (or one for "
                         f"all); the recordings have {len(layers)}: {names}. Give one layer per "
                         "key set, in order")
    return layers


def recording_notes(profile: Profile, keys_paths: Sequence[str], keyframe_sets,
                    recorded) -> list[str]:
    """What a performer should know before `recorded` (from `recorded_cursors`) drives the
    key sets loaded from `keys_paths` on `profile`: ``warning: ...`` for a recording made on another
    profile or a layer recorded for other joints (KEYS given in the wrong order), ``note:
    ...`` for keys edited since the recording (expected: that is what play is for)."""
    notes = []
    for perf in {id(p): p for p, _ in recorded}.values():
        if perf.header.profile != profile.name:
            notes.append(f"warning: {perf.path} was recorded on profile {perf.header.profile!r}, "
                         f"playing on {profile.name!r} ({profile.path}): its cursor path drives "
                         "these keys on this rig; try a low --speed first")
    one_for_all = len({(id(p), i) for p, i in recorded}) == 1 and len(keys_paths) > 1
    for path, kset, (perf, i) in zip(keys_paths, keyframe_sets, recorded, strict=True):
        layer = perf.header.layers[i]
        joints = kset.joints
        if not one_for_all and set(joints) != set(layer.joints):
            notes.append(f"warning: {path} covers {', '.join(joints)}, but layer {layer.name!r} "
                         f"of {perf.path} was recorded for {', '.join(layer.joints)} (from "
                         f"{layer.keys}); give the KEYS files in the recorded layers' order")
        elif file_sha256(path) != layer.keys_sha256:
            notes.append(f"note: {path} differs from the keys layer {layer.name!r} of {perf.path} "
                         "was recorded with: playing through the current keys")
    return notes


def check_reach(rig: TickMath, keys_paths: Sequence[str], recorded) -> None:
    """Refuse (InputError), before anything opens or moves, a playback with a cursor the
    keys cannot pose: not finite, or out of its set's reach (`TickMath.first_refused`). `rig`
    is the playback's (`driver.live.make_tick_math`), `recorded` from `recorded_cursors`.

    A recording's cursors stayed in the box of the run that made it, but an edited (or
    badly mended) file may hold any number. Played, it reaches the rig unclamped when the
    profile has no [cursor] box (`driver.session.playback_box` then widens the box to the
    whole path), and the tick would refuse it mid-run, the figure part way through the
    take; with a box, the cursor is clamped into it first, as here."""
    box = rig.profile.cursor_box
    for k, (keys_path, (perf, i)) in enumerate(zip(keys_paths, recorded, strict=True)):
        path = perf.cursor_path(i)
        fed = path if box is None else np.minimum(np.maximum(path, box[0]), box[1])
        refused = rig.first_refused(k, fed)
        if refused is None:
            continue
        row, why = refused
        layer = perf.header.layers[i].name
        where = f"{perf.path}, line {row + 2} (t = {perf.ticks[row].t:.3f} s, layer {layer!r})"
        said = f"cursor {path[row].tolist()}"
        if box is not None and not np.array_equal(fed[row], path[row], equal_nan=True):
            said += (f", kept inside the [cursor] box of {rig.profile.path} at "
                     f"{fed[row].tolist()},")
        fix = ("correct that line's cursor (was the recording edited?), or give the profile "
               f"({rig.profile.path}) a [cursor] box around the keys: playback keeps the "
               "cursor inside it" if box is None else
               "correct that line's cursor (was the recording edited?), or bring the "
               f"[cursor] box of {rig.profile.path} in around the keys")
        body = (f"its {said} is not finite, which no keys can pose" if why == "not finite"
                else f"its {said} is {why} of {keys_path}, too far out for them to pose")
        raise InputError(f"{where}: {body}: playing would stop at that tick, part way through "
                         f"the take. Nothing was played; {fix}")


def servo_tracks(profile: Profile, keyframe_sets, recorded, speed: float = 1.0,
                 keys_paths: Sequence[str] | None = None):
    """(t (T,), angles_deg (T, N)): `servo_ticks`' positions in degrees, on the recording's
    own ticks."""
    t, _, angles = servo_ticks(profile, keyframe_sets, recorded, speed, keys_paths)
    return t, angles


def servo_ticks(profile: Profile, keyframe_sets, recorded, speed: float = 1.0,
                keys_paths: Sequence[str] | None = None, rate_hz: float | None = None):
    """(t (T,), command_ticks (T, N) int, angles_deg (T, N)) the current keys give along
    the recorded cursors, limited and speed-clamped as the live loop would, starting at
    the first pose.
    `keys_paths`, the sets' files, name the set in a refusal (a cursor out of its reach).
    `command_ticks` are what goes on the wire each tick (rounded, within the limits);
    the angles are of the unrounded ramp position. `rate_hz`: ticks at k / rate_hz of
    playing time over the take, as a loop at that rate polls it (default: the
    recording's own ticks).

    The cursors are kept in the cursor box the live `play` keeps them in, by the same
    code: `driver.input.mapping.clamp` with the settings of the live playback's own
    sources (`recording_settings` of `driver.session.playback_config`). A cursor outside
    the profile's [cursor] box is exported where the live `play` sends it, not where the
    file has it. (The whole path at once, not a source polled tick by tick: for a
    5-minute take, 30 000 ticks, that took 1.26 s against 0.25 s, as fast as before.)"""
    check_speed(speed)
    rig = TickMath(profile, keyframe_sets, sources=keys_paths)
    limits = safety.Limits.from_profile(profile)
    settings = recording_settings(playback_config(profile, keyframe_sets, recorded))
    # Every layer on the first recording's ticks, each from its own start, as the live
    # loop polls each layer's source from its own first poll on its one clock.
    t = recorded[0][0].times_s
    if rate_hz is not None:  # the loop's own ticks, in recording time (speed scales it)
        t = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * rate_hz / speed + 1e-9)) + 1
                             ) * speed / rate_hz
    paths = []
    for perf, i in recorded:
        at = perf.times_s - perf.times_s[0]
        path = np.stack([np.interp(t - t[0], at, perf.cursor_path(i)[:, a]) for a in range(3)],
                        axis=1)
        paths.append(mapping.clamp(path, settings))
    cursors = np.stack(paths, axis=1)  # (T, S, 3)
    # The start: the first pose (within the limits), solved from the angles at zero.
    goals, previous = rig.goal_ticks(cursors[0], rig.ticks_to_angles(rig.zero_ticks))
    ticker = Ticker(rig, safety.start(limits, np.clip(goals, limits.low_ticks,
                                                      limits.high_ticks)), previous)
    angles = np.empty((len(t), len(rig.servo_names)))
    commands = np.empty((len(t), len(rig.servo_names)), dtype=np.int64)
    for k in range(len(t)):
        state = ticker.step(cursors[k], (t[k] - t[k - 1]) / speed if k else 0.0)
        angles[k] = rig.ticks_to_angles(state.position_ticks)
        commands[k] = state.command_ticks
    return (t - t[0]) / speed, commands, angles


def export_csv(path: str | os.PathLike, servo_names: Sequence[str], t_s: np.ndarray,
               angles_deg: np.ndarray, *, replace: bool = True) -> None:
    """Per-servo angle tracks, one row per tick: ``t_s, <servo>_deg, ...``; written atomically
    (``replace=False``: never over an existing file, `spatialkey.files.atomic_write_text`)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["t_s", *(f"{n}_deg" for n in servo_names)])
    for t, row in zip(t_s, angles_deg, strict=True):
        writer.writerow([f"{t:.6f}", *(f"{a:.4f}" for a in row)])
    atomic_write_text(path, buf.getvalue(), replace=replace)


def tracking_errors_deg(profile: Profile, perf: Performance) -> tuple[np.ndarray, np.ndarray]:
    """(t (T,), |last goal − present| in degrees (T, N), NaN for servos not read) at each
    feedback tick.

    A tick's ``present`` is read at its start, before its own goals go out, so it is
    compared with the goals of the tick before."""
    keys = [servo_key(s.bus, s.id) for s in profile.servos]
    per_deg = profile.servo_arrays.ticks_per_deg
    pairs = [(before, tk) for before, tk in zip(perf.ticks, perf.ticks[1:], strict=False)
             if tk.present]
    t = np.array([tk.t for _, tk in pairs])
    rows = np.array([[before.goals[k] - tk.present[k] if k in tk.present else np.nan
                      for k in keys] for before, tk in pairs], dtype=float)
    return t, np.abs(rows.reshape(-1, len(keys))) / per_deg


def goal_difference_deg(profile: Profile, reference: Performance, other: Performance) -> np.ndarray:
    """|goal of `other` − goal of `reference` at the same time| in degrees (T, N): how
    closely a playback reproduced a recording (time-interpolated; ticks need not align)."""
    keys = [servo_key(s.bus, s.id) for s in profile.servos]
    per_deg = profile.servo_arrays.ticks_per_deg
    ref, got = reference.goal_ticks(keys), other.goal_ticks(keys)
    t = np.clip(other.times_s, reference.times_s[0], reference.times_s[-1])
    expected = np.stack([np.interp(t, reference.times_s, ref[:, i]) for i in range(ref.shape[1])],
                        axis=1)
    return np.abs(got - expected) / per_deg


def playback_sound(perf: Performance, given: str, force: bool = False
                   ) -> tuple[SoundInfo, list[str]]:
    """(the sound to play `perf` with, as read, and notes): `given` (``play --audio FILE``), or
    with ``""`` the one its header names (as written, else beside the recording). An
    `InputError` names the files: for a recording not timed on a sound and no file given,
    a missing file, or one whose SHA-256 differs from the header's (unless `force`: then
    a warning note)."""
    from driver.sound import read_info

    timed = perf.header.sound
    notes: list[str] = []
    if not given:
        if timed is None:
            raise InputError(f"{perf.path}: the recording was not timed on a sound (perform "
                             "--audio); give the sound to play with it: --audio FILE")
        given = timed.file
        if not os.path.exists(given):
            beside = os.path.join(os.path.dirname(perf.path), os.path.basename(given))
            if not os.path.exists(beside):
                raise InputError(f"{perf.path}: the sound it was timed on, {given}, is not "
                                 f"there (nor beside the recording, {beside}); give it: "
                                 "--audio FILE")
            given = beside
    info = read_info(given)  # names the file if it is missing or not a sound
    if timed is None:
        notes.append(f"note: {perf.path} was not timed on a sound: {given} plays from its "
                     "first tick, on the sound's clock")
    elif info.sha256 != timed.sha256:
        how = [f"SHA-256 {info.sha256[:12]}… against {timed.sha256[:12]}…"]
        if abs(info.length_s - timed.length_s) > 0.5 / info.sample_rate_hz:
            how.append(f"{info.length_s:.3f} s long against {timed.length_s:.3f} s")
        if info.sample_rate_hz != timed.sample_rate_hz:
            how.append(f"{info.sample_rate_hz} Hz against {timed.sample_rate_hz} Hz")
        said = (f"{given} differs from the sound {perf.path} was timed on ({timed.file}): "
                f"{', '.join(how)}")
        if not force:
            raise InputError(f"{said}; give the same file, or --force to play the take with "
                             "this one")
        notes.append(f"warning: {said}; playing it anyway (--force)")
    return info, notes

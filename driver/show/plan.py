"""A show's cues rendered for its figures, offline: `plan_show(show) -> ShowPlan`.

Loads what the show file names (each figure's profile and keys, each cue's and the idle's
takes), renders every take through the current keys as `play` would send it
(`driver.play.servo_tracks`: limited and speed-clamped), and checks every ramp the show
makes in order against its ``ramp_s`` (`ramps`): a cue's first pose from where the figure
can be when it starts (the previous cue's end, any pose of the idle take or of a looping
cue, the rest pose before the first), a looping take's end back to its start, the idle
take's start from a cue's end, and the rest pose after the last cue. A ramp is the
longest any servo takes at its ``max_speed_dps``. Every refusal is a `ShowError` naming
the show file, the cue and the key. Nothing opens a bus.

The rest pose is the pose at each layer's cursor home (the profile's ``[input] home``,
else the middle of the cursor box), where a ``perform`` run starts its cursor.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from driver.errors import RigError
from driver.show.showfile import Cue, Show, ShowError, ShowFigure

if TYPE_CHECKING:
    from driver.input.mapping import MapSettings
    from driver.profile import Profile

#: The idle take's label in messages (cues are ``cue N 'name'``).
IDLE = "the idle take"


@dataclass(frozen=True, eq=False)
class Track:
    """One take (a cue's or the idle's) rendered for one figure."""

    label: str  # ``cue 2 'wave'`` or ``the idle take``
    paths: tuple[Path, ...]
    recorded: tuple  # ((Performance, layer), ...): one per layer of the figure
    layer_paths: tuple[Callable[[float], tuple[np.ndarray, int]], ...]  # cursor(t_s)
    settings: MapSettings  # the cursor's mapping settings (the box it is clamped to), as play's
    duration_s: float
    t_s: np.ndarray  # (T,)
    angles_deg: np.ndarray  # (T, N) servo angles, as `play` sends them
    ticks: np.ndarray  # (T, N) goal ticks

    def cursors_at(self, t_s: float) -> np.ndarray:
        """(layers, 3): every layer's cursor `t_s` into the take, in its box."""
        from driver.input import mapping

        return np.stack([mapping.clamp(path(t_s)[0], self.settings)
                         for path in self.layer_paths])


@dataclass(frozen=True, eq=False)
class FigurePlan:
    figure: ShowFigure
    profile: Profile
    keys_paths: tuple[str, ...]
    sets: tuple  # KeyframeSets, one per layer
    layer_names: tuple[str, ...]
    covered: np.ndarray  # (N,) bool: servos some layer drives (the others hold)
    layer_servos: tuple[np.ndarray, ...]  # (N,) bool per layer: the servos it drives
    speed_dps: np.ndarray  # (N,)
    rest_cursors: np.ndarray  # (layers, 3)
    rest_angles_deg: np.ndarray  # (N,)
    rest_ticks: np.ndarray  # (N,)
    cues: dict  # cue number → Track (cues that give this figure takes)
    idle: Track | None

    @property
    def servo_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.profile.servos)

    def layer_index(self, stem: str) -> int:
        """The layer whose keys file has this stem (`driver.show.LiveLayer.layer`)."""
        return [Path(p).stem for p in self.keys_paths].index(stem)


@dataclass(frozen=True)
class Ramp:
    """One ramp the show makes in order, for one figure."""

    figure: str
    into: str  # what it ramps to: ``cue 2 'wave'``, the idle take, ``rest``
    start: str  # from where: ``the end of cue 1 'hello'``, ...
    seconds: float
    servo: str  # the servo that takes longest
    cue: Cue | None  # the cue it belongs to (None: the idle take or the rest)


@dataclass(frozen=True, eq=False)
class ShowPlan:
    show: Show
    figures: tuple[FigurePlan, ...]
    ramps: tuple[Ramp, ...]
    sound_s: dict  # cue number → its sound's length in seconds

    def cue_length_s(self, cue: Cue) -> float:
        """The cue's length: its longest figure's take, or its sound if that is longer."""
        return max([f.cues[cue.number].duration_s for f in self.figures
                    if cue.number in f.cues] + [self.sound_s.get(cue.number, 0.0)])


def plan_show(show: Show, *, check_ramps: bool = True) -> ShowPlan:
    """Load and render everything `show` names; refuse (ShowError) a ramp over ramp_s."""
    figures = tuple(_figure_plan(show, f) for f in show.figures)
    found = tuple(r for f in figures for r in ramps(show, f))
    plan = ShowPlan(show, figures, found, _sound_lengths(show))
    if check_ramps:
        for r in found:
            if r.seconds > show.ramp_s:
                raise ShowError(
                    f"figure {r.figure!r} needs {r.seconds:.2g} s to ramp from {r.start} to "
                    f"{r.into}'s first pose ({r.servo} at its max_speed_dps), longer than the "
                    f"show's ramp_s {show.ramp_s:g}; start the take nearer where the figure is "
                    "then, or raise ramp_s", path=str(show.path),
                    cue=None if r.cue is None else r.cue.label,
                    key="takes" if r.cue is not None else "idle.takes" if r.into == IDLE
                    else "ramp_s")
    return plan


def _sound_lengths(show: Show) -> dict[int, float]:
    """Each cue's sound's length; a file that is no sound refused naming the cue."""
    from driver.sound import read_info

    out = {}
    for cue in show.cues:
        if cue.sound is not None:
            try:
                out[cue.number] = read_info(cue.sound).length_s
            except (RigError, ValueError) as exc:
                raise ShowError(f"{exc}", path=str(show.path), cue=cue.label,
                                key="sound") from None
    return out


def _figure_plan(show: Show, figure: ShowFigure) -> FigurePlan:
    from driver.live import make_tick_math
    from driver.profile import load_profile
    from driver.session import input_config, layer_name
    from spatialkey import KeyframeSet

    where = str(show.path)
    key = f"figure {figure.name!r} keys"
    profile = load_profile(figure.profile_path)
    keys_paths = tuple(str(p) for p in figure.keys_paths)
    try:
        sets = tuple(KeyframeSet.load(p) for p in keys_paths)
        rig = make_tick_math(profile, sets, keys_paths)
    except (RigError, ValueError) as exc:
        raise ShowError(f"{exc}", path=where, key=key) from None
    names: list[str] = []
    for p in keys_paths:
        names.append(layer_name(p, names))
    layer_servos = []
    for i, kset in enumerate(sets):
        drives = {n for j in profile.joints if j.name in kset.joints for n in j.servos}
        if i == 0 and profile.root is not None:  # the first set drives the root (TickMath)
            drives |= set(profile.root.servos)
        layer_servos.append(np.array([s.name in drives for s in profile.servos]))
    covered = np.logical_or.reduce(layer_servos)
    home = np.asarray(input_config(profile, sets).settings_for("script").home, dtype=float)
    rest_cursors = np.tile(home, (len(sets), 1))
    goals, _ = rig.goal_ticks(rest_cursors, rig.ticks_to_angles(rig.zero_ticks))
    limits_lo, limits_hi = profile.servo_arrays.low_ticks, profile.servo_arrays.high_ticks
    rest_ticks = np.floor(np.clip(goals, limits_lo, limits_hi) + 0.5)
    tracks = {}
    for cue in show.cues:
        paths = cue.takes.of(figure.name)
        if paths:
            tracks[cue.number] = _track(show, profile, sets, keys_paths, rig, cue.label, paths,
                                        cue, "takes" if len(show.figures) == 1 else
                                        f"takes_by_figure.{figure.name}")
    idle = None
    if show.idle is not None and show.idle.of(figure.name):
        idle = _track(show, profile, sets, keys_paths, rig, IDLE, show.idle.of(figure.name),
                      None, "idle.takes" if len(show.figures) == 1 else
                      f"idle.takes_by_figure.{figure.name}")
    return FigurePlan(figure, profile, keys_paths, sets, tuple(names), covered,
                      tuple(layer_servos),
                      profile.servo_arrays.max_speed_dps, rest_cursors,
                      rig.ticks_to_angles(rest_ticks), rest_ticks, tracks, idle)


def _track(show: Show, profile: Profile, sets, keys_paths, rig, label: str, paths, cue: Cue | None,
           key: str) -> Track:
    from driver.input.sources.recording import recording_path, recording_settings
    from driver.play import check_reach, recorded_cursors, servo_tracks
    from driver.session import playback_config

    where = str(show.path)
    try:
        recorded = recorded_cursors(paths, len(sets))
        check_reach(rig, keys_paths, recorded)
        t_s, angles = servo_tracks(profile, sets, recorded, 1.0, keys_paths)
        layer_paths = tuple(recording_path(perf, i)[0] for perf, i in recorded)
    except (RigError, ValueError) as exc:  # a PerformanceError is a ValueError too
        raise ShowError(f"{exc}", path=where, cue=None if cue is None else cue.label,
                        key=key) from None
    settings = recording_settings(playback_config(profile, sets, recorded))
    return Track(label, tuple(paths), tuple(recorded), layer_paths, settings,
                 float(t_s[-1]) if len(t_s) else 0.0, t_s, angles,
                 rig.angles_to_ticks(angles))


def ramp_s(plan: FigurePlan, start_ticks: np.ndarray, into_ticks: np.ndarray
           ) -> tuple[float, str]:
    """(seconds, the slowest servo) to ramp from every row of `start_ticks` ((k, N) or
    (N,)) to `into_ticks` (N,) at the servos' max_speed_dps; servos no layer drives hold."""
    per_deg = plan.profile.servo_arrays.ticks_per_deg
    start = np.atleast_2d(start_ticks)
    seconds = np.abs(start - into_ticks).max(axis=0) / per_deg / plan.speed_dps
    seconds = np.where(plan.covered, seconds, 0.0)
    i = int(np.argmax(seconds))
    return float(seconds[i]), plan.servo_names[i]


def ramps(show: Show, plan: FigurePlan) -> list[Ramp]:
    """Every ramp the show makes in order for the figure of `plan` (see the module)."""
    out: list[Ramp] = []
    idle = plan.idle
    name = plan.figure.name

    def add(into: str, start: str, start_ticks, into_ticks, cue: Cue | None) -> None:
        seconds, servo = ramp_s(plan, start_ticks, into_ticks)
        out.append(Ramp(name, into, start, seconds, servo, cue))

    # Where the figure can be while it waits: (label, ticks (k, N)).
    here: list[tuple[str, np.ndarray]] = (
        [("any pose of the idle take", idle.ticks)] if idle is not None
        else [("the rest pose", plan.rest_ticks[None, :])])
    if idle is not None:
        add(IDLE, "the rest pose", plan.rest_ticks, idle.ticks[0], None)
        add(IDLE, "its own end (it loops)", idle.ticks[-1], idle.ticks[0], None)
    for cue in show.cues:
        track = plan.cues.get(cue.number)
        if track is None:
            continue  # the figure holds where it is during this cue
        for start, ticks in here:
            add(cue.label, start, ticks, track.ticks[0], cue)
        if cue.loops != 1:
            add(cue.label, "its own end (it loops)", track.ticks[-1], track.ticks[0], cue)
        end = track.ticks if cue.loops == 0 else track.ticks[-1:]
        said = "any pose of " + cue.label if cue.loops == 0 else "the end of " + cue.label
        nxt = _next(show, cue)
        if idle is not None and (nxt is None or nxt.wait_s is None):
            add(IDLE, said, end, idle.ticks[0], cue)
        here = [(said, end)] + ([("any pose of the idle take", idle.ticks)]
                                if idle is not None and (nxt is None or nxt.wait_s is None)
                                else [])
    if idle is None:
        for start, ticks in here:
            add("rest", start, ticks, plan.rest_ticks, None)
    return out


def _next(show: Show, cue: Cue) -> Cue | None:
    return show.cues[cue.number] if cue.number < len(show.cues) else None


def check_text(plan: ShowPlan) -> str:
    """What ``show --check`` prints: the cue list, each cue's length and its poses (servo
    angles) at its start and end, per figure; the longest ramp into each."""
    show = plan.show
    lines = [f"show {show.name!r} ({show.path}): {len(show.cues)} cue(s), "
             f"{len(show.figures)} figure(s), ramp_s {show.ramp_s:g}"]
    longest: dict[tuple[str, str], Ramp] = {}
    for each in plan.ramps:
        k = (each.figure, each.into)
        if k not in longest or each.seconds > longest[k].seconds:
            longest[k] = each

    def poses(f: FigurePlan, track: Track) -> list[str]:
        names = f.servo_names
        return [f"    start: {_angles(names, track.angles_deg[0])}",
                f"    end:   {_angles(names, track.angles_deg[-1])}"]

    for f in plan.figures:
        if f.idle is not None:
            r = longest.get((f.figure.name, IDLE))
            lines.append(f"  idle [{f.figure.name}] {', '.join(p.name for p in f.idle.paths)}: "
                         f"{f.idle.duration_s:.2f} s, looped" + (
                             f"; ramp up to {r.seconds:.2f} s" if r else ""))
            lines += poses(f, f.idle)
    for cue in show.cues:
        wait = "GO" if cue.wait_s is None else f"{cue.wait_s:g} s after the previous"
        loop = {0: "loops until GO", 1: "once"}.get(cue.loops, f"{cue.loops} times")
        extra = "".join([f", sound {cue.sound.name} ({plan.sound_s[cue.number]:.2f} s)"
                         if cue.sound else "",
                         f", starts at {cue.start_tc}" if cue.start_tc else "",
                         f", layer {cue.live.layer!r} live from {cue.live.input}"
                         if cue.live else ""])
        lines.append(f"{cue.number}. {cue.name!r}: {plan.cue_length_s(cue):.2f} s, waits for "
                     f"{wait}, {loop}{extra}")
        for f in plan.figures:
            track = f.cues.get(cue.number)
            if track is None:
                lines.append(f"  [{f.figure.name}] holds")
                continue
            r = longest.get((f.figure.name, cue.label))
            lines.append(f"  [{f.figure.name}] {', '.join(p.name for p in track.paths)}: "
                         f"{track.duration_s:.2f} s" + (
                             f"; ramp up to {r.seconds:.2f} s ({r.servo}, from {r.start})"
                             if r else ""))
            lines += poses(f, track)
    for f in plan.figures:
        r = longest.get((f.figure.name, "rest"))
        if r is not None:
            lines.append(f"end [{f.figure.name}]: back to rest, ramp {r.seconds:.2f} s: "
                         f"{_angles(f.servo_names, f.rest_angles_deg)}")
        else:
            lines.append(f"end [{f.figure.name}]: the idle take, until stopped")
    return "\n".join(lines)


def _angles(names: Sequence[str], angles_deg) -> str:
    return " ".join(f"{n}={round(float(a), 1) + 0.0:.1f}"  # + 0.0: no "-0.0"
                    for n, a in zip(names, angles_deg, strict=True))

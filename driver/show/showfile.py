"""The show file (TOML): its figures, its cues and the idle take, parsed and checked into
frozen dataclasses by `load_show(path) -> Show`; no bus, nothing moves.

Paths in the file are relative to the show file's folder and are kept absolute here.
Every problem is a `ShowError` (a `driver.errors.ProfileError`) naming the show file, the
cue (its number and name) and the key, and saying what to do; a missing profile, keys
file, take or sound is named with its path. The profiles are loaded (checked) here; the
keys, the takes and the ramps between cues are checked by `driver.show.plan`, which the
``show`` command runs before anything opens. The format is documented in docs/show.md.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from driver._toml import Table, read_toml
from driver.errors import ProfileError

#: The longest a bumpless ramp to a cue's first pose may take, unless the file says.
DEFAULT_RAMP_S = 3.0
DEFAULT_RATE_HZ = 100.0
#: ``HH:MM:SS:FF`` (``;`` before the frames: drop-frame).
TIMECODE = re.compile(r"(\d{2}):([0-5]\d):([0-5]\d)[:;.](\d{2})")

_TOP_KEYS = ("name", "rate_hz", "ramp_s", "figure", "idle", "cue")
_FIGURE_KEYS = ("name", "profile", "keys")
_IDLE_KEYS = ("takes", "takes_by_figure")
_CUE_KEYS = ("name", "takes", "takes_by_figure", "sound", "wait", "loop", "start", "live")
_LIVE_KEYS = ("layer", "input")


class ShowError(ProfileError):
    """A show file is malformed: names the file, the cue (``cue 2 "hello"``) and the key."""

    def __init__(self, message: str, *, path: str | None = None, cue: str | None = None,
                 key: str | None = None):
        self.path, self.cue, self.key = path, cue, key
        where = ", ".join(p for p in (path, cue, f"key {key!r}" if key else None) if p)
        Exception.__init__(self, f"{where}: {message}" if where else message)


@dataclass(frozen=True)
class ShowFigure:
    """One figure: its profile and its layers (keys files, as ``perform PROFILE KEYS...``)."""

    name: str
    profile_path: Path
    keys_paths: tuple[Path, ...]


@dataclass(frozen=True)
class LiveLayer:
    """A layer driven live during a cue: `layer` (a keys file's stem) from `input` (a spec)."""

    layer: str
    input: str
    figure: str


@dataclass(frozen=True)
class Takes:
    """Recordings by figure name: one per layer, or one for all the figure's layers (as
    ``play``). A figure a cue gives none holds where it is during that cue."""

    by_figure: Mapping[str, tuple[Path, ...]]

    def of(self, figure: str) -> tuple[Path, ...]:
        return self.by_figure.get(figure, ())

    @property
    def paths(self) -> tuple[Path, ...]:
        return tuple(p for paths in self.by_figure.values() for p in paths)


@dataclass(frozen=True)
class Cue:
    """One cue. `number` is 1-based, in file order. `wait_s` None: waits for a GO; else it
    starts that many seconds after the previous cue ends (the first: after the show starts).
    `loops`: 1 plays once, n plays n times, 0 loops until the next GO."""

    number: int
    name: str
    takes: Takes
    sound: Path | None = None
    wait_s: float | None = None
    loops: int = 1
    start_tc: str | None = None  # a timecode "HH:MM:SS:FF" it starts at when chasing
    live: LiveLayer | None = None

    @property
    def label(self) -> str:
        """``cue 2 "hello"``: how messages name it."""
        return f"cue {self.number} {self.name!r}"


@dataclass(frozen=True)
class Show:
    path: Path
    name: str
    rate_hz: float
    ramp_s: float
    figures: tuple[ShowFigure, ...]
    cues: tuple[Cue, ...]
    idle: Takes | None = None  # looped between cues (after a cue, until the next GO)

    def figure(self, name: str) -> ShowFigure:
        for f in self.figures:
            if f.name == name:
                return f
        raise KeyError(name)


def load_show(path: str | Path) -> Show:
    """Read and check the show file at `path` (see the module's docstring)."""
    path = Path(path)
    where = str(path)
    raw = read_toml(path, "show", ShowError)
    folder = path.resolve().parent
    top = _Table(where, None, "", raw, _TOP_KEYS)
    name = top.get("name", str, default=path.stem)
    rate_hz = top.get("rate_hz", float, default=DEFAULT_RATE_HZ)
    if not 0 < rate_hz <= 10_000:
        top.fail("rate_hz", f"expected a rate in Hz above 0 (100 is usual), got {rate_hz:g}")
    ramp_s = top.get("ramp_s", float, default=DEFAULT_RAMP_S)
    if not 0 < ramp_s <= 600:
        top.fail("ramp_s", f"expected seconds above 0, at most 600, got {ramp_s:g}")
    figures = _figures(top, folder)
    names = tuple(f.name for f in figures)
    idle = None
    if "idle" in raw:
        idle_table = top.sub("idle", _IDLE_KEYS)
        idle = _takes(idle_table, folder, names, required=True)
    cues_raw = top.get("cue", list, default=None)
    if not cues_raw:
        top.fail("cue", "the show has no cues; add at least one [[cue]] with a name and takes")
    cues: list[Cue] = []
    seen: dict[str, int] = {}
    for number, entry in enumerate(cues_raw, start=1):
        label = f"cue {number}"
        if not isinstance(entry, dict):
            raise ShowError(f"expected a [[cue]] table, got {entry!r}", path=where, cue=label)
        cue = _cue(_Table(where, label, "", entry), number, folder, figures)
        if cue.name in seen:
            raise ShowError(f"cue {seen[cue.name]} has this name already; give each cue "
                            "its own name", path=where, cue=cue.label, key="name")
        seen[cue.name] = number
        cues.append(cue)
    return Show(path=path, name=name, rate_hz=rate_hz, ramp_s=ramp_s, figures=figures,
                cues=tuple(cues), idle=idle)


class _Table(Table):
    """`driver._toml.Table` whose errors are `ShowError`s naming the cue too."""

    def __init__(self, where, cue, prefix, data, allowed=None):
        self.cue = cue
        super().__init__(where, prefix, data, allowed)

    def fail(self, name: str, message: str):
        raise ShowError(message, path=self.where, cue=self.cue, key=self.key(name))

    def get(self, name, kind, default=...):
        if kind is list:  # an array of tables ([[cue]]): only the type is checked here
            value = self.data.get(name, default)
            if value is ...:
                self.fail(name, f"missing required key {name!r}; add it")
            if value is not default and not isinstance(value, list):
                self.fail(name, f"expected [[{name}]] tables, got {value!r}")
            return value
        return super().get(name, kind) if default is ... else super().get(name, kind, default)

    def sub(self, name, allowed, default=...):
        data = self.get(name, dict) if default is ... else self.get(name, dict, default)
        return _Table(self.where, self.cue, self.key(name), data, allowed)


def _file(table: _Table, key: str, value: str, folder: Path, what: str) -> Path:
    """`value` (relative to the show file's folder) as an absolute path; it must exist."""
    found = folder / value
    if not found.is_file():
        table.fail(key, f"no such {what}: {found}" + ("" if Path(value).is_absolute() else
                                                       " (paths are relative to the show "
                                                       "file's folder)"))
    return found


def _figures(top: _Table, folder: Path) -> tuple[ShowFigure, ...]:
    from driver.profile import load_profile

    entries = top.get("figure", list, default=None)
    if not entries:
        top.fail("figure", "the show has no figure; add a [[figure]] with its profile and "
                           "keys (profile = \"figure.toml\", keys = [\"body.json\"])")
    figures: list[ShowFigure] = []
    for n, entry in enumerate(entries, start=1):
        if not isinstance(entry, dict):
            top.fail(f"figure[{n}]", f"expected a [[figure]] table, got {entry!r}")
        t = _Table(top.where, None, f"figure[{n}]", entry, _FIGURE_KEYS)
        profile_path = _file(t, "profile", t.get("profile", str), folder, "profile")
        keys = t.get("keys", list[str])
        if not keys:
            t.fail("keys", "no keys files; give its layers, e.g. keys = [\"body.json\"]")
        keys_paths = tuple(_file(t, "keys", k, folder, "keys file") for k in keys)
        if len(set(keys_paths)) < len(keys_paths):
            t.fail("keys", "a keys file is given twice; give each layer once")
        name = t.data.get("name")
        if name is None:
            try:
                name = load_profile(profile_path).name
            except ProfileError as exc:
                t.fail("profile", f"the profile does not load: {exc}")
        else:
            name = t.get("name", str)
            try:
                load_profile(profile_path)
            except ProfileError as exc:
                t.fail("profile", f"the profile does not load: {exc}")
        if not str(name).strip() or "/" in name:
            t.fail("name", f"give the figure a name (no '/'), got {name!r}")
        if name in (f.name for f in figures):
            t.fail("name", f"two figures are named {name!r}; name each (name = \"head\")")
        figures.append(ShowFigure(name, profile_path, keys_paths))
    return tuple(figures)


def _takes(t: _Table, folder: Path, figures: tuple[str, ...], *, required: bool,
           allow_none: bool = False) -> Takes:
    """``takes`` (one figure) or ``takes_by_figure`` (each figure by name)."""
    if "takes" in t.data and "takes_by_figure" in t.data:
        t.fail("takes_by_figure", "give takes or takes_by_figure, not both")
    by: dict[str, tuple[Path, ...]] = {}
    if "takes" in t.data:
        if len(figures) > 1:
            t.fail("takes", f"the show has {len(figures)} figures ({', '.join(figures)}): say "
                            "whose takes these are with takes_by_figure = { "
                            f"{figures[0]} = [...] }}")
        paths = t.get("takes", list[str])
        if not paths:
            t.fail("takes", "no takes; give a recording (.jsonl) per layer, or one for all")
        by[figures[0]] = tuple(_file(t, "takes", p, folder, "take") for p in paths)
    elif "takes_by_figure" in t.data:
        table = t.sub("takes_by_figure", None)
        for figure in table.data:
            if figure not in figures:
                table.fail(figure, f"no figure named {figure!r}; the show's figures are "
                                   f"{', '.join(figures)}")
            got = table.get(figure, list[str])
            if not got:
                table.fail(figure, "no takes; give a recording (.jsonl) per layer, or one "
                                   "for all")
            by[figure] = tuple(_file(table, figure, p, folder, "take") for p in got)
        if not by:
            t.fail("takes_by_figure", "no figure's takes; give at least one figure = [\"take.jsonl\"]")
    elif required and not allow_none:
        t.fail("takes", "missing takes: give the recording(s) it plays (takes = "
                        "[\"take.jsonl\"])")
    return Takes(MappingProxyType(by))


def _input_spec(t: _Table, spec: str, folder: Path) -> str:
    """An input spec (`driver.input.sources`), its FILE (a script, a recording, a MIDI
    file) relative to the show file's folder and there."""
    from driver.input.kinds import kinds, specs, spoken

    name, _, arg = spec.partition(":")
    kind = kinds().get(name)
    if kind is None or not kind.accepts(arg):
        return t.fail("input", f"unknown input {spec!r}; use {spoken(specs())}")
    if "FILE" not in kind.spec:
        return spec
    file, sep, layer = arg.partition("#")
    return f"{name}:{_file(t, 'input', file, folder, 'input file')}{sep}{layer}"


def _cue(t: _Table, number: int, folder: Path, figures: tuple[ShowFigure, ...]) -> Cue:
    names = tuple(f.name for f in figures)
    name = t.get("name", str, default=f"cue {number}")
    if not name.strip():
        t.fail("name", "the name is empty; give the cue a name")
    t.cue = f"cue {number} {name!r}"
    _Table(t.where, t.cue, "", t.data, _CUE_KEYS)  # unknown keys, named with the cue's name
    live = None
    if "live" in t.data:
        lt = t.sub("live", _LIVE_KEYS)
        layer, spec = lt.get("layer", str), lt.get("input", str)
        owners = [f for f in figures if layer in (p.stem for p in f.keys_paths)]
        if not owners:
            stems = ", ".join(p.stem for f in figures for p in f.keys_paths)
            lt.fail("layer", f"no layer named {layer!r}; the layers (keys files' stems) are "
                             f"{stems}")
        live = LiveLayer(layer, _input_spec(lt, spec, folder), owners[0].name)
    takes = _takes(t, folder, names, required=True, allow_none=live is not None)
    sound = None
    if "sound" in t.data:
        sound = _file(t, "sound", t.get("sound", str), folder, "sound file")
    wait_s: float | None = None
    wait = t.data.get("wait", "go")
    if isinstance(wait, str):
        if wait != "go":
            t.fail("wait", f"expected \"go\" or a number of seconds, got {wait!r}")
    else:
        wait_s = t.get("wait", float)
        if wait_s < 0:
            t.fail("wait", f"expected seconds at least 0 (or \"go\"), got {wait_s:g}")
    loop = t.data.get("loop", False)
    if isinstance(loop, bool):
        loops = 0 if loop else 1
    elif isinstance(loop, int) and loop >= 1:
        loops = loop
    else:
        t.fail("loop", f"expected true (until the next GO), false or a count of plays "
                       f"(at least 1), got {loop!r}")
    start_tc = None
    if "start" in t.data:
        start_tc = t.get("start", str)
        m = TIMECODE.fullmatch(start_tc)
        if not m or int(m.group(1)) > 23 or int(m.group(4)) > 29:
            t.fail("start", f"expected a timecode \"HH:MM:SS:FF\" (hours to 23, frames to "
                            f"29), got {start_tc!r}")
    return Cue(number, name, takes, sound, wait_s, loops, start_tc, live)


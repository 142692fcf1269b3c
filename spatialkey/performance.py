"""Performance recordings: the JSON Lines writer and reader.

A recording is one header line, then one line per live-loop tick, then
(when the run ended in an orderly way) one stop line::

    {"format": "spatialkey.performance/1", "version": "0.1.0",
     "profile": "dxl_figure", "profile_path": "hw_profiles/dxl_figure.toml",
     "keys_sha256": "…", "rate_hz": 100.0, "started_at": "2026-…Z",
     "servos": ["body:1", "body:2", …],
     "layers": [{"name": "head", "keys": "head.json", "keys_sha256": "…",
                 "joints": ["neck", "jaw"], "input": "spacemouse"}, …]}
    {"t": 0.01, "cursor": [x, y, z], "buttons": 0, "goals": {"body:1": 2048, …}}
    {"t": 0.02, …, "present": {"body:1": 2040, …}}
    {"t": 3.00, "stop": "estop", "message": "…"}

- ``t`` is seconds since the loop started (its monotonic clock), ``goals`` the
  servo goal ticks actually written that tick, keyed ``"BUS:ID"``.
- ``present`` appears on ticks where the loop read feedback, so tracking error
  can be computed from the recording alone. It is read at the start of the
  tick, before that tick's goals are written: compare it with the tick before.
- Layered performances (several keyframe sets, each with its own input) keep
  ``cursor``/``buttons`` as layer 0's, so a single-layer reader still works,
  and add ``layer_cursors`` / ``layer_buttons``, one entry per header layer.
- ``keys_sha256`` is the SHA-256 of the keys file for one layer; for several,
  the SHA-256 of the layers' hashes joined by newlines (each layer has its own).
- ``sound`` (optional: ``perform --audio``) names the sound the ticks were timed on,
  ``{"file", "sha256", "length_s", "sample_rate_hz", "channels"}``: then ``t`` is the
  sound's position (0 at its first sample), not the loop's clock.

Every tick is flushed to the OS as it is written, so a crash of the process
loses at most the line being written; the reader tolerates such a truncated
last line with a `TruncatedRecordingWarning` and rejects any other malformed
line with a `PerformanceError` naming the file and line. The file is written in
place, not through a temp file and rename, precisely so that a crashed run
still leaves everything up to its last tick readable. A recording made offline
(`write_performance`, e.g. a voice's jaw) is written whole, through a temp file and rename. A write that fails (a
full disk) raises `RecordingWriteError`, an `OSError` naming the file and what
it holds: how many ticks, up to which time.

A recording read is held as arrays (`Columns`, one row per tick), so an hour's take
stays small; `Performance.ticks` makes each `Tick` when it is asked for.
"""

from __future__ import annotations

import array
import contextlib
import datetime
import errno
import hashlib
import json
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spatialkey.files import atomic_write_text, check_output, parse_json

FORMAT = "spatialkey.performance/1"
#: The latest time a recording may hold, in seconds (a day): a later one is an edit, and
#: played it would keep the figure going for as long.
MAX_T_S = 24 * 3600.0


class PerformanceError(ValueError):
    """A recording is malformed. The message names the file and line."""

    def __init__(self, message: str, *, path: str | os.PathLike, line: int | None = None):
        self.path = str(path)
        self.line = line
        where = f"{self.path}, line {line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class RecordingWriteError(OSError):
    """A recording could not be written (a full disk): names the file and what it holds.
    ``errno`` is the failed write's."""


class TruncatedRecordingWarning(UserWarning):
    """The last line of a recording was cut off (the recording run crashed)."""


def servo_key(bus: str, servo_id: int) -> str:
    """The ``"BUS:ID"`` key a servo's goal is stored under."""
    return f"{bus}:{int(servo_id)}"


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of the file's bytes, read in chunks (a sound file may be large)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def combined_sha256(hashes: Sequence[str]) -> str:
    """The header's ``keys_sha256``: the one hash, or a hash of all layers' hashes."""
    if len(hashes) == 1:
        return hashes[0]
    return hashlib.sha256("\n".join(hashes).encode()).hexdigest()


@dataclass(frozen=True)
class RecordedLayer:
    """How a recording describes one layer of its performance: the keyframe set (file
    and hash) and what drove its cursor."""

    name: str
    keys: str
    keys_sha256: str
    joints: tuple[str, ...]
    input: str


@dataclass(frozen=True)
class RecordedSound:
    """The sound a recording was timed on (``perform --audio``): its ticks' ``t`` is the
    sound's position, 0 at its first sample. ``file`` as the command was given it."""

    file: str
    sha256: str
    length_s: float
    sample_rate_hz: int
    channels: int = 0  # 0: not said

    def to_json(self) -> dict:
        return {"file": self.file, "sha256": self.sha256, "length_s": round(self.length_s, 9),
                "sample_rate_hz": self.sample_rate_hz, "channels": self.channels}


@dataclass(frozen=True)
class Header:
    profile: str
    rate_hz: float | None  # None: the loop ran as fast as the bus allowed
    servos: tuple[str, ...]
    layers: tuple[RecordedLayer, ...]
    profile_path: str = ""
    started_at: str = ""
    version: str = ""
    sound: RecordedSound | None = None  # the sound the ticks were timed on
    extra: Mapping = field(default_factory=dict)  # unknown header keys, kept

    @property
    def keys_sha256(self) -> str:
        return combined_sha256([layer.keys_sha256 for layer in self.layers])

    def to_json(self) -> dict:
        sound = {} if self.sound is None else {"sound": self.sound.to_json()}
        return {
            **self.extra,
            "format": FORMAT,
            "version": self.version,
            "profile": self.profile,
            "profile_path": self.profile_path,
            "keys_sha256": self.keys_sha256,
            "rate_hz": self.rate_hz,
            "started_at": self.started_at,
            "servos": list(self.servos),
            "layers": [
                {"name": la.name, "keys": la.keys, "keys_sha256": la.keys_sha256,
                 "joints": list(la.joints), "input": la.input}
                for la in self.layers
            ],
            **sound,
        }


@dataclass(frozen=True, slots=True)
class Tick:
    """One tick of a recording, as `Performance.ticks` hands it out (made on access)."""

    t: float
    cursors: np.ndarray  # (L, 3), one row per layer
    buttons: tuple[int, ...]  # one per layer
    goals: Mapping[str, int]
    present: Mapping[str, int] | None = None

    @property
    def cursor(self) -> np.ndarray:
        return self.cursors[0]


@dataclass(frozen=True, slots=True, eq=False)
class Columns:
    """A recording's ticks as arrays, one row per tick (read-only): what a long recording
    is held as. Servo columns are in the header's order. Feedback is held only for the
    ticks that have a ``present``: ``present_rows`` (increasing tick indices), and for
    each, ``present_read[k, s]`` says it read servo s (``present_ticks`` is 0 where not). Keys a line holds beyond the header's servos (an edited file)
    are kept by row in ``extra_goals`` / ``extra_present``."""

    t_s: np.ndarray  # (N,)
    cursors: np.ndarray  # (N, L, 3)
    buttons: np.ndarray  # (N, L) int64
    goals: np.ndarray  # (N, S) int64
    present_rows: np.ndarray  # (P,) int64, the ticks with a ``present``
    present_read: np.ndarray  # (P, S) bool
    present_ticks: np.ndarray  # (P, S) int64
    extra_goals: Mapping[int, Mapping[str, int]] = field(default_factory=dict)
    extra_present: Mapping[int, Mapping[str, int]] = field(default_factory=dict)


class Ticks(Sequence):
    """`Performance.ticks`: a sequence of `Tick` made one at a time from the columns, so a
    long recording is not held as an object per tick. Slices are views too."""

    __slots__ = ("_cols", "_rows", "_servos")

    def __init__(self, cols: Columns, servos: tuple[str, ...], rows: range | None = None):
        self._cols, self._servos = cols, servos
        self._rows = range(len(cols.t_s)) if rows is None else rows

    def __len__(self) -> int:
        return len(self._rows)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return Ticks(self._cols, self._servos, self._rows[index])
        return self._tick(self._rows[index])

    def __iter__(self):
        return map(self._tick, self._rows)

    def _tick(self, i: int) -> Tick:
        c, servos = self._cols, self._servos
        goals = dict(zip(servos, c.goals[i].tolist(), strict=True))
        if i in c.extra_goals:
            goals.update(c.extra_goals[i])
        present = None
        k = int(np.searchsorted(c.present_rows, i))
        if k < len(c.present_rows) and c.present_rows[k] == i:
            read, ticks = c.present_read[k].tolist(), c.present_ticks[k].tolist()
            present = {k: v for k, r, v in zip(servos, read, ticks, strict=True) if r}
            if i in c.extra_present:
                present.update(c.extra_present[i])
        return Tick(t=float(c.t_s[i]), cursors=c.cursors[i], buttons=tuple(c.buttons[i].tolist()),
                    goals=goals, present=present)


@dataclass(frozen=True, slots=True, eq=False)
class Performance:
    path: str
    header: Header
    columns: Columns
    stop: Mapping | None  # the stop line, or None if the run did not end in order
    truncated: bool

    @property
    def ticks(self) -> Ticks:
        """Every tick, as `Tick` objects made on access (`columns` holds the data)."""
        return Ticks(self.columns, self.header.servos)

    @property
    def times_s(self) -> np.ndarray:
        return self.columns.t_s

    def cursor_path(self, layer: int = 0) -> np.ndarray:
        """(N, 3) cursor of one layer over the whole recording."""
        return self.columns.cursors[:, layer, :].copy()

    def buttons_of(self, layer: int = 0) -> np.ndarray:
        """(N,) button words of one layer over the whole recording."""
        return self.columns.buttons[:, layer].copy()

    def goal_ticks(self, servos: Sequence[str] | None = None) -> np.ndarray:
        """(N, S) goal ticks, servo order as given (default: the header's)."""
        keys = self.header.servos if servos is None else servos
        index = {k: i for i, k in enumerate(self.header.servos)}
        if all(k in index for k in keys):
            return self.columns.goals[:, [index[k] for k in keys]].astype(float)
        return np.array([[tk.goals[k] for k in keys] for tk in self.ticks], dtype=float
                        ).reshape(len(self.ticks), len(keys))


def _jsonable_cursor(c) -> list[float]:
    return [round(float(v), 9) for v in c]


def _tick_line(t_s: float, cursors: Sequence, buttons: Sequence[int], goals: Mapping[str, int],
               present: Mapping[str, int] | None = None) -> dict:
    line: dict[str, object] = {"t": round(float(t_s), 6), "cursor": _jsonable_cursor(cursors[0]),
                               "buttons": int(buttons[0]),
                               "goals": {k: int(v) for k, v in goals.items()}}
    if len(cursors) > 1:
        line["layer_cursors"] = [_jsonable_cursor(c) for c in cursors]
        line["layer_buttons"] = [int(b) for b in buttons]
    if present is not None:
        line["present"] = {k: int(v) for k, v in present.items()}
    return line


def write_performance(path: str | os.PathLike, header: Header, t_s: Sequence[float],
                      cursors: np.ndarray, goals: np.ndarray, *, stop: str = "exit",
                      message: str = "", replace: bool = True) -> None:
    """A whole recording made offline (not by a run), written atomically: one tick a row of
    `t_s`, `cursors` (N, L, 3), `goals` (N, S) in the header's servo order, no buttons
    pressed, and the stop line (``replace=False``: never over an existing file)."""
    n_layers = len(header.layers)
    if n_layers < 1:
        raise PerformanceError("a recording needs at least one layer", path=path)
    cursors = np.asarray(cursors, dtype=float)
    goals = np.asarray(goals)
    if cursors.shape != (len(t_s), n_layers, 3) or goals.shape != (len(t_s), len(header.servos)):
        raise ValueError(f"{path}: expected cursors {(len(t_s), n_layers, 3)} and goals "
                         f"{(len(t_s), len(header.servos))}, got {cursors.shape} and "
                         f"{goals.shape}")
    idle = [0] * n_layers
    lines = [json.dumps(header.to_json(), separators=(",", ":"))]
    for t, c, g in zip(t_s, cursors, goals.tolist(), strict=True):
        tick = _tick_line(t, c, idle, dict(zip(header.servos, g, strict=True)))
        lines.append(json.dumps(tick, separators=(",", ":")))
    end = round(float(t_s[-1]), 6) if len(t_s) else 0.0
    lines.append(json.dumps({"t": end, "stop": stop, "message": message},
                            separators=(",", ":")))
    atomic_write_text(Path(path), "\n".join(lines) + "\n", replace=replace)


class PerformanceWriter:
    """Streams a recording: header at open, one flushed line per tick.

    ``write_tick`` is on the live loop's path, so it builds the line with
    one ``json.dumps`` and one buffered write + flush (no fsync: the aim is to
    survive a crash of this process, not a power cut, at 100 Hz and above).
    """

    def __init__(self, path: str | os.PathLike, header: Header, *, replace: bool = True):
        self.path = str(path)
        self.header = header
        self._n_layers = len(header.layers)
        #: Ticks written whole so far, and the last one's time: what a failed write leaves.
        self.ticks_written: int = 0
        self.last_t_s: float | None = None  # the time of the last tick written
        if self._n_layers < 1:
            raise PerformanceError("a recording needs at least one layer", path=path)
        try:
            # "x": never over a file that appeared after the command checked (check_output).
            self._file = open(path, "w" if replace else "x", encoding="utf-8")  # noqa: SIM115
        except FileExistsError:
            check_output(path, verb="record")  # raises, naming the file and what to do
            raise
        except OSError as exc:
            raise PerformanceError(f"cannot write the recording ({exc.strerror}); "
                                   f"check the folder exists and is writable", path=path) from exc
        try:
            self._write(header.to_json())
        except BaseException:
            with contextlib.suppress(OSError):
                self._file.close()
            raise

    def _write(self, obj: dict) -> None:
        try:
            self._file.write(json.dumps(obj, separators=(",", ":")) + "\n")
            self._file.flush()
        except OSError as exc:
            raise self._write_failed(exc) from exc

    def _write_failed(self, exc: OSError) -> RecordingWriteError:
        if self.last_t_s is None:
            held = "it holds no ticks"
        else:
            held = (f"it holds {self.ticks_written} tick(s), up to t = {self.last_t_s:.2f} s, "
                    "and reads as it is")
        full = exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
        fix = ("free space on its disk (or record to another one)" if full
               else "record to a file on a disk that works")
        error = RecordingWriteError(f"{self.path}: cannot write the recording "
                                    f"({exc.strerror or exc}): {held}; {fix} before the next run")
        error.errno = exc.errno
        return error

    def write_tick(self, t_s: float, cursors: Sequence, buttons: Sequence[int],
                   goals: Mapping[str, int], present: Mapping[str, int] | None = None) -> None:
        """One tick. ``cursors``/``buttons`` hold one entry per layer."""
        if len(cursors) != self._n_layers or len(buttons) != self._n_layers:
            raise ValueError(f"{self.path}: expected {self._n_layers} cursor(s) and button "
                             f"word(s), one per layer; got {len(cursors)} and {len(buttons)}")
        line = _tick_line(t_s, cursors, buttons, goals, present)
        self._write(line)
        self.ticks_written, self.last_t_s = self.ticks_written + 1, line["t"]

    def close(self, stop_reason: str | None = None, message: str = "", t_s: float = 0.0) -> None:
        """Write the stop line (if a reason is given) and close. Idempotent."""
        if self._file.closed:
            return
        try:
            if stop_reason is not None:
                self._write({"t": round(float(t_s), 6), "stop": stop_reason, "message": message})
        except BaseException:
            with contextlib.suppress(OSError):  # the lines already written stay readable
                self._file.close()
            raise
        try:
            self._file.close()
        except OSError as exc:  # the flush of what a failed write left buffered
            raise self._write_failed(exc) from exc

    def __enter__(self) -> PerformanceWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def new_header(*, profile: str, rate_hz: float | None, servos: Sequence[str],
               layers: Sequence[RecordedLayer], profile_path: str = "", version: str = "",
               sound: RecordedSound | None = None) -> Header:
    """A header stamped with the current UTC time."""
    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")
    return Header(profile=profile, rate_hz=rate_hz, servos=tuple(servos), layers=tuple(layers),
                  profile_path=profile_path, started_at=now.replace("+00:00", "Z"),
                  version=version, sound=sound)


def _require(obj: Mapping, key: str, kind, path, line: int, what: str):
    if key not in obj:
        raise PerformanceError(f"{what} has no {key!r}; is this a spatialkey recording?",
                               path=path, line=line)
    value = obj[key]
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise PerformanceError(f"{what} key {key!r} must be {_kind_name(kind)}, "
                               f"got {value!r:.60}", path=path, line=line)
    return value


def _kind_name(kind) -> str:
    names = {dict: "an object", list: "a list", str: "a string", int: "an integer",
             (int, float): "a number"}
    return names.get(kind, str(kind))


def _parse_header(obj, path) -> Header:
    if not isinstance(obj, dict):
        raise PerformanceError("the header must be a JSON object", path=path, line=1)
    fmt = obj.get("format")
    if fmt is None:
        raise PerformanceError(f"no header: the first line has no \"format\" (a recording starts "
                               f"with a {FORMAT!r} header line); is this a recording made by "
                               "spatialkey perform --record?", path=path, line=1)
    if fmt != FORMAT:
        raise PerformanceError(f"format is {fmt!r}, expected {FORMAT!r}; this reader "
                               f"cannot read it", path=path, line=1)
    profile = _require(obj, "profile", str, path, 1, "the header")
    servos = _require(obj, "servos", list, path, 1, "the header")
    raw_layers = _require(obj, "layers", list, path, 1, "the header")
    if not raw_layers:
        raise PerformanceError("the header's 'layers' is empty", path=path, line=1)
    layers = []
    for i, la in enumerate(raw_layers):
        what = f"the header's layers[{i}]"
        if not isinstance(la, dict):
            raise PerformanceError(f"{what} must be an object", path=path, line=1)
        layers.append(RecordedLayer(
            name=_require(la, "name", str, path, 1, what),
            keys=_require(la, "keys", str, path, 1, what),
            keys_sha256=_require(la, "keys_sha256", str, path, 1, what),
            joints=tuple(_require(la, "joints", list, path, 1, what)),
            input=str(la.get("input", "")),
        ))
    rate = obj.get("rate_hz")
    if rate is not None and (not isinstance(rate, int | float) or isinstance(rate, bool)
                             or not 0 < rate < math.inf):
        raise PerformanceError(f"the header key 'rate_hz' must be a positive number of Hz, or "
                               f"null (as fast as the bus allowed), got {rate!r:.60}; correct "
                               "it (was the recording edited?)", path=path, line=1)
    known = {"format", "version", "profile", "profile_path", "keys_sha256", "rate_hz",
             "started_at", "servos", "layers", "sound"}
    sound = None if obj.get("sound") is None else _parse_sound(obj["sound"], path)
    return Header(profile=profile, rate_hz=rate, servos=tuple(str(s) for s in servos),
                  layers=tuple(layers), profile_path=str(obj.get("profile_path", "")),
                  started_at=str(obj.get("started_at", "")), version=str(obj.get("version", "")),
                  sound=sound, extra={k: v for k, v in obj.items() if k not in known})


def _parse_sound(obj, path) -> RecordedSound:
    """The header's ``sound``: the file, its SHA-256, length and sample rate."""
    what = "the header's 'sound'"
    if not isinstance(obj, dict):
        raise PerformanceError(f"{what} must be an object (file, sha256, length_s, "
                               f"sample_rate_hz), got {obj!r:.60}", path=path, line=1)
    file = _require(obj, "file", str, path, 1, what)
    sha = _require(obj, "sha256", str, path, 1, what)
    if len(sha) != 64 or any(c not in "0123456789abcdef" for c in sha):
        raise PerformanceError(f"{what} key 'sha256' must be 64 lowercase hex digits, got "
                               f"{sha!r:.70}; correct it (was the recording edited?)",
                               path=path, line=1)
    length = _require(obj, "length_s", (int, float), path, 1, what)
    rate = _require(obj, "sample_rate_hz", int, path, 1, what)
    channels = obj.get("channels", 0)
    for key, value in (("length_s", length), ("sample_rate_hz", rate)):
        if not 0 < value < math.inf:
            raise PerformanceError(f"{what} key {key!r} must be positive, got {value!r}; "
                                   "correct it (was the recording edited?)", path=path, line=1)
    if not isinstance(channels, int) or isinstance(channels, bool) or channels < 0:
        raise PerformanceError(f"{what} key 'channels' must be an integer >= 0, got "
                               f"{channels!r:.60}", path=path, line=1)
    return RecordedSound(file, sha, float(length), rate, channels)


#: What a bad value in a tick line asks for: such a line is an edit, not the recorder's.
_MEND = "correct that line (was the recording edited?), or cut the file just before it"


def _cursor(value, path, line: int, what: str) -> list[float]:
    if (not isinstance(value, list) or len(value) != 3
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        raise PerformanceError(f"{what} must be a list of 3 numbers, got {value!r:.60}; {_MEND}",
                               path=path, line=line)
    if not all(math.isfinite(v) for v in value):
        raise PerformanceError(f"{what} must be finite numbers, got {value!r:.60}; {_MEND}",
                               path=path, line=line)
    return value


def _buttons(value, path, line: int, what: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise PerformanceError(f"{what} must be a button bitmask (an integer >= 0), got "
                               f"{value!r:.60}; {_MEND}", path=path, line=line)
    return value


def _ticks_map(value, path, line: int, what: str) -> dict[str, int]:
    if not isinstance(value, dict) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value.values()):
        raise PerformanceError(f"{what} must map 'BUS:ID' to integer ticks; {_MEND}", path=path,
                               line=line)
    return value


def _time(value, previous: float | None, path, line: int, what: str) -> float:
    """A tick's (or the stop line's) ``t``: seconds since the start, finite, from 0 to
    `MAX_T_S`, never before the tick before it."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise PerformanceError(f"{what} must be a number of seconds, got {value!r:.60}; {_MEND}",
                               path=path, line=line)
    if not 0.0 <= value <= MAX_T_S:  # also False for NaN
        raise PerformanceError(f"{what} is {value!r} s: a recording's times are seconds since "
                               f"its start, from 0 to {MAX_T_S:g} (a day); {_MEND}",
                               path=path, line=line)
    if previous is not None and value < previous:
        raise PerformanceError(f"{what} goes backwards ({value} s after {previous} s); {_MEND}",
                               path=path, line=line)
    return float(value)


class _ColumnsBuilder:
    """Checks tick lines one by one and packs them into `Columns` as it goes (flat C
    arrays: 8 bytes a number, no object per tick, line or servo key)."""

    def __init__(self, header: Header, path):
        self.header, self.path = header, path
        self.servos = header.servos
        self.index = {k: i for i, k in enumerate(self.servos)}
        self.n_layers = len(header.layers)
        self.t, self.cursors = array.array("d"), array.array("d")
        self.buttons, self.goals, self.present = (array.array("q"), array.array("q"),
                                                  array.array("q"))
        self.present_rows, self.present_read = array.array("q"), bytearray()
        self.extra_goals: dict[int, dict[str, int]] = {}
        self.extra_present: dict[int, dict[str, int]] = {}
        self.count = 0
        self.last_t: float | None = None

    def add(self, obj, line: int) -> None:
        path = self.path
        if not isinstance(obj, dict):
            raise PerformanceError("a tick line must be a JSON object", path=path, line=line)
        t = _time(_require(obj, "t", (int, float), path, line, "the tick"), self.last_t, path,
                  line, "the tick's 't'")
        cursor = _cursor(_require(obj, "cursor", list, path, line, "the tick"), path, line,
                         "the tick's 'cursor'")
        buttons = _buttons(_require(obj, "buttons", int, path, line, "the tick"), path, line,
                           "the tick's 'buttons'")
        goals = _ticks_map(_require(obj, "goals", dict, path, line, "the tick"), path, line,
                           "the tick's 'goals'")
        missing = [k for k in self.servos if k not in goals]
        if missing:
            raise PerformanceError(f"the tick's 'goals' has no {missing[0]!r}, one of the "
                                   f"header's servos (every tick holds every servo's goal); "
                                   f"{_MEND}", path=path, line=line)
        n = self.n_layers
        if n > 1:
            raw = _require(obj, "layer_cursors", list, path, line, "the layered tick")
            raw_b = _require(obj, "layer_buttons", list, path, line, "the layered tick")
            if len(raw) != n or len(raw_b) != n:
                raise PerformanceError(f"'layer_cursors'/'layer_buttons' need {n} entries, one "
                                       f"per header layer; {_MEND}", path=path, line=line)
            cursors = [_cursor(c, path, line, f"the tick's 'layer_cursors[{i}]'")
                       for i, c in enumerate(raw)]
            layer_buttons = [_buttons(b, path, line, f"the tick's 'layer_buttons[{i}]'")
                             for i, b in enumerate(raw_b)]
        else:
            cursors, layer_buttons = [cursor], [buttons]
        present = obj.get("present")
        if present is not None:
            present = _ticks_map(present, path, line, "the tick's 'present'")
        try:
            goal_row = array.array("q", [goals[k] for k in self.servos])
            if present is not None:
                present_row = array.array("q", [present.get(k, 0) for k in self.servos])
        except OverflowError:
            raise PerformanceError(f"the tick's goal or present ticks are out of range (over "
                                   f"64 bits); {_MEND}", path=path, line=line) from None
        i = self.count
        if len(goals) > len(self.servos):
            self.extra_goals[i] = {k: v for k, v in goals.items() if k not in self.index}
        self.t.append(t)
        for c in cursors:
            self.cursors.extend(c)
        self.buttons.extend(layer_buttons)
        self.goals.extend(goal_row)
        if present is not None:
            self.present_rows.append(i)
            self.present_read.extend(bytes(k in present for k in self.servos))
            self.present.extend(present_row)
            extra = {k: v for k, v in present.items() if k not in self.index}
            if extra:
                self.extra_present[i] = extra
        self.count, self.last_t = i + 1, t

    def columns(self) -> Columns:
        n, s, layers, p = self.count, len(self.servos), self.n_layers, len(self.present_rows)

        def packed(buffer, dtype, shape):
            a = np.frombuffer(buffer, dtype=dtype) if len(buffer) else np.zeros(0, dtype)
            a = a.reshape(shape)
            a.flags.writeable = False
            return a

        return Columns(t_s=packed(self.t, np.float64, (n,)),
                       cursors=packed(self.cursors, np.float64, (n, layers, 3)),
                       buttons=packed(self.buttons, np.int64, (n, layers)),
                       goals=packed(self.goals, np.int64, (n, s)),
                       present_rows=packed(self.present_rows, np.int64, (p,)),
                       present_read=packed(self.present_read, np.bool_, (p, s)),
                       present_ticks=packed(self.present, np.int64, (p, s)),
                       extra_goals=self.extra_goals, extra_present=self.extra_present)


def _parse_stop(obj: dict, path, line: int) -> dict:
    _require(obj, "stop", str, path, line, "the stop line")
    if "t" in obj:
        _time(obj["t"], None, path, line, "the stop line's 't'")
    return obj


def read_performance(path: str | os.PathLike) -> Performance:
    """Read a recording; tolerate (and warn about) a crash-truncated last line.

    Read line by line into `Columns`: memory is a few hundred bytes a tick, not the
    file's text and an object per tick."""
    try:
        file = open(path, encoding="utf-8")  # noqa: SIM115
    except FileNotFoundError:
        raise PerformanceError("no such recording; check the path", path=path) from None
    builder: _ColumnsBuilder | None = None
    stop = None
    truncated = False
    with file:
        try:
            for number, text in enumerate(file, start=1):
                # A complete line ends in "\n"; one that does not is the last, and one the
                # writer did not finish if it does not parse.
                unfinished = not text.endswith("\n")
                raw = text if unfinished else text[:-1]
                if not raw.strip():
                    raise PerformanceError("empty line", path=path, line=number)
                try:
                    obj = parse_json(raw)
                except json.JSONDecodeError as exc:
                    if unfinished and number > 1:
                        count = builder.count if builder is not None else 0
                        warnings.warn(f"{path}, line {number}: the last line is cut off (the "
                                      f"recording run crashed?); reading the {count} "
                                      f"complete tick(s) before it", TruncatedRecordingWarning,
                                      stacklevel=2)
                        truncated = True
                        break
                    raise PerformanceError(f"not valid JSON ({exc.msg} at column {exc.colno})",
                                           path=path, line=number) from None
                if builder is None:
                    builder = _ColumnsBuilder(_parse_header(obj, path), path)
                elif stop is not None:
                    raise PerformanceError("a line after the stop line", path=path, line=number)
                elif isinstance(obj, dict) and "stop" in obj:
                    stop = _parse_stop(obj, path, number)
                else:
                    builder.add(obj, number)
        except UnicodeDecodeError as exc:
            raise PerformanceError(f"not UTF-8 text ({exc.reason}); is this a recording?",
                                   path=path) from None
    if builder is None:
        raise PerformanceError("the recording is empty", path=path)
    return Performance(path=str(path), header=builder.header, columns=builder.columns(), stop=stop,
                       truncated=truncated)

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

Every tick is flushed to the OS as it is written, so a crash of the process
loses at most the line being written; the reader tolerates such a truncated
last line with a `TruncatedRecordingWarning` and rejects any other malformed
line with a `PerformanceError` naming the file and line. The file is written in
place, not through a temp file and rename, precisely so that a crashed run
still leaves everything up to its last tick readable. A write that fails (a
full disk) raises `RecordingWriteError`, an `OSError` naming the file and what
it holds: how many ticks, up to which time.
"""

from __future__ import annotations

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

from spatialkey.files import check_output, parse_json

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
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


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
class Header:
    profile: str
    rate_hz: float | None  # None: the loop ran as fast as the bus allowed
    servos: tuple[str, ...]
    layers: tuple[RecordedLayer, ...]
    profile_path: str = ""
    started_at: str = ""
    version: str = ""
    extra: Mapping = field(default_factory=dict)  # unknown header keys, kept

    @property
    def keys_sha256(self) -> str:
        return combined_sha256([layer.keys_sha256 for layer in self.layers])

    def to_json(self) -> dict:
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
        }


@dataclass(frozen=True)
class Tick:
    t: float
    cursors: np.ndarray  # (L, 3), one row per layer
    buttons: tuple[int, ...]  # one per layer
    goals: Mapping[str, int]
    present: Mapping[str, int] | None = None

    @property
    def cursor(self) -> np.ndarray:
        return self.cursors[0]


@dataclass(frozen=True)
class Performance:
    path: str
    header: Header
    ticks: tuple[Tick, ...]
    stop: Mapping | None  # the stop line, or None if the run did not end in order
    truncated: bool

    @property
    def times_s(self) -> np.ndarray:
        return np.array([tk.t for tk in self.ticks], dtype=float)

    def cursor_path(self, layer: int = 0) -> np.ndarray:
        """(N, 3) cursor of one layer over the whole recording."""
        if not self.ticks:
            return np.zeros((0, 3))
        return np.array([tk.cursors[layer] for tk in self.ticks], dtype=float)

    def goal_ticks(self, servos: Sequence[str] | None = None) -> np.ndarray:
        """(N, S) goal ticks, servo order as given (default: the header's)."""
        keys = self.header.servos if servos is None else servos
        return np.array([[tk.goals[k] for k in keys] for tk in self.ticks], dtype=float
                        ).reshape(len(self.ticks), len(keys))


def _jsonable_cursor(c) -> list[float]:
    return [round(float(v), 9) for v in c]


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
        t = round(float(t_s), 6)
        line: dict[str, object] = {"t": t, "cursor": _jsonable_cursor(cursors[0]),
                "buttons": int(buttons[0]),
                "goals": {k: int(v) for k, v in goals.items()}}
        if self._n_layers > 1:
            line["layer_cursors"] = [_jsonable_cursor(c) for c in cursors]
            line["layer_buttons"] = [int(b) for b in buttons]
        if present is not None:
            line["present"] = {k: int(v) for k, v in present.items()}
        self._write(line)
        self.ticks_written, self.last_t_s = self.ticks_written + 1, t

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
               layers: Sequence[RecordedLayer], profile_path: str = "", version: str = "") -> Header:
    """A header stamped with the current UTC time."""
    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")
    return Header(profile=profile, rate_hz=rate_hz, servos=tuple(servos), layers=tuple(layers),
                  profile_path=profile_path, started_at=now.replace("+00:00", "Z"),
                  version=version)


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
             "started_at", "servos", "layers"}
    return Header(profile=profile, rate_hz=rate, servos=tuple(str(s) for s in servos),
                  layers=tuple(layers), profile_path=str(obj.get("profile_path", "")),
                  started_at=str(obj.get("started_at", "")), version=str(obj.get("version", "")),
                  extra={k: v for k, v in obj.items() if k not in known})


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


def _parse_tick(obj, header: Header, path, line: int, previous_t: float | None) -> Tick:
    if not isinstance(obj, dict):
        raise PerformanceError("a tick line must be a JSON object", path=path, line=line)
    t = _time(_require(obj, "t", (int, float), path, line, "the tick"), previous_t, path, line,
              "the tick's 't'")
    cursor = _cursor(_require(obj, "cursor", list, path, line, "the tick"), path, line,
                     "the tick's 'cursor'")
    buttons = _buttons(_require(obj, "buttons", int, path, line, "the tick"), path, line,
                       "the tick's 'buttons'")
    goals = _ticks_map(_require(obj, "goals", dict, path, line, "the tick"), path, line,
                       "the tick's 'goals'")
    missing = [k for k in header.servos if k not in goals]
    if missing:
        raise PerformanceError(f"the tick's 'goals' has no {missing[0]!r}, one of the header's "
                               f"servos (every tick holds every servo's goal); {_MEND}",
                               path=path, line=line)
    n = len(header.layers)
    if n > 1:
        raw = _require(obj, "layer_cursors", list, path, line, "the layered tick")
        raw_b = _require(obj, "layer_buttons", list, path, line, "the layered tick")
        if len(raw) != n or len(raw_b) != n:
            raise PerformanceError(f"'layer_cursors'/'layer_buttons' need {n} entries, one "
                                   f"per header layer; {_MEND}", path=path, line=line)
        cursors = [_cursor(c, path, line, f"the tick's 'layer_cursors[{i}]'")
                   for i, c in enumerate(raw)]
        layer_buttons = tuple(_buttons(b, path, line, f"the tick's 'layer_buttons[{i}]'")
                              for i, b in enumerate(raw_b))
    else:
        cursors, layer_buttons = [cursor], (buttons,)
    present = obj.get("present")
    if present is not None:
        present = _ticks_map(present, path, line, "the tick's 'present'")
    return Tick(t=t, cursors=np.array(cursors, dtype=float), buttons=layer_buttons,
                goals=goals, present=present)


def _parse_stop(obj: dict, path, line: int) -> dict:
    _require(obj, "stop", str, path, line, "the stop line")
    if "t" in obj:
        _time(obj["t"], None, path, line, "the stop line's 't'")
    return obj


def read_performance(path: str | os.PathLike) -> Performance:
    """Read a recording; tolerate (and warn about) a crash-truncated last line."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PerformanceError("no such recording; check the path", path=path) from None
    except UnicodeDecodeError as exc:
        raise PerformanceError(f"not UTF-8 text ({exc.reason}); is this a recording?",
                               path=path) from None
    lines = text.split("\n")
    # A complete file ends in "\n", leaving one empty string; anything else last
    # is a line the writer did not finish.
    unfinished = lines.pop()
    if not lines:
        if not unfinished:
            raise PerformanceError("the recording is empty", path=path)
        lines, unfinished = [unfinished], ""
    header = None
    ticks: list[Tick] = []
    stop = None
    truncated = False
    for number, raw in enumerate([*lines, unfinished] if unfinished else lines, start=1):
        last = number == len(lines) + (1 if unfinished else 0)
        if not raw.strip():
            raise PerformanceError("empty line", path=path, line=number)
        try:
            obj = parse_json(raw)
        except json.JSONDecodeError as exc:
            if last and unfinished and number > 1:
                warnings.warn(f"{path}, line {number}: the last line is cut off (the "
                              f"recording run crashed?); reading the {len(ticks)} complete "
                              f"tick(s) before it", TruncatedRecordingWarning, stacklevel=2)
                truncated = True
                break
            raise PerformanceError(f"not valid JSON ({exc.msg} at column {exc.colno})",
                                   path=path, line=number) from None
        if header is None:
            header = _parse_header(obj, path)
        elif stop is not None:
            raise PerformanceError("a line after the stop line", path=path, line=number)
        elif isinstance(obj, dict) and "stop" in obj:
            stop = _parse_stop(obj, path, number)
        else:
            ticks.append(_parse_tick(obj, header, path, number,
                                     ticks[-1].t if ticks else None))
    assert header is not None
    return Performance(path=str(path), header=header, ticks=tuple(ticks), stop=stop,
                       truncated=truncated)

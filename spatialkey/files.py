"""Keyframe files: the ``spatialkey.keyframes/1`` JSON format, and the seed's text format.

Reading validates every field and raises `KeyframeError` naming the file and
the JSON key path (``keyframes[2].rotations.neck.quat_xyzw``). A keyframe's optional
``angles_deg`` ({joint: [servo angles]}) is the hint of the angles it was taught at
(`spatialkey.Keyframe`). Unknown keys at
the top level and in each keyframe are kept (`extra`) and written back;
rotation entries hold exactly one of ``quat_xyzw`` (scalar last; unit length to
within `QUAT_NORM_TOL`, then normalised) or ``matrix`` (rows; must be a rotation to
within `spatialkey.keyframes.ROTATION_TOL`). ``root`` may be left out (zero). A file
that cannot be opened or decoded, or whose JSON is cut off, is a `KeyframeError`
too, naming the file and what to do. A UTF-8 byte order mark is allowed. Every JSON
file the project reads goes through `parse_json`, which refuses nesting deeper than
`MAX_JSON_DEPTH` as a `json.JSONDecodeError` at its line and column (so no reader or
writer of what it returns can run out of stack).

Writing gives back what was read: a key's values no edit changed are written as its
file had them (`keyframes_document`), so a capture then an undo leaves the file as it
was. Writing is atomic: a temporary file in the same folder, flushed and fsynced,
then `os.replace`d over the target, so a crash or a full disk leaves the old
file whole; the file keeps its mode. `check_output` is the one rule for every
command's output (recordings, takes, key files, exports, profiles): never over
one of the run's inputs, and over another existing file only with ``--force``.
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import secrets
import stat
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from spatialkey.errors import KeyframeError
from spatialkey.keyframes import (
    Keyframe,
    KeyframeSet,
    as_rotation,
    describe_same_place,
    same_place,
)
from spatialkey.rotations import matrix_to_quat_xyzw, quat_xyzw_to_matrix

FORMAT = "spatialkey.keyframes/1"
ROTATION_FORMATS = ("quat_xyzw", "matrix")
_KNOWN_TOP = ("format", "joints", "keyframes")
_KNOWN_KEY = ("name", "cursor", "root", "rotations", "angles_deg")
#: Arrays and objects inside each other: a keyframe file needs 7 levels, a recording 3.
MAX_JSON_DEPTH = 64
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_JSON_BRACKET = re.compile(r"[\[\]{}]")
#: A quaternion's length may be off 1 by this much: text exports round to ~7 digits (the
#: seed's Unity values are unit to 2e-7), while a length of 0.9 or 2 is a wrong number.
QUAT_NORM_TOL = 1e-3


def unit_quaternion(q: np.ndarray) -> str | None:
    """Why `q` is no rotation (zero, or not unit length to `QUAT_NORM_TOL`), or None."""
    norm = float(np.linalg.norm(q))
    if norm < 1e-12:
        return "is a zero quaternion, which is no rotation; the identity is [0, 0, 0, 1]"
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        return (f"is not a unit quaternion (length {norm:.6g}, off 1 by more than "
                f"{QUAT_NORM_TOL:g}); check the numbers, or divide them by {norm:.6g}")
    return None


class _Reader:
    """Field checks for one file; every error names it and the key path."""

    def __init__(self, path: str):
        self.path = path

    def fail(self, key: str | None, message: str) -> KeyframeError:
        return KeyframeError(message, path=self.path, key=key)

    def numbers(self, value, shape: tuple[int, ...], key: str) -> np.ndarray:
        what = {(3,): "3 numbers [x, y, z]", (4,): "4 numbers [x, y, z, w]",
                (3, 3): "3 rows of 3 numbers"}[shape]
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != shape or _has_non_number(value):
            raise self.fail(key, f"must be {what}, got {json.dumps(value)}")
        if not np.all(np.isfinite(a)):
            raise self.fail(key, f"must be finite numbers, got {json.dumps(value)}")
        return a

    def rotation(self, entry, key: str) -> np.ndarray:
        if not isinstance(entry, dict) or len(set(entry) & set(ROTATION_FORMATS)) != 1:
            raise self.fail(key, 'must be an object with exactly one of "quat_xyzw": [x, y, z, w] '
                                 'or "matrix": [[...], [...], [...]]')
        unknown = sorted(set(entry) - set(ROTATION_FORMATS))
        if unknown:
            raise self.fail(f"{key}.{unknown[0]}", "is not a rotation field; use quat_xyzw or "
                                                   "matrix")
        if "quat_xyzw" in entry:
            q = self.numbers(entry["quat_xyzw"], (4,), f"{key}.quat_xyzw")
            problem = unit_quaternion(q)
            if problem:
                raise self.fail(f"{key}.quat_xyzw", problem)
            return quat_xyzw_to_matrix(q)
        m = self.numbers(entry["matrix"], (3, 3), f"{key}.matrix")
        try:
            return as_rotation(m, "the matrix")
        except KeyframeError as exc:
            raise self.fail(f"{key}.matrix", str(exc)) from None

    def keyframe(self, item, i: int, joints: tuple[str, ...]) -> Keyframe:
        key = f"keyframes[{i}]"
        if not isinstance(item, dict):
            raise self.fail(key, "must be an object with name, cursor, root and rotations")
        name = item.get("name")
        if not isinstance(name, str) or not name:
            raise self.fail(f"{key}.name", f"must be a non-empty string, got {json.dumps(name)}")
        for field in ("cursor", "rotations"):
            if field not in item:
                raise self.fail(f"{key}.{field}", f"is missing from keyframe {name!r}")
        cursor = self.numbers(item["cursor"], (3,), f"{key}.cursor")
        root = self.numbers(item.get("root", [0.0, 0.0, 0.0]), (3,), f"{key}.root")
        rotations = item["rotations"]
        if not isinstance(rotations, dict):
            raise self.fail(f"{key}.rotations", "must be an object {joint: rotation}")
        unknown = [j for j in rotations if j not in joints]
        if unknown:
            raise self.fail(f"{key}.rotations.{unknown[0]}",
                            f"unknown joint {unknown[0]!r}; the file's joints are "
                            f"{', '.join(joints)} (add it to \"joints\" or remove it)")
        missing = [j for j in joints if j not in rotations]
        if missing:
            raise self.fail(f"{key}.rotations", f"keyframe {name!r} has no rotation for joint(s) "
                                                f"{', '.join(missing)}; every key needs every joint")
        matrices = [self.rotation(rotations[j], f"{key}.rotations.{j}") for j in joints]
        extra = {k: v for k, v in item.items() if k not in _KNOWN_KEY}
        hints = self.angle_hints(item.get("angles_deg", {}), f"{key}.angles_deg", joints)
        return Keyframe(name, cursor, root, np.array(matrices).reshape(-1, 3, 3), extra, hints,
                        as_read=item)

    def angle_hints(self, hints, key: str, joints: tuple[str, ...]) -> dict:
        if not isinstance(hints, dict):
            raise self.fail(key, "must be an object {joint: [servo angles in degrees]}")
        for j, angles in hints.items():
            if j not in joints:
                raise self.fail(f"{key}.{j}", f"unknown joint {j!r}; the file's joints are "
                                              f"{', '.join(joints)}")
            if (not isinstance(angles, list) or not 1 <= len(angles) <= 3
                    or _has_non_number(angles)):
                raise self.fail(f"{key}.{j}", f"must be 1 to 3 numbers, one per servo of the "
                                              f"joint's chain, got {json.dumps(angles)}")
            if not all(math.isfinite(a) for a in angles):
                raise self.fail(f"{key}.{j}", f"must be finite numbers, got {json.dumps(angles)}")
        return hints

    def document(self, doc) -> KeyframeSet:
        if not isinstance(doc, dict):
            raise self.fail(None, "must hold a JSON object with format, joints and keyframes")
        if doc.get("format") != FORMAT:
            raise self.fail("format", f"must be {FORMAT!r}, got {json.dumps(doc.get('format'))}; "
                                      f"is this a spatialkey keyframe file?")
        joints = doc.get("joints")
        if not isinstance(joints, list) or not all(isinstance(j, str) and j for j in joints):
            raise self.fail("joints", f"must be a list of joint names, got {json.dumps(joints)}")
        for i, j in enumerate(joints):
            if j in joints[:i]:
                raise self.fail(f"joints[{i}]", f"joint {j!r} is listed twice")
        items = doc.get("keyframes")
        if not isinstance(items, list):
            raise self.fail("keyframes", "must be a list of keyframe objects")
        keys = [self.keyframe(item, i, tuple(joints)) for i, item in enumerate(items)]
        for i, k in enumerate(keys):
            first = next(j for j, other in enumerate(keys) if other.name == k.name)
            if first != i:
                raise self.fail(f"keyframes[{i}].name", f"{k.name!r} is also the name of "
                                                        f"keyframes[{first}]; names must be unique")
        pair = same_place([k.cursor for k in keys])
        if pair is not None:
            a, b, size = pair
            raise self.fail(f"keyframes[{b}].cursor",
                            f"keyframes {keys[a].name!r} and {keys[b].name!r} are at "
                            f"{describe_same_place(keys[a].cursor, keys[b].cursor, size)}; "
                            f"move or remove one of them")
        extra = {k: v for k, v in doc.items() if k not in _KNOWN_TOP}
        return KeyframeSet(tuple(joints), tuple(keys), extra)


def _has_non_number(value) -> bool:
    """True if a JSON value holds anything but numbers (bools and strings parse as floats)."""
    if isinstance(value, list):
        return any(_has_non_number(v) for v in value)
    return isinstance(value, bool) or not isinstance(value, int | float)


def parse_json(text: str, max_depth: int = MAX_JSON_DEPTH):
    """`json.loads`, refusing arrays and objects nested over `max_depth` deep with a
    `json.JSONDecodeError` at the bracket that goes too deep (json.loads would raise
    RecursionError, and what it returns a few levels short of that still overflows the
    stack of whoever walks it). A text with fewer brackets than that is not scanned."""
    if text.count("[") + text.count("{") > max_depth:
        depth = 0
        # Brackets inside strings do not nest: blank the strings out (same length, so
        # positions stay), then count.
        bare = _JSON_STRING.sub(lambda m: " " * len(m[0]), text)
        for m in _JSON_BRACKET.finditer(bare):
            depth += 1 if m[0] in "[{" else -1
            if depth > max_depth:
                raise json.JSONDecodeError(
                    f"arrays or objects nested more than {max_depth} deep", text, m.start())
    try:
        return json.loads(text)
    except RecursionError:  # a caller already deep in its stack; not with the default depth
        raise json.JSONDecodeError("arrays or objects nested too deep", text, 0) from None


def read_keyframes(path: str | Path) -> KeyframeSet:
    """Load a keyframe file (see the module docstring for what is checked)."""
    path = str(path)
    reader = _Reader(path)
    try:
        # utf-8-sig: some Windows editors start a UTF-8 file with a byte order mark.
        with open(path, encoding="utf-8-sig") as f:
            text = f.read()
    except FileNotFoundError:
        raise reader.fail(None, "no such keyframe file; check the path") from None
    except IsADirectoryError:
        raise reader.fail(None, "is a folder, not a keyframe file; give the path of the "
                                ".json file in it") from None
    except UnicodeDecodeError as exc:
        raise reader.fail(None, f"is not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at "
                                f"offset {exc.start}); save the file as UTF-8") from None
    except OSError as exc:
        raise reader.fail(None, f"cannot be read ({exc.strerror or exc}); give the path of a "
                                f"keyframe file you may read") from None
    if not text.strip():
        raise reader.fail(None, "is empty; a keyframe file holds a JSON object with format, "
                                "joints and keyframes")
    try:
        doc = parse_json(text)
    except json.JSONDecodeError as exc:
        # The text ends inside a string or before the JSON does: an interrupted copy or a
        # write by a tool that is not atomic.
        cut = exc.msg.startswith("Unterminated string") or exc.pos >= len(text.rstrip())
        hint = ("the file is cut off: restore it from a backup (or its last good save) or "
                "complete it" if cut else "fix the JSON there")
        raise reader.fail(None, f"is not valid JSON (line {exc.lineno}, column {exc.colno}: "
                                f"{exc.msg}); {hint}") from None
    return reader.document(doc)


def keyframes_document(ks: KeyframeSet, rotation_format: str | None = None) -> dict:
    """The JSON object for a set: known fields first, then the kept unknown ones.

    What a key still has as its file had it (`Keyframe.as_read`) is written back as read,
    digit for digit: a key no edit touched comes back as it was, and a moved or renamed
    one keeps its rotations (read again, a quaternion gives its matrix only to float
    noise, and written from that matrix its last digits would change every save). A
    rotation counts as unchanged within `AS_READ_TOL`. `rotation_format` None writes each
    rotation read in the format it was read in and a new one as ``quat_xyzw``;
    ``"quat_xyzw"`` or ``"matrix"`` writes every rotation in that format."""
    if rotation_format is not None and rotation_format not in ROTATION_FORMATS:
        raise ValueError(f"unknown rotation format {rotation_format!r}; choose from "
                         f"{', '.join(ROTATION_FORMATS)}")
    keys = [_key_document(k, ks.joints, rotation_format) for k in ks.keys]
    return {"format": FORMAT, "joints": list(ks.joints), "keyframes": keys,
            **{n: v for n, v in ks.extra.items() if n not in _KNOWN_TOP}}


#: A rotation within this of the one its file entry reads as is that entry, written back.
AS_READ_TOL = 1e-12


def _key_document(k: Keyframe, joints: tuple[str, ...], rotation_format: str | None) -> dict:
    read = k.as_read if isinstance(k.as_read, dict) else {}

    def kept(field: str, value, default=None) -> bool:
        """Whether the file's `field` still reads as `value` (a missing one as `default`)."""
        if field not in read and default is None:
            return False
        raw = read.get(field, default)
        try:
            return bool(np.array_equal(np.asarray(raw, dtype=float), value))
        except (TypeError, ValueError):
            return False

    def rotation(j: str, m: np.ndarray) -> dict:
        entry = read.get("rotations", {}).get(j) if isinstance(read.get("rotations"),
                                                               dict) else None
        if isinstance(entry, dict) and (rotation_format is None or rotation_format in entry):
            try:
                was = _Reader("").rotation(entry, j)
            except KeyframeError:
                was = None
            if was is not None and np.max(np.abs(was - m)) <= AS_READ_TOL:
                return entry
        if rotation_format == "matrix":
            return {"matrix": m.tolist()}
        return {"quat_xyzw": matrix_to_quat_xyzw(m).tolist()}

    zero_root = not np.any(k.root)
    hints = {j: list(a) for j, a in k.angles_deg.items()}
    read_hints = read.get("angles_deg", {})
    doc = {
        "name": k.name,
        "cursor": read["cursor"] if kept("cursor", k.cursor) else k.cursor.tolist(),
        **({} if "root" not in read and zero_root and read else
           {"root": read["root"] if kept("root", k.root) else k.root.tolist()}),
        "rotations": {j: rotation(j, r) for j, r in zip(joints, k.rotations, strict=True)},
        **({"angles_deg": read_hints if isinstance(read_hints, dict) and read_hints == hints
            else hints} if k.angles_deg else {}),
        **{n: v for n, v in k.extra.items() if n not in _KNOWN_KEY},
    }
    return dict(read) if doc == read else doc  # unchanged: in its file's order, too


def write_keyframes(path: str | Path, ks: KeyframeSet, rotation_format: str | None = None,
                    *, replace: bool = True) -> None:
    """Save a set atomically; the old file survives any failure (`atomic_write_text`)."""
    atomic_write_text(path, dumps(keyframes_document(ks, rotation_format)) + "\n",
                      replace=replace)


def dumps(value, indent: str = "") -> str:
    """JSON with objects indented and lists of numbers (vectors, matrix rows) on one line."""
    inner = indent + "  "
    if isinstance(value, dict) and value:
        items = [f"{inner}{json.dumps(str(k))}: {dumps(v, inner)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + f"\n{indent}}}"
    if isinstance(value, list | tuple) and value and not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        return "[\n" + ",\n".join(inner + dumps(v, inner) for v in value) + f"\n{indent}]"
    return json.dumps(value, allow_nan=False)


def check_output(path: str | os.PathLike, *, force: bool = False,
                 inputs: Iterable[str | os.PathLike] = (), verb: str = "write") -> None:
    """Refuse (`FileExistsError`, naming `path`) to write a recording, key file, export or
    profile over a file: never over one of this run's `inputs`, and over any other file
    only with `force` (a command's ``--force``); and refuse (`check_writable`) a path
    that cannot be written. Commands call it before any work, so a refusal costs
    nothing; `verb` says what the command does (``record``, ``export``)."""
    check_writable(path, verb)
    if not os.path.lexists(path):
        return
    for other in inputs:
        if os.path.exists(path) and os.path.exists(other) and os.path.samefile(path, other):
            raise FileExistsError(f"{path}: that is one of this run's inputs; {verb} to a new "
                                  "file")
    if not force:
        raise FileExistsError(f"{path} exists; {verb} to a new file, or give --force to "
                              "replace it")


def check_writable(path: str | os.PathLike, verb: str = "write") -> None:
    """Refuse (an `OSError` naming `path` and what to do) a file that could not be written:
    its folder missing or not writable, the path a folder, or an existing file read-only.
    Commands check every output this way before a simulator starts or a bus opens."""
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise FileNotFoundError(f"cannot {verb} {path}: the folder {folder} does not exist; "
                                "create it or choose another")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"cannot {verb} {path}: the folder {folder} is not writable; "
                              "choose a folder you may write to")
    if path.is_dir():
        raise IsADirectoryError(f"cannot {verb} {path}: that is a folder; give a file's path")
    if path.exists() and not os.access(path, os.W_OK):
        raise PermissionError(f"cannot {verb} {path}: the file is read-only; make it writable "
                              "or choose another")


def atomic_write_text(path: str | Path, text: str, *, replace: bool = True) -> None:
    """Replace `path` with `text` all at once: temp file in the same folder, fsync, rename.

    The file keeps the mode it had; a new one gets the mode a plain ``open()`` gives
    (0666 less the umask). With ``replace=False`` an existing `path` is left as it is
    (`FileExistsError`, as `check_output` words it), however late it appeared."""
    atomic_write_bytes(path, text.encode("utf-8"), replace=replace)


def atomic_write_bytes(path: str | Path, data: bytes, *, replace: bool = True) -> None:
    """`atomic_write_text` for bytes."""
    path = Path(path)
    folder = path.parent
    # Checked first, so the error names the target, not the temp file.
    if not folder.is_dir():
        raise FileNotFoundError(f"cannot write {path}: the folder {folder} does not exist; "
                                f"create it or choose another")
    try:
        mode = stat.S_IMODE(os.stat(path).st_mode)
    except OSError:
        mode = None  # a new file: the umask decides, as for open()
    try:
        fd, tmp = _create_temp(folder, path.name)
    except OSError as exc:
        raise type(exc)(f"cannot write {path}: {exc.strerror or exc}; choose a folder you "
                        f"may write to") from None
    try:
        if mode is not None:
            os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if replace:
            os.replace(tmp, path)
        else:
            _link_new(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    # Make the rename itself durable; not every platform can open a folder.
    try:
        dir_fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def _create_temp(folder: Path, name: str) -> tuple[int, str]:
    """A new hidden file next to `name`, created with mode 0666 so the umask applies
    (`tempfile.mkstemp` makes every file 0600, whatever the umask)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = os.path.join(folder, f".{name}.{secrets.token_hex(4)}.tmp")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no free temporary file name", str(folder))


def _link_new(tmp: str, path: Path) -> None:
    """Put `tmp` at `path` unless something is there already, atomically (a hard link
    fails on an existing name); then drop the temp name. A filesystem without hard
    links gets a check and a rename: atomic, though a file made in between is lost."""
    try:
        os.link(tmp, path)
    except FileExistsError:
        check_output(path)  # raises, in check_output's words
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV):
            raise
        check_output(path)
        os.replace(tmp, path)
        return
    os.unlink(tmp)


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_SEED_QUAT = re.compile(rf"^\[\s*({_NUMBER})\s*,\s*({_NUMBER})\s*,\s*({_NUMBER})\s*,"
                        rf"\s*({_NUMBER})\s*\]$")
_SEED_CURSOR = re.compile(rf"^Cursor\s*\[\s*({_NUMBER})\s*,\s*({_NUMBER})\s*,\s*({_NUMBER})\s*\]$")


def import_seed(path: str | Path, joint: str) -> KeyframeSet:
    """Read the seed project's ``SpatialKeyFrame.txt``: one joint, keys named key1, key2, ...

    Each key is a quaternion line ``[x, y, z, w]`` followed by a ``Cursor[x, y, z]``
    line; blank lines are skipped. The quaternions are taken as they are (the seed
    came from Unity, whose frame is left-handed: convert the rig, not the file).
    """
    path = str(path)
    keys: list[Keyframe] = []
    pending: tuple[int, np.ndarray] | None = None
    with open(path, encoding="utf-8-sig") as f:
        lines = [(n, line.strip()) for n, line in enumerate(f, start=1) if line.strip()]
    for n, line in lines:
        quat, cursor = _SEED_QUAT.match(line), _SEED_CURSOR.match(line)
        if pending is None:
            if quat is None:
                raise KeyframeError(f"expected a quaternion line [x, y, z, w], got {line[:60]!r}",
                                    path=path, key=f"line {n}")
            q = np.array([float(v) for v in quat.groups()])
            problem = unit_quaternion(q) if math.isfinite(np.linalg.norm(q)) \
                else "is not finite numbers"
            if problem:
                raise KeyframeError(problem, path=path, key=f"line {n}")
            pending = (n, quat_xyzw_to_matrix(q))
        else:
            if cursor is None:
                raise KeyframeError(f"expected 'Cursor[x, y, z]' after the quaternion on line "
                                    f"{pending[0]}, got {line[:60]!r}", path=path, key=f"line {n}")
            name = f"key{len(keys) + 1}"
            keys.append(Keyframe(name, [float(v) for v in cursor.groups()], [0.0, 0.0, 0.0],
                                 pending[1][None], {"source_line": pending[0]}))
            pending = None
    if pending is not None:
        raise KeyframeError("the last quaternion has no 'Cursor[x, y, z]' line after it",
                            path=path, key=f"line {pending[0]}")
    pair = same_place([k.cursor for k in keys])
    if pair is not None:
        i, j, size = pair
        a, b = keys[i], keys[j]
        raise KeyframeError(f"the key on line {b.extra['source_line']} ({b.name}) and the "
                            f"one on line {a.extra['source_line']} ({a.name}) are at "
                            f"{describe_same_place(b.cursor, a.cursor, size)}; move or remove "
                            f"one of them", path=path, key=f"line {b.extra['source_line']}")
    try:
        return KeyframeSet((joint,), tuple(keys))
    except KeyframeError as exc:
        raise KeyframeError(str(exc), path=path) from None

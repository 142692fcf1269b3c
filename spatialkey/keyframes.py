"""Keyframe sets: key poses placed at cursor positions, and the pose between them.

Owns `Pose`, `Keyframe` and `KeyframeSet` (immutable; every edit returns a new
set) and the pose interpolation itself: each joint's 3×3 rotation (9 entries)
and the root translation are blended by one `LinearRBF` over the key cursors,
then each blended matrix is orthonormalised (`spatialkey.rotations`). Files
are read and written by `spatialkey.files`; the live loop's fast path is
`KeyframeSet.compile()` (`spatialkey.fast`), which `pose_at` and `poses_at`
take themselves once its kernel is loaded in the process (numpy before that:
importing numba alone costs about a second, too much for a one-off pose).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from spatialkey.errors import KeyframeError
from spatialkey.rbf import (
    DUPLICATE_RTOL,
    DuplicateCentersError,
    LinearRBF,
    check_distinct,
    closest_pair,
)
from spatialkey.rotations import nearest_rotation, orthonormalize, rotation_error

if TYPE_CHECKING:
    from spatialkey.fast import Evaluator

#: A stored key rotation may be off a rotation by this much (max |RᵀR − I|, |det − 1|);
#: it is then snapped to the nearest rotation so that keys are reproduced exactly.
ROTATION_TOL = 1e-5


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _vector3(value, what: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (3,):
        raise KeyframeError(f"{what} must be 3 numbers [x, y, z], got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise KeyframeError(f"{what} must be finite, got {a.tolist()}")
    return a


def as_rotation(m, what: str) -> np.ndarray:
    """m as an exact rotation (3, 3): checked against `ROTATION_TOL`, then snapped."""
    a = np.asarray(m, dtype=float)
    if a.shape != (3, 3):
        raise KeyframeError(f"{what} must be a 3×3 matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise KeyframeError(f"{what} must be finite")
    err = float(rotation_error(a))
    if not err <= ROTATION_TOL:
        raise KeyframeError(f"{what} is not a rotation (off by {err:.3g}: it must be "
                            f"orthonormal with det +1); fix the matrix or give a quaternion")
    return nearest_rotation(a)


@dataclass(frozen=True, eq=False)
class Pose:
    """A figure pose: one rotation per joint (J, 3, 3) and the root translation (3,)."""

    joints: tuple[str, ...]
    rotations: np.ndarray
    root: np.ndarray

    def __post_init__(self):
        # Each pose owns read-only copies: a caller editing one cannot change another
        # (poses_at computes them all in one buffer).
        object.__setattr__(self, "joints", tuple(self.joints))
        object.__setattr__(self, "rotations", _frozen(self.rotations))
        object.__setattr__(self, "root", _frozen(self.root))

    @classmethod
    def _owning(cls, joints: tuple[str, ...], rotations: np.ndarray, root: np.ndarray) -> Pose:
        """A pose that takes fresh arrays nobody else holds as its own (no copies: the
        compiled path's cost is the pose's own)."""
        rotations.setflags(write=False)
        root.setflags(write=False)
        pose = object.__new__(cls)
        object.__setattr__(pose, "joints", joints)
        object.__setattr__(pose, "rotations", rotations)
        object.__setattr__(pose, "root", root)
        return pose

    def __getitem__(self, joint: str) -> np.ndarray:
        """The rotation (3, 3) of one joint, by name."""
        try:
            return self.rotations[self.joints.index(joint)]
        except ValueError:
            raise KeyError(f"no joint {joint!r}; joints are {', '.join(self.joints)}") from None


@dataclass(frozen=True, eq=False)
class Keyframe:
    """One key: a pose (rotations in the set's joint order, root) at a cursor position.

    `extra` holds the file's unknown keys for this keyframe, written back on save.
    `angles_deg` ({joint: servo angles in its chain's order}, any joints) are the angles
    the figure was at when the key was taught: a hint, not part of the pose. A joint
    whose servos can reach one rotation several ways (a 3-axis chain's two branches,
    a servo turning more than half a turn) is performed near this key the way it was
    taught (`driver.tickmath`); a key without a hint gets the solver's default choice.
    `as_read` is the key's JSON object as its file had it (None for a new key): a save
    writes back each of its values the key still has as read, digit for digit.
    """

    name: str
    cursor: np.ndarray
    root: np.ndarray
    rotations: np.ndarray
    extra: Mapping = field(default_factory=dict)
    angles_deg: Mapping = field(default_factory=dict)
    as_read: Mapping | None = field(default=None, repr=False)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise KeyframeError(f"a keyframe name must be a non-empty string, got {self.name!r}")
        rot = np.asarray(self.rotations, dtype=float)
        if rot.ndim != 3 or rot.shape[1:] != (3, 3):
            raise KeyframeError(f"keyframe {self.name!r}: rotations must have shape (J, 3, 3), "
                                f"got {rot.shape}")
        rot = np.stack([as_rotation(r, f"keyframe {self.name!r} rotation {i}")
                        for i, r in enumerate(rot)]) if len(rot) else rot
        object.__setattr__(self, "cursor", _frozen(_vector3(self.cursor,
                                                            f"keyframe {self.name!r} cursor")))
        object.__setattr__(self, "root", _frozen(_vector3(self.root,
                                                          f"keyframe {self.name!r} root")))
        object.__setattr__(self, "rotations", _frozen(rot))
        object.__setattr__(self, "extra", dict(self.extra))
        object.__setattr__(self, "angles_deg", angle_hints(self.angles_deg,
                                                           f"keyframe {self.name!r}"))


def angle_hints(hints: Mapping, what: str) -> dict[str, tuple[float, ...]]:
    """{joint: 1 to 3 finite angles} checked, as tuples of floats."""
    if not isinstance(hints, Mapping):
        raise KeyframeError(f"{what} angles_deg must be a mapping {{joint: [angles]}}, "
                            f"got {type(hints).__name__}")
    out = {}
    for joint, angles in hints.items():
        a = np.asarray(angles, dtype=float).reshape(-1) if not isinstance(angles, str) else None
        if a is None or not 1 <= a.size <= 3 or np.ndim(angles) != 1:
            raise KeyframeError(f"{what} angles_deg of joint {joint!r} must be 1 to 3 numbers "
                                f"(one per servo of its chain), got {angles!r}")
        if not np.all(np.isfinite(a)):
            raise KeyframeError(f"{what} angles_deg of joint {joint!r} must be finite, "
                                f"got {a.tolist()}")
        out[str(joint)] = tuple(float(v) for v in a)
    return out


@dataclass(frozen=True)
class Layout:
    """How well the keys' cursors pin down the interpolation (`spatialkey keys`)."""

    n_keys: int
    rank: int
    size: float
    closest: tuple[str, str, float] | None
    condition_number: float
    #: Smallest principal spread of the keys' span over the largest (1 for one key): small
    #: means the keys are nearly in a plane (rank 3) or nearly on a line (rank 2).
    spread_ratio: float = 1.0
    #: The share of the slope along that thinnest direction the fit keeps under its flatness
    #: penalty (`spatialkey.rbf.LinearRBF.flat_slope_kept`): 1 at a spread ratio of at least
    #: `spatialkey.rbf.FLAT_SPREAD`, towards 0 as the keys flatten.
    flat_slope_kept: float = 1.0


@dataclass(frozen=True, eq=False)
class KeyframeSet:
    """Key poses for a fixed list of joints. Immutable: edits return a new set.

    Build with `from_keys`, `load`, or `KeyframeSet(joints)` and `add`. `extra`
    holds the file's unknown top-level keys, written back on save.
    """

    joints: tuple[str, ...]
    keys: tuple[Keyframe, ...] = ()
    extra: Mapping = field(default_factory=dict)

    def __post_init__(self):
        joints = tuple(self.joints)
        if not all(isinstance(j, str) and j for j in joints):
            raise KeyframeError(f"joint names must be non-empty strings, got {list(joints)}")
        dup = _first_duplicate(joints)
        if dup is not None:
            raise KeyframeError(f"joint {dup!r} is listed twice; joint names must be unique")
        keys = tuple(self.keys)
        for k in keys:
            if k.rotations.shape[0] != len(joints):
                raise KeyframeError(f"keyframe {k.name!r} has {k.rotations.shape[0]} rotations "
                                    f"but the set has {len(joints)} joints")
            unknown = sorted(set(k.angles_deg) - set(joints))
            if unknown:
                raise KeyframeError(f"keyframe {k.name!r} has angles_deg for joint(s) "
                                    f"{', '.join(unknown)}, which the set does not have; its "
                                    f"joints are {', '.join(joints)}")
        dup = _first_duplicate(k.name for k in keys)
        if dup is not None:
            raise KeyframeError(f"two keyframes are named {dup!r}; names must be unique")
        pair = same_place([k.cursor for k in keys])
        if pair is not None:
            i, j, size = pair
            a, b = keys[i], keys[j]
            raise KeyframeError(f"keyframes {a.name!r} and {b.name!r} are at "
                                f"{describe_same_place(a.cursor, b.cursor, size)}; move or "
                                f"remove one of them")
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "keys", keys)
        object.__setattr__(self, "extra", dict(self.extra))

    # --- building and editing -------------------------------------------------

    @classmethod
    def from_keys(cls, joints: Iterable[str], keys: Iterable[Keyframe]) -> KeyframeSet:
        return cls(tuple(joints), tuple(keys))

    @classmethod
    def load(cls, path: str | Path) -> KeyframeSet:
        """Read a ``spatialkey.keyframes/1`` JSON file; errors name the file and key path."""
        from spatialkey.files import read_keyframes

        return read_keyframes(path)

    def save(self, path: str | Path, *, rotation_format: str | None = None,
             replace: bool = True) -> None:
        """Write atomically (a crash leaves the old file); what a key still has as read is
        written back as read (`spatialkey.files.keyframes_document`); `rotation_format`
        "quat_xyzw" | "matrix" writes every rotation so (default: as read, new ones as
        quaternions); ``replace=False`` leaves an existing file (`FileExistsError`)."""
        from spatialkey.files import write_keyframes

        write_keyframes(path, self, rotation_format=rotation_format, replace=replace)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.keys)

    def __len__(self) -> int:
        return len(self.keys)

    def get(self, name: str) -> Keyframe:
        """The key called `name`."""
        return self.keys[self._index(name)]

    def add(self, name: str, cursor, rotations, root=(0.0, 0.0, 0.0),
            extra: Mapping | None = None, angles_deg: Mapping | None = None) -> KeyframeSet:
        """A new set with one more key. `rotations` is (J, 3, 3) or a {joint: (3, 3)} mapping;
        `angles_deg` the servo angles it was taught at ({joint: angles}, see `Keyframe`)."""
        if isinstance(rotations, Mapping):
            rotations = self._rotations_from_mapping(rotations, name)
        rot = np.asarray(rotations, dtype=float)
        if rot.ndim == 3 and len(rot) == len(self.joints):
            # Checked here too, where the joints are known, so an error names the joint.
            rot = np.stack([as_rotation(r, f"keyframe {name!r} joint {j!r}")
                            for j, r in zip(self.joints, rot, strict=True)]) if len(rot) else rot
        key = Keyframe(name, cursor, root, rot, extra or {}, self._hints(angles_deg or {}, name))
        return self._with((*self.keys, key))

    def move(self, name: str, cursor) -> KeyframeSet:
        """A new set with key `name` at a new cursor position."""
        i = self._index(name)
        k = self.keys[i]
        return self._replace(i, Keyframe(k.name, cursor, k.root, k.rotations, k.extra,
                                         k.angles_deg, k.as_read))

    def rename(self, old: str, new: str) -> KeyframeSet:
        i = self._index(old)
        k = self.keys[i]
        return self._replace(i, Keyframe(new, k.cursor, k.root, k.rotations, k.extra,
                                         k.angles_deg, k.as_read))

    def remove(self, name: str) -> KeyframeSet:
        i = self._index(name)
        return self._with(self.keys[:i] + self.keys[i + 1:])

    def _with(self, keys: tuple[Keyframe, ...]) -> KeyframeSet:
        return KeyframeSet(self.joints, keys, self.extra)

    def _replace(self, i: int, key: Keyframe) -> KeyframeSet:
        return self._with((*self.keys[:i], key, *self.keys[i + 1:]))

    def _index(self, name: str) -> int:
        for i, k in enumerate(self.keys):
            if k.name == name:
                return i
        known = ", ".join(repr(n) for n in self.names) or "none"
        raise KeyframeError(f"no keyframe named {name!r}; keys are {known}")

    def _hints(self, hints: Mapping, name: str) -> dict:
        unknown = sorted(set(hints) - set(self.joints))
        if unknown:
            raise KeyframeError(f"keyframe {name!r}: angles_deg for unknown joint(s) "
                                f"{', '.join(unknown)}; the set's joints are "
                                f"{', '.join(self.joints)}")
        return dict(hints)

    def _rotations_from_mapping(self, rotations: Mapping, name: str) -> np.ndarray:
        unknown = sorted(set(rotations) - set(self.joints))
        if unknown:
            raise KeyframeError(f"keyframe {name!r}: unknown joint(s) {', '.join(unknown)}; "
                                f"the set's joints are {', '.join(self.joints)}")
        missing = [j for j in self.joints if j not in rotations]
        if missing:
            raise KeyframeError(f"keyframe {name!r}: no rotation for joint(s) "
                                f"{', '.join(missing)}; every key needs every joint")
        return np.stack([np.asarray(rotations[j], dtype=float) for j in self.joints]) \
            if self.joints else np.zeros((0, 3, 3))

    # --- evaluation -----------------------------------------------------------

    @cached_property
    def _rbf(self) -> LinearRBF:
        if not self.keys:
            raise KeyframeError("the keyframe set has no keys; add one before asking for a pose")
        return LinearRBF(np.stack([k.cursor for k in self.keys]))

    @cached_property
    def _fitted(self):
        rbf = self._rbf  # first: it explains an empty set
        return rbf.fit(np.stack([np.concatenate([k.rotations.reshape(-1), k.root])
                                 for k in self.keys]))

    def box_beyond_reach(self, lo, hi, name: str = "cursor box corner") -> str | None:
        """Why a cursor kept in the box `lo`..`hi` could leave the keys' reach (the refusal
        `pose_at` and the live tick give a cursor more than `rbf.REACH_RATIO` layout sizes
        from them, worded the same), or None: asked before a run, not at its first tick."""
        corners = np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(3, -1).T
        try:
            self._rbf.check_reach(corners, name)
        except ValueError as exc:
            return str(exc).removesuffix("; pass one near them")
        return None

    def key_at(self, cursor) -> Keyframe | None:
        """The key an `add` at `cursor` would clash with (`same_place`), if any."""
        x = _vector3(cursor, "cursor")
        pair = same_place([k.cursor for k in self.keys] + [x])
        if pair is None or len(self.keys) not in pair[:2]:
            return None  # (or two old keys clash in the grown layout: `add` says so)
        return self.keys[min(pair[:2])]

    def nearest(self, cursor) -> Keyframe:
        """The key whose cursor is closest to `cursor`."""
        if not self.keys:
            raise KeyframeError("the keyframe set has no keys")
        x = _vector3(cursor, "cursor")
        dist = [float(np.linalg.norm(k.cursor - x)) for k in self.keys]
        return self.keys[int(np.argmin(dist))]

    def key_weights(self, cursor) -> np.ndarray:
        """Cardinal weights (n,): every pose entry is exactly Σ w_j · key_j; they sum to 1."""
        return self._rbf.cardinal(self._reachable(_vector3(cursor, "cursor")[None, :]))[0]

    def _reachable(self, x: np.ndarray) -> np.ndarray:
        try:
            return self._rbf.check_reach(x, "cursor")
        except ValueError as exc:
            raise KeyframeError(str(exc)) from None

    def poses_at(self, cursors, method: str = "polar", *,
                 compiled: bool | None = None) -> list[Pose]:
        """The poses at cursors (N, 3), orthonormalised by `method` (see `spatialkey.rotations`).

        `compiled`: None (default) takes the compiled path (`compile`, ~20× faster, the same
        poses to 1e-12) for "polar" once its kernel is loaded in this process — by any set's
        `compile()` — and numpy otherwise, so that a one-off pose never waits for numba;
        True compiles (or loads the cache) if needed; False is always numpy, the reference."""
        x = np.asarray(cursors, dtype=float)
        if x.ndim != 2 or x.shape[1] != 3:
            raise KeyframeError(f"cursors must have shape (N, 3), got {x.shape}")
        if not np.all(np.isfinite(x)):
            bad = int(np.argmax(~np.all(np.isfinite(x), axis=1)))
            raise KeyframeError(f"cursor {bad} {x[bad].tolist()} is not finite; pass numbers")
        ev = self._pose_evaluator(compiled) if method == "polar" else None
        if ev is not None:
            return [Pose._owning(self.joints, *ev.unshared(c)) for c in x]
        blend = self._fitted(self._reachable(x))
        n_rot = 9 * len(self.joints)
        rotations = orthonormalize(blend[:, :n_rot].reshape(len(x), -1, 3, 3), method)
        return [Pose(self.joints, rotations[i], blend[i, n_rot:]) for i in range(len(x))]

    def pose_at(self, cursor, method: str = "polar", *, compiled: bool | None = None) -> Pose:
        """The pose at one cursor (3,); `compiled` as for `poses_at`."""
        x = _vector3(cursor, "cursor")
        ev = self._pose_evaluator(compiled) if method == "polar" else None
        if ev is not None:
            return Pose._owning(self.joints, *ev.unshared(x))
        return self.poses_at(x[None, :], method, compiled=False)[0]

    def _pose_evaluator(self, compiled: bool | None) -> Evaluator | None:
        """The evaluator pose_at uses (see `poses_at`), or None for the numpy path."""
        if compiled is False:
            return None
        ev = self.__dict__.get("_evaluator")
        if ev is None:
            if compiled is None:
                # Importing numba alone takes about a second: not for a one-off pose.
                fast = sys.modules.get("spatialkey.fast")
                if fast is None or not fast.is_loaded():
                    return None
            ev = self.compile()
            self.__dict__["_evaluator"] = ev  # the set is immutable: one fit, one evaluator
        return ev

    def compile(self) -> Evaluator:
        """A fast evaluator `ev(cursor) -> (rotations (J, 3, 3), root (3,))` for the live loop."""
        from spatialkey.fast import Evaluator

        return Evaluator(self.joints, self._fitted)

    def layout(self) -> Layout:
        """Rank of the key layout, its closest pair of keys, and the system's condition number."""
        rbf = self._rbf
        pair = closest_pair(rbf.centers)
        closest = None if pair is None else (self.keys[pair[0]].name, self.keys[pair[1]].name,
                                             pair[2])
        return Layout(len(self.keys), rbf.rank, rbf.size, closest, rbf.condition_number,
                      rbf.spread_ratio, rbf.flat_slope_kept)


def _first_duplicate(items: Iterable[str]) -> str | None:
    seen = set()
    for item in items:
        if item in seen:
            return item
        seen.add(item)
    return None


def same_place(cursors) -> tuple[int, int, float] | None:
    """The indices (i < j) of the first pair of key cursors the RBF would take for one
    place (`rbf.check_distinct`), and the layout's size; or None. The one duplicate-key
    check: sets, files and teach all ask it (`describe_same_place` words the answer)."""
    if len(cursors) < 2:
        return None
    try:
        check_distinct(np.stack(cursors))
    except DuplicateCentersError as exc:
        return (*exc.pair, exc.size)
    return None


def describe_same_place(a, b, size: float) -> str:
    """How two cursors the RBF takes for one place are described: both positions (Python's
    shortest exact repr, so two different ones never print alike) and how far apart."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if np.array_equal(a, b):
        return f"the same cursor position {a.tolist()}"
    return (f"nearly the same cursor position, {a.tolist()} and {b.tolist()}: "
            f"{float(np.linalg.norm(a - b)):.3g} apart, under {DUPLICATE_RTOL:g} of the "
            f"layout's size ({size:.3g}), too close to blend between")


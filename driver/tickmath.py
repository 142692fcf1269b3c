"""The tick math: cursors → servo angles → goal ticks, and present ticks → pose.

`TickMath(profile, keyframe_sets)` precompiles everything once. Sets are layers:
each covers some of the profile's joints (head from one, arms from another)
and gets its own cursor. Servos of joints no set covers keep their previous
angle.

Per layer, one φ(r) = r RBF (`spatialkey.rbf.LinearRBF`, the same fit as
`KeyframeSet.pose_at`) is fitted to every value the tick needs from the keys:
the 9 rotation entries of each rotation-space joint (2 for a one-axis joint
whose keys all turn about its axis: the two sums its twist is read from), the
servo angles of each angle-space joint (a jaw, an eyelid: keys say "how open"),
and the root components that drive `[root]` servos, and the servo angles each
key was taught at (`Keyframe.angles_deg`) for rotation joints any key has them
for. A tick is then one compiled call for all layers (`_tick`, on every layer's
tables packed into two flat arrays by `_pack`): per layer the blend
`Σ d_j |x − c_j| + a + (x − m)·g` of all those columns at once → the nearest
rotation per joint (`spatialkey.fast`'s quaternion polar factor, the set's own
fast path; where that is degenerate a Jacobi eigen-solve of the same 4×4
problem, which is what an SVD would give) → servo angles per chain
(`driver.kinematics.solve`: inside the servo limits, else nearest the blended
taught angles, else nearest the previous angles) → goal ticks, and for a
`Ticker` `driver.safety.ramp` (limits, speed clamp) too. A key without taught
angles for a joint contributes the angles the solver gives it alone, so a set
with no hints at all performs as before. One call with few arguments, because
each compiled call from Python costs ~60 ns per array argument; and nothing is
allocated in it: the blend, the rotations and the solver work in the caller's
buffer (`Ticker`'s own, or one `goal_ticks` makes), so a `Ticker` tick makes
only its new state's two arrays. The kernel calls the core's compiled pieces
directly (`spatialkey.fast.rbf_blend_into` and `_polar_rotation`), so the blend
and the rotations are the ones `KeyframeSet.compile()` gives, to rounding. It
calls `solve` compiled, not inlined: inlining it doubled the first run's compile.

Compiling: `TickMath(...)` compiles (or loads from the cache) and warms every
compiled function a run's tick calls — this kernel, `driver.safety`'s ramp —
before it returns, so a caller that builds the rig before opening the bus
compiles nothing once torque is on (`prepare`). A bus warms its own packet
code when it opens its port (`driver.protocols.dynamixel2.packet.warm`): the
tick's math knows no bus.
When that means compiling, not loading, one line says so, and the compiler
runs in a worker thread so Ctrl-C is honoured at once. Caches are keyed on the
source of every module a kernel is built from (`spatialkey.jit`).

Per tick (`goal_ticks`, `angles_deg`) it is pure: the previous angles go in
and new arrays come out. Inputs are copied into a preallocated cursor buffer,
and every table is the rig's own C-contiguous array, so no argument a caller
passes (read-only, strided, float32, a list) compiles a second specialisation.
Servo order everywhere is the profile's (`Profile.servos`), the same as
`driver.safety`'s.

Far cursors: a cursor is refused (`KeyframeError`, `KeyframeSet.pose_at`'s own message,
naming the set's file where the rig was given `sources`) when it is not finite or lies
more than `spatialkey.rbf.REACH_RATIO` layout sizes from its set's keys, as `pose_at` and
the compiled evaluator refuse it. Not clamped: the live loop keeps its inputs in their
cursor box before they get here, so a cursor this far off comes from a caller that fed
the rig directly (an edited recording to `play`, an API user) and means a bug or a broken
file; playing some clamped pose in its place would move the figure where nobody asked.
`first_refused` runs the same test on a whole path at once, so `play` refuses such a
recording before the run rather than stopping part way through it.
Out there the squared distances overflow and the pose turns to NaN; any cursor nearer
is extrapolated as `pose_at` extrapolates it, and `driver.safety` limits what it gives.
The check is one comparison per axis inside the kernel; the message is built only when
it fails.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence

import numpy as np

from driver import safety
from driver.errors import ProfileError
from driver.kinematics import (
    SINGULAR_BAND,
    TWIST,
    chain,
    joint_rotation,
    servo_angles_deg,
    solve,
    twist_angle,
)
from driver.profile import Profile
from driver.safety import ramp
from spatialkey import KeyframeError, jit
from spatialkey.fast import _polar_rotation, _polar_rotation_jacobi, own_array, rbf_blend_into
from spatialkey.jit import kernel
from spatialkey.rbf import REACH_RATIO, LinearRBF, beyond_reach


class _CompiledSet:
    """One keyframe set's compiled share of the tick: flat tables for `_tick` (`_pack`).

    Rotation joints, one row each: ints ``[column, kind, index×3, servo×3, twist_only,
    hint_column]`` (servo −1 pads a short chain; see `_tick` for twist_only; hint
    column −1: no key has taught angles for the joint), floats
    ``[sign×3, third_sign, low×3, high×3]`` (limits in rad).
    Direct outputs, ``servo_deg = scale · blend[column]``: angle-space servos and root servos.
    """

    def __init__(self, rig: TickMath, kset, drives_root: bool, source: str | None):
        profile = rig.profile
        if not kset.keys:
            raise KeyframeError(f"{source or 'a keyframe set'}: the keyframe set has no keys; "
                                "add one before performing with it")
        columns: list[np.ndarray] = []  # per key, the values to blend
        rot_int, rot_float, direct, scale = [], [], [], []
        width = 0

        def add(values, n):
            nonlocal width
            columns.append(values)
            width += n
            return width - n

        for j, name in enumerate(kset.joints):
            spec = profile.joint(name)
            slots = rig.servo_slots(spec.servos)
            if spec.space == "angle":
                limits = rig.limits_deg(spec.servos)
                col = add(np.array([servo_angles_deg(spec.axes, k.rotations[j], limits_deg=limits)
                                    for k in kset.keys]), len(spec.servos))
                direct += [(col + a, s) for a, s in enumerate(slots[:len(spec.servos)])]
                scale += [1.0] * len(spec.servos)
                continue
            c = chain(spec.axes)
            twist_only = c.kind == TWIST and all(_reachable(spec.axes, k.rotations[j])
                                                 for k in kset.keys)
            if twist_only:
                # All `solve` reads of a one-axis chain's rotation r is its twist,
                # `twist_angle` of r[i2, i1] − r[i1, i2] and r[i1, i1] + r[i2, i2] (i = the
                # chain's index; its signs are all +1): blend those two sums, not 9 entries.
                i1, i2 = c.index[1], c.index[2]
                col = add(np.array([[k.rotations[j][i2, i1] - k.rotations[j][i1, i2],
                                     k.rotations[j][i1, i1] + k.rotations[j][i2, i2]]
                                    for k in kset.keys]), 2)
            else:
                col = add(np.stack([k.rotations[j].reshape(9) for k in kset.keys]), 9)
            hints = _hints(kset, j, spec, rig.limits_deg(spec.servos), source)
            hint_col = -1 if hints is None else add(hints, len(spec.servos))
            rot_int.append([col, c.kind, *c.index, *slots, int(twist_only), hint_col])
            low = [math.radians(rig.min_deg[s]) if s >= 0 else -np.inf for s in slots]
            high = [math.radians(rig.max_deg[s]) if s >= 0 else np.inf for s in slots]
            rot_float.append([*c.sign, c.third_sign, *low, *high])
        if drives_root:
            root = profile.root
            col = add(np.stack([k.root for k in kset.keys]), 3)
            direct += [(col + "xyz".index(a), rig.index[s])
                       for a, s in zip(root.axes, root.servos, strict=True)]
            scale += list(root.deg_per_unit)
        centers = np.stack([k.cursor for k in kset.keys])
        values = np.hstack(columns) if columns else np.zeros((len(centers), 0))
        fitted = LinearRBF(centers).fit(values)
        self.source = source
        self.reach = float(fitted.reach)
        self.mean = own_array(fitted.mean)
        #: The layer's tables, packed with the other layers' by `_pack` for `_tick`.
        self.rot_int = np.array(rot_int, dtype=np.int64).reshape(-1, 10)
        self.rot_float = np.array(rot_float, dtype=float).reshape(-1, 10)
        self.centers_mean = own_array(np.vstack([fitted.centers, fitted.mean]))
        self.coefficients = own_array(fitted.coefficients)
        self.direct = np.array(direct, dtype=np.int64).reshape(-1, 2)
        self.scale = np.array(scale, dtype=float)

    def refusal(self, index: int, of: int, cursor) -> KeyframeError:
        """The error for a cursor this set's kernel refused: `pose_at`'s wording, and which
        set it was: its file, else its place among the rig's `of` sets, saying the rig was
        given no file to name."""
        cursor = np.array(cursor, dtype=float)
        if not np.all(np.isfinite(cursor)):
            why = f"cursor {cursor.tolist()} is not finite; pass numbers"
        else:
            why = beyond_reach("cursor", cursor, self.reach)
        which = self.source or f"keyframe set {index} of {of} (the rig was given no file names)"
        return KeyframeError(f"{which}: {why}")


class TickMath:
    """Precompiled tick math for one profile and its layered keyframe sets.

    `root_set` names which set's root translation drives the profile's `[root]`
    servos (default: the first set, if the profile has a root). With no sets
    (teach) every servo keeps its previous angle and only the way back is used.
    """

    def __init__(self, profile: Profile, keyframe_sets: Sequence, root_set: int = 0,
                 sources: Sequence[str] | None = None):
        self.profile = profile
        self.servo_names = tuple(s.name for s in profile.servos)
        self.index = {name: i for i, name in enumerate(self.servo_names)}
        self.servo_ids = np.array([s.id for s in profile.servos], dtype=np.int64)
        # Limits and conversions are the ServoSpecs' (`Profile.servo_arrays`).
        self.servos = profile.servo_arrays
        self.zero_ticks = self.servos.zero_ticks
        self.conversion = self.servos.conversion  # (2, N), for the kernel
        self.min_deg, self.max_deg = self.servos.min_deg, self.servos.max_deg
        sets = tuple(keyframe_sets)
        if sources is not None and len(sources) != len(sets):
            raise ValueError(f"{len(sets)} keyframe sets but {len(sources)} sources; give one "
                             "file name per set")
        names = None if sources is None else tuple(map(str, sources))
        self._check_coverage(sets, names)
        if profile.root is not None and sets and not 0 <= root_set < len(sets):
            raise ProfileError(f"root_set {root_set} is not one of the {len(sets)} keyframe "
                               f"sets; the [root] servos need one", path=str(profile.path),
                               key="root")
        self.joints = tuple(j for s in sets for j in s.joints)
        self._cursors = np.zeros((len(sets), 3))  # the one buffer every cursor is copied into
        self._sets: tuple[_CompiledSet, ...] = ()
        self._ints, self._floats, self._work_size = _pack((), self.conversion)

        def build():
            self._sets = tuple(_CompiledSet(self, s, i == root_set and profile.root is not None,
                                        None if names is None else names[i])
                                 for i, s in enumerate(sets))
            self._ints, self._floats, self._work_size = _pack(self._sets, self.conversion)
            self._warm()

        prepare(build)

    def _warm(self) -> None:
        """Run every compiled function of a tick once with the types a run gives it, so the
        first live tick compiles, loads and allocates nothing new."""
        for k, args in _kernel_samples():  # a rig with no layers (teach) too
            k(*args)
        servo_angles_deg("zyx", np.eye(3), [0.0, 0.0, 0.0], [[-90.0] * 3, [90.0] * 3])
        mid = self.angles_to_ticks((self.min_deg + self.max_deg) / 2)
        goal, _ = self.goal_ticks(np.zeros((len(self._sets), 3)), np.zeros(len(mid)))
        if len(mid):
            safety.step(safety.start(safety.Limits.from_profile(self.profile), mid), goal, 0.0)

    def _check_coverage(self, sets, sources: tuple[str, ...] | None) -> None:
        """Every set's joints are the profile's, each in one set only. Errors name the
        set's file when the caller gave `sources`, else its index and the profile."""
        profile = self.profile
        known = {j.name for j in profile.joints}
        owner: dict[str, int] = {}
        for i, kset in enumerate(sets):
            if sources is None:
                where, subject, rig = str(profile.path), f"keyframe set {i} names", repr(profile.name)
            else:
                where, subject, rig = sources[i], "names", f"{profile.name!r} ({profile.path})"
            for joint in kset.joints:
                if joint not in known:
                    raise ProfileError(f"{subject} joint {joint!r}, which profile {rig} does not "
                                       f"have; its joints are {', '.join(sorted(known))}",
                                       path=where)
                if joint in owner:
                    first = owner[joint]
                    both = (f"is covered by keyframe sets {first} and {i}" if sources is None
                            else f"is also in {sources[first]}" if sources[first] != sources[i]
                            else f"is covered twice: this file is given as keyframe sets "
                                 f"{first} and {i}")
                    raise ProfileError(f"joint {joint!r} {both}; each joint may come from one "
                                       "set only", path=where)
                owner[joint] = i

    def limits_deg(self, servos: Sequence[str]) -> np.ndarray:
        """(2, n): the servos' min_deg and max_deg."""
        idx = [self.index[s] for s in servos]
        return np.stack([self.min_deg[idx], self.max_deg[idx]])

    def servo_slots(self, servos: Sequence[str]) -> list[int]:
        """Servo indices of a chain, padded with -1 to three."""
        return [self.index[s] for s in servos] + [-1] * (3 - len(servos))

    # --- the tick ---------------------------------------------------------------

    def goal_ticks(self, cursors, previous_deg) -> tuple[np.ndarray, np.ndarray]:
        """(goal ticks (N,), unrounded and not yet limited; servo angles (N,)) for one cursor
        per set ((S, 3), or one (3,) for all sets)."""
        n = len(self.servo_names)
        if np.shape(previous_deg) != (n,):
            raise ValueError(f"Expected previous angles for {n} servos, "
                             f"got shape {np.shape(previous_deg)}")
        work = np.empty(self._work_size)  # angles, ticks, then the kernel's scratch
        work[:n] = previous_deg
        self._run(cursors, work, _NO_RAMP, _NO_BOUNDS, 0.0, _NO_RAMP_OUT, _NO_COMMAND)
        return work[n:2 * n], work[:n]

    def _run(self, cursors, work, position, bounds, dt_s, new_position, command) -> None:
        """`_tick` on `work` (`_pack`'s layout; angles in, angles and ticks out), the ramp
        from `position` too where `new_position` is not empty; refusals raised as
        `KeyframeError`s naming the set."""
        cursor = self._cursors
        shape = getattr(cursors, "shape", None)  # an array's, at a fraction of np.shape's cost
        if shape != cursor.shape and np.shape(cursors) not in ((3,), cursor.shape):
            raise ValueError(f"Expected one cursor per keyframe set, shape "
                             f"({len(self._sets)}, 3), got {np.shape(cursors)}")
        cursor[...] = cursors
        refused = _tick(cursor, self._ints, self._floats, work, position, bounds, dt_s,
                        new_position, command)
        if refused >= 0:  # its one refusal: a cursor not finite or out of reach
            raise self._sets[refused].refusal(refused, len(self._sets), cursor[refused])

    def first_refused(self, layer: int, path) -> tuple[int, str] | None:
        """(row, why) of the first cursor of `path` (T, 3), layer `layer`'s cursor over a
        run, that `goal_ticks` would refuse, else None; ``why`` is "not finite" or how far
        from the set's keys it is. The kernel's own test (finite, and within the set's
        reach of its keys' mean on every axis), on a whole path at once: for a caller that
        knows the path before the run (`play`), so it is refused before anything moves."""
        compiled = self._sets[layer]
        p = np.asarray(path, dtype=float).reshape(-1, 3)
        mean = compiled.mean
        with np.errstate(invalid="ignore"):  # NaN compares False: refused, as in the kernel
            ok = np.all(np.abs(p - mean) <= compiled.reach, axis=1)
        if ok.all():
            return None
        row = int(np.argmin(ok))
        if not np.all(np.isfinite(p[row])):
            return row, "not finite"
        return row, (f"more than {REACH_RATIO:.0e} times the layout's size "
                     f"({compiled.reach / REACH_RATIO:.3g}) from the keys")

    def angles_deg(self, cursors, previous_deg) -> np.ndarray:
        """Servo angles (N,) for one cursor per set ((S, 3), or one (3,) for all sets)."""
        return self.goal_ticks(cursors, previous_deg)[1]

    def angles_to_ticks(self, angles_deg) -> np.ndarray:
        return self.servos.angles_to_ticks(angles_deg)

    def ticks_to_angles(self, ticks) -> np.ndarray:
        return self.servos.ticks_to_angles(ticks)

    # --- teach: the way back ----------------------------------------------------

    def angles_for_pose(self, rotations, joints: Sequence[str], near_deg) -> np.ndarray:
        """Servo angles (N,) that show `rotations` (J, 3, 3) of `joints`: each rotation-space
        joint's chain solved as the tick solves it (inside the servo limits first, else
        nearest `near_deg`); every other servo keeps its angle in `near_deg` (N,)."""
        angles = np.array(near_deg, dtype=float)
        for rotation, spec in zip(rotations, map(self.profile.joint, joints), strict=True):
            if spec.space == "rotation":
                idx = [self.index[s] for s in spec.servos]
                angles[idx] = servo_angles_deg(spec.axes, rotation, angles[idx],
                                               self.limits_deg(spec.servos))
        return angles

    def pose_from_ticks(self, present_ticks, joints: Sequence[str]) -> tuple[np.ndarray,
                                                                             np.ndarray]:
        """(rotations (J, 3, 3) of `joints`, root (3,)) that the servos at `present_ticks` show."""
        angles = self.ticks_to_angles(present_ticks)
        rotations = np.stack([
            joint_rotation(spec.axes, angles[[self.index[s] for s in spec.servos]])
            for spec in map(self.profile.joint, joints)
        ]) if joints else np.zeros((0, 3, 3))
        root = np.zeros(3)
        if self.profile.root is not None:
            r = self.profile.root
            for axis, servo, scale in zip(r.axes, r.servos, r.deg_per_unit, strict=True):
                root["xyz".index(axis)] = angles[self.index[servo]] / scale
        return rotations, root


class Ticker:
    """The tick pipeline a run carries its state through: cursors → `TickMath.goal_ticks` →
    `safety.step`, in one compiled call (`_tick` runs `safety.ramp` after the servo
    angles), so a tick costs one kernel call and the two arrays of its new state. The live
    loop starts it from the measured pose, `play.servo_tracks` from the first pose of a
    recording; only the start differs.

    `previous_deg`: the angles the first tick's kinematics start nearest (default: those
    of the start state)."""

    def __init__(self, rig: TickMath, state: safety.SafetyState, previous_deg=None):
        self.rig = rig
        self.state = state
        self._n = len(rig.servo_names)
        # The ticker's own angles (previous in, new out), ticks and scratch: `_pack`'s layout.
        self._work = np.zeros(rig._work_size)
        self._work[:self._n] = (rig.ticks_to_angles(state.position_ticks) if previous_deg is None
                                else np.asarray(previous_deg, dtype=float))
        self._limits: safety.Limits | None = None
        self._bounds = _NO_BOUNDS

    @property
    def previous_deg(self) -> np.ndarray:
        """The angles the next tick's kinematics start nearest (the last tick's), a copy."""
        return self._work[:self._n].copy()

    def step(self, cursors, dt_s: float) -> safety.SafetyState:
        """One tick: the new state, whose `command_ticks` go on the wire."""
        self.state = self._step(cursors, dt_s, self._work)
        return self.state

    def touch(self, cursors) -> None:
        """One tick computed and thrown away: its buffers warm before timing starts."""
        self._step(cursors, 0.0, self._work.copy())

    def _step(self, cursors, dt_s: float, work: np.ndarray) -> safety.SafetyState:
        limits = self.state.limits
        if limits is not self._limits:  # a state's limits are its profile's: packed once
            self._bounds, self._limits = safety.ramp_bounds(limits), limits
        position = np.empty(self._n)
        command = np.empty(self._n, dtype=np.int64)
        self.rig._run(cursors, work, self.state.position_ticks, self._bounds,
                       safety.credited_dt_s(dt_s), position, command)
        return safety.stepped(limits, position, command)


def _frozen_empty() -> np.ndarray:
    a = np.zeros(0)
    a.setflags(write=False)  # typed as a state's position_ticks are: one signature
    return a


#: `_tick`'s ramp arguments for a tick without the ramp (`TickMath.goal_ticks`).
_NO_RAMP, _NO_BOUNDS, _NO_RAMP_OUT = _frozen_empty(), np.zeros((3, 0)), np.zeros(0)
_NO_COMMAND = np.zeros(0, dtype=np.int64)
#: `_pack`'s sections: ints, then floats; each a (start, length) pair in the header of ints.
_ROT, _DIRECT, _LAYERS, _ROT_F, _SCALE, _CONVERSION, _CENTERS, _COEF, _REACH = range(9)
_HEADER = 2 * 9
#: Columns of a `_LAYERS` row.
_LAYER_COLS = 5
#: The kernel's scratch in `work`, after angles and ticks: rotation 9, Jacobi 32,
#: kinematics 27, reference 3, solved angles 3, the chain's signs and limits 9.
_SCRATCH = 83


def _pack(layers: Sequence[_CompiledSet], conversion: np.ndarray) -> tuple[np.ndarray,
                                                                            np.ndarray, int]:
    """(ints, floats, work size): every layer's tables in two flat arrays for `_tick`, so
    one tick is one kernel call whatever the number of layers, with few arguments (a
    compiled call costs ~60 ns for each array argument).

    Int sections: rotation joints (R, 10) (`_CompiledSet`'s rows, blend columns offset
    to the layer's place in the tick's blend), direct outputs (D, 2) (the same), layers
    (S, `_LAYER_COLS`): ``[first centre row, keys, first coefficient, blend width, first
    blend column]``. Float sections:
    rotation joints (R, 10), direct scales (D,), conversion (2, N), every layer's centres
    then mean (Σ(keys + 1), 3), every layer's coefficients flattened, reaches (S,). Work:
    angles (N), ticks (N), `_SCRATCH`, then the blend of every layer."""
    rot_int, direct, rows, centers, coefficients = [], [], [], [], []
    starts = [0, 0]  # the layer's first centre row, first coefficient
    width = 0
    for layer in layers:
        r, d = layer.rot_int.copy(), layer.direct.copy()
        r[:, 0] += width
        r[:, 9] = np.where(r[:, 9] >= 0, r[:, 9] + width, -1)
        d[:, 0] += width
        keys, layer_width = layer.coefficients.shape[0] - 4, layer.coefficients.shape[1]
        rows.append([starts[0], keys, starts[1], layer_width, width])
        rot_int.append(r)
        direct.append(d)
        centers.append(layer.centers_mean)
        coefficients.append(layer.coefficients.reshape(-1))
        starts = [starts[0] + keys + 1, starts[1] + layer.coefficients.size]
        width += layer_width
    int_parts = [np.concatenate([np.zeros((0, 10), dtype=np.int64), *rot_int]),
                 np.concatenate([np.zeros((0, 2), dtype=np.int64), *direct]),
                 np.array(rows, dtype=np.int64).reshape(-1, _LAYER_COLS)]
    float_parts = [np.concatenate([np.zeros((0, 10)), *(la.rot_float for la in layers)]),
                   np.concatenate([np.zeros(0), *(la.scale for la in layers)]),
                   np.asarray(conversion, dtype=float),
                   np.concatenate([np.zeros((0, 3)), *centers]),
                   np.concatenate([np.zeros(0), *coefficients]),
                   np.array([la.reach for la in layers], dtype=float)]
    header = []
    start = _HEADER
    for part in int_parts:
        header += [start, part.size]
        start += part.size
    start = 0
    for part in float_parts:
        header += [start, part.size]
        start += part.size
    ints = np.concatenate([np.array(header, dtype=np.int64), *(p.reshape(-1) for p in int_parts)])
    floats = np.concatenate([p.reshape(-1) for p in float_parts])
    return ints, floats, 2 * conversion.shape[1] + _SCRATCH + width


def _kernel_samples() -> list:
    """(kernel, arguments of the types a run passes it) for each kernel whose compiling is
    worth announcing: the rig's tick and the kinematics the layers are built with."""
    f8, i8 = (lambda *shape: np.zeros(shape)), (lambda *shape: np.zeros(shape, dtype=np.int64))
    c = chain("zyx")
    ints, floats, size = _pack((), f8(2, 1))
    position = f8(1)
    position.setflags(write=False)
    return [(_tick, (f8(0, 3), ints, floats, f8(size), position, f8(3, 1), 0.0, f8(1), i8(1))),
            (solve, (c.kind, c.index, c.sign, c.third_sign, np.eye(3), f8(3), 0.0, f8(3),
                     f8(3), f8(3), f8(3, 3, 3)))]


#: What `prepare` prints before compiling: the one line a first run shows.
FIRST_RUN_LINE = ("spatialkey: compiling the tick math for this machine, once after an install "
                  "or upgrade (about 10 s; Ctrl-C stops it)")
UNCACHED_LINE = ("spatialkey: compiling the tick math (about 10 s; Ctrl-C stops it). No cache "
                 "folder is writable, so this happens on every run: set NUMBA_CACHE_DIR to a "
                 "folder you may write to")


def prepare(build, announce=None) -> None:
    """Run `build` (which compiles and warms the tick), first printing one line if that
    means compiling rather than loading the cache; in a worker thread, so Ctrl-C stops
    the wait within a tenth of a second however long the compiler takes."""
    if all(jit.is_ready(k, args) for k, args in _kernel_samples()):
        build()
        return
    line = UNCACHED_LINE if jit.cache_location(_tick) is None else FIRST_RUN_LINE
    (announce or (lambda text: print(text, file=sys.stderr, flush=True)))(line)
    jit.run_interruptibly(build)


def _hints(kset, j: int, spec, limits_deg, source: str | None) -> np.ndarray | None:
    """(keys, servos) taught angles of joint j for the tick to blend and choose its branch
    by: a key's `angles_deg` hint, else the angles the solver picks for it by itself (inside
    the limits, else nearest zero: what the key is performed as without hints). None when
    no key has a hint: nothing to blend."""
    name = kset.joints[j]
    if not any(name in k.angles_deg for k in kset.keys):
        return None
    rows = []
    for k in kset.keys:
        hint = k.angles_deg.get(name)
        if hint is None:
            rows.append(servo_angles_deg(spec.axes, k.rotations[j], limits_deg=limits_deg))
        elif len(hint) != len(spec.servos):
            raise KeyframeError(f"{source or 'a keyframe set'}: keyframe {k.name!r} has "
                                f"{len(hint)} angles_deg for joint {name!r}, whose chain "
                                f"{spec.axes!r} has {len(spec.servos)} servos; give one angle "
                                f"per servo, or remove the hint")
        else:
            rows.append(np.asarray(hint, dtype=float))
    return np.stack(rows)


def _reachable(axes: str, rotation) -> bool:
    """The chain's servos can turn it to `rotation` exactly (to 1e-12)."""
    angles = servo_angles_deg(axes, rotation)
    return bool(np.allclose(joint_rotation(axes, angles), rotation, rtol=0, atol=1e-12))


@kernel
def _tick(cursors, ints, floats, work, position, bounds, dt_s, new_position, command):
    """One tick of every layer (`_pack`'s tables) at cursors (S, 3). work: angles (N), the
    previous in and the new out (servos no layer covers keep theirs), then every servo's
    ticks, then scratch. Where new_position (N,) is not empty, then `safety.ramp` from
    position (N,) towards those ticks within bounds (3, N) over dt_s into new_position
    and command (`Ticker`). Returns −1, or the first layer whose cursor is not finite or
    further than its reach from its keys' mean on an axis, before anything is written
    (`TickMath._run` says which and why)."""
    # The sections as flat views (2D views compile a reshape each): row r, column c of a
    # table of C columns is at [C·r + c].
    layers = ints[ints[2 * _LAYERS]:ints[2 * _LAYERS] + ints[2 * _LAYERS + 1]]
    rot_int = ints[ints[2 * _ROT]:ints[2 * _ROT] + ints[2 * _ROT + 1]]
    direct = ints[ints[2 * _DIRECT]:ints[2 * _DIRECT] + ints[2 * _DIRECT + 1]]
    rot_float = floats[ints[2 * _ROT_F]:ints[2 * _ROT_F] + ints[2 * _ROT_F + 1]]
    scale = floats[ints[2 * _SCALE]:ints[2 * _SCALE] + ints[2 * _SCALE + 1]]
    conversion = floats[ints[2 * _CONVERSION]:ints[2 * _CONVERSION] + ints[2 * _CONVERSION + 1]]
    centers = floats[ints[2 * _CENTERS]:ints[2 * _CENTERS] + ints[2 * _CENTERS + 1]]
    reach = floats[ints[2 * _REACH]:ints[2 * _REACH] + ints[2 * _REACH + 1]]
    coefficients = floats[ints[2 * _COEF]:ints[2 * _COEF] + ints[2 * _COEF + 1]]
    n_layers, n_rot, n_direct = len(reach), len(rot_int) // 10, len(scale)
    n = len(conversion) // 2
    for s in range(n_layers):
        mean = 3 * (layers[_LAYER_COLS * s] + layers[_LAYER_COLS * s + 1])
        for a in range(3):
            if not abs(cursors[s, a] - centers[mean + a]) <= reach[s]:  # False for NaN too
                return s
    angles, ticks = work[:n], work[n:2 * n]
    rotation = work[2 * n:2 * n + 9].reshape((3, 3))
    scratch = work[2 * n + 9:2 * n + 41].reshape((8, 4))
    solver = work[2 * n + 41:2 * n + 68].reshape((3, 3, 3))
    ref = work[2 * n + 68:2 * n + 71]
    got = work[2 * n + 71:2 * n + 74]
    sign = work[2 * n + 74:2 * n + 77]
    low = work[2 * n + 77:2 * n + 80]
    high = work[2 * n + 80:2 * n + 83]
    blend = work[2 * n + _SCRATCH:]
    points = centers.reshape((len(centers) // 3, 3))
    for s in range(n_layers):
        row = _LAYER_COLS * s
        first, keys, start = layers[row], layers[row + 1], layers[row + 2]
        width, col = layers[row + 3], layers[row + 4]
        coef = coefficients[start:start + (keys + 4) * width].reshape((keys + 4, width))
        rbf_blend_into(cursors[s], points[first:first + keys], points[first + keys], coef,
                       blend[col:col + width])
    for k in range(n_rot):
        r = 10 * k  # the row of both rotation tables
        col = rot_int[r]
        hint = rot_int[r + 9]
        for i in range(3):
            s = rot_int[r + 5 + i]
            # The keys' blended hint where they have one, else the previous angle. A
            # non-finite previous angle (a broken tick) must not poison every later one.
            ref[i] = 0.0
            if s >= 0 and math.isfinite(angles[s]):
                ref[i] = math.radians(angles[s])
            if hint >= 0 and s >= 0 and math.isfinite(blend[hint + i]):
                ref[i] = math.radians(blend[hint + i])
        if rot_int[r + 8]:
            # A one-axis joint whose keys all turn about its axis blends to diag(1, r·R(φ))
            # in its frame (the weights sum to 1): the polar factor is R(φ), and the twist
            # `solve` reads off the blend itself is φ too. So its two blended sums
            # (`_CompiledSet`) give the angle at once: no polar factor, no chain to solve.
            got[0] = twist_angle(blend[col], blend[col + 1], ref[0], rot_float[r + 4],
                                 rot_float[r + 7])
        else:
            if not _polar_rotation(blend, col, rotation, scratch):
                _polar_rotation_jacobi(blend, col, rotation, scratch)
            for i in range(3):
                # Copied into views made once a tick: a view per argument per joint cost
                # more than the solve of a one-axis joint.
                sign[i], low[i], high[i] = (rot_float[r + i], rot_float[r + 4 + i],
                                            rot_float[r + 7 + i])
            # All C-contiguous, as `servo_angles_deg` passes them: one compiled `solve`.
            solve(rot_int[r + 1], rot_int[r + 2:r + 5], sign, rot_float[r + 3], rotation,
                  ref, SINGULAR_BAND, low, high, got, solver)
        for i in range(3):
            s = rot_int[r + 5 + i]
            if s >= 0:
                angles[s] = math.degrees(got[i])
    for d in range(n_direct):
        angles[direct[2 * d + 1]] = scale[d] * blend[direct[2 * d]]
    for i in range(n):
        ticks[i] = conversion[i] + conversion[n + i] * angles[i]
    if len(new_position):
        ramp(position, ticks, bounds[0], bounds[1], bounds[2], dt_s, new_position, command)
    return -1

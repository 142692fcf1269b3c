"""Joint rotations ⇄ servo angles for intrinsic 1-, 2- and 3-axis chains.

A joint with axes "zy" turns its first servo about z, then its second about the
*new* y: R = R_z(θ1) · R_y(θ2). Any chain of axis letters is first rotated into
a canonical frame (a signed permutation P with columns e1 = first axis,
e2 = second axis, e3 = e1 × e2, so R' = Pᵀ R P), where every chain is one of
"x", "xy", "xyz" or "xyx"; the solvers below work on those.

- 1 axis: the twist about the axis (swing-twist decomposition). It is also the
  rotation about that axis nearest to R.
- 2 axes: the nearest reachable rotation (in the geodesic and the Frobenius
  sense alike). R_x(θ1) R_y(θ2) has the quaternion c1c2 + s1c2·e1 + c1s2·e2 +
  s1s2·e3 (c, s of the half angles), so its dot product with the target's
  quaternion (w, x, y, z) is uᵀ M v with u = (c1, s1), v = (c2, s2) and
  M = [[w, y], [x, z]]. The maximum is M's top singular pair: u is the top
  eigenvector of M Mᵀ, which in matrix terms is θ1 = atan2(R'₂₁, R'₁₁) (R' takes
  e2 to where its column 1 points), and v ∝ Mᵀ u, which is θ2 = the twist of
  R_x(θ1)ᵀ R' about e2. Closed form, no iteration, exact for reachable rotations;
  the tests check it against a numerical minimiser.
- 3 axes: Euler angles (Tait–Bryan "zyx" or proper "xyx"). Both branches for θ1
  are tried, and for each the remaining two angles solve the 2-axis chain on
  R_a(θ1)ᵀ R exactly, so the result reproduces R even near gimbal lock. At gimbal
  lock only θ3 ± θ1 is determined; it is split evenly from the previous angles.

Which solution: of an angle's 2π-wraps, the one inside the servo's limits (a
servo's range is under one turn, so there is at most one), else the one nearest
a reference; of the two 3-axis branches, the one inside the limits, else the
one nearest the reference. The reference is the angles the keys were taught
at, blended like the pose (`driver.tickmath`, from each key's ``angles_deg``), else
the previous tick's angles. So a pose taught at (100°, 120°, 100°) on "zyx" is
performed so, not as the same rotation's (−80°, 60°, −80°); a motion inside the
limits gives smooth servo angles and nothing flips near gimbal lock; and a key
far from the previous pose is reached the way the servo can turn, not through
its stop. A 2-axis chain has a singularity of its own (the target takes the
second axis onto the first: every first angle is equally near), across which
the nearest solution jumps half a turn; near it the chain keeps to the
reference's side (`SINGULAR_BAND`). Limits are only used to choose;
`driver.safety` clamps.

`spatialkey.rotations.axes_rotation` builds rotations from angles (the teach direction:
scipy's `Rotation.from_euler`, in numpy). scipy's `Rotation.as_euler` is not used for the
inverse: it picks one fixed branch, sets θ3 = 0 at gimbal lock with a warning, has no
2-axis nearest solution, and costs tens of microseconds per call; the solvers here are
numba-compiled scalar code because they run for every joint on every live tick. How they
are compiled is chosen for the first run as much as for the tick (measured with a fresh cache,
`spatialkey bench --only startup`): `solve` and the scalar helpers `_near`,
`_pick` and `_outside` are compiled once each and called, not inlined
(numba's ``inline="always"`` re-types the callee at every call site: inlining
them all cost 3× the compile time for ~10 % of the tick); the helpers that take
array views (`_canon`, `_xy`, `_three`) are inlined into `solve`, where a
compiled call with views would cost more than the work. The rig's tick calls
this same compiled `solve`, so the Python path (`servo_angles_deg`) and the
kernel share one compilation.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from spatialkey.jit import kernel
from spatialkey.rotations import axes_rotation

TWIST, TWO_AXIS, TAIT_BRYAN, PROPER_EULER = 1, 2, 3, 4
#: |cos θ2| (Tait–Bryan) or |sin θ2| (proper) below this is gimbal lock. Exact locks
#: (cos(π/2) in floats is 6e-17) land here; the split then misses R by < 1e-12.
LOCK_EPS = 1e-13
#: A 2-axis chain near its singularity (the target takes the second axis to ±the first,
#: where every first angle is equally near) keeps to the reference's side while the other
#: solution is at most this much (rad, geodesic) further from the target, so a target
#: that passes close by it does not swing the first servo half a turn in one tick, nor
#: back and forth as the cursor trembles; past it the nearest solution is taken.
SINGULAR_BAND = math.radians(5.0)
#: An angle this close to a limit (rad) counts as inside it.
_LIMIT_EPS = 1e-9
_TAU = 2.0 * math.pi


@dataclass(frozen=True)
class Chain:
    """A precompiled axis chain: the canonical frame and which solver applies."""

    axes: str
    kind: int
    index: np.ndarray  # (3,) int: column i of P is sign[i] · unit vector index[i]
    sign: np.ndarray  # (3,) float
    third_sign: float  # Tait–Bryan: the canonical third angle is third_sign · θ3


@lru_cache(maxsize=64)
def chain(axes: str) -> Chain:
    """The compiled chain for `axes` (1–3 of x, y, z, consecutive letters differ)."""
    if not 1 <= len(axes) <= 3 or any(a not in "xyz" for a in axes) or any(
            a == b for a, b in itertools.pairwise(axes)):
        raise ValueError(f"axes {axes!r} must be 1 to 3 of x, y, z with consecutive letters "
                         f"different, e.g. 'zy' or 'zyx'")
    i = ["xyz".index(a) for a in axes]
    if len(i) == 1:
        index, sign, kind, third = [i[0], (i[0] + 1) % 3, (i[0] + 2) % 3], [1.0] * 3, TWIST, 1.0
    else:
        other = 3 - i[0] - i[1]
        cyclic = 1.0 if (i[1] - i[0]) % 3 == 1 else -1.0
        index, sign = [i[0], i[1], other], [1.0, 1.0, cyclic]
        if len(i) == 2:
            kind, third = TWO_AXIS, 1.0
        elif i[2] == i[0]:
            kind, third = PROPER_EULER, 1.0
        else:
            kind, third = TAIT_BRYAN, cyclic  # the third axis is ±e3
    return Chain(axes, kind, np.array(index, dtype=np.int64), np.array(sign), third)


def joint_rotation(axes: str, angles_deg) -> np.ndarray:
    """The joint rotation (3, 3) the chain's servos at `angles_deg` produce."""
    angles = np.asarray(angles_deg, dtype=float).reshape(-1)
    if len(angles) != len(axes):
        raise ValueError(f"chain {axes!r} needs {len(axes)} angles, got {len(angles)}")
    chain(axes)
    return axes_rotation(axes, angles)


def servo_angles_deg(axes: str, rotation, previous_deg=None, limits_deg=None,
                     hint_deg=None) -> np.ndarray:
    """Servo angles (n,) in degrees that turn the chain to (nearest) `rotation`:
    inside `limits_deg` ((low (n,), high (n,)), default none) where a solution is,
    else on the branch nearest `hint_deg` (the angles a key was taught at; NaN
    entries: none), else nearest `previous_deg` (default: all zero). With a
    reference given, a 2-axis chain near its singularity keeps to the reference's
    side (see `SINGULAR_BAND`); without one it is the nearest reachable rotation."""
    c = chain(axes)
    n = len(axes)
    r = np.array(rotation, dtype=float, order="C")
    if r.shape != (3, 3):
        raise ValueError(f"Expected a rotation of shape (3, 3), got {r.shape}")
    ref, lo, hi = np.zeros(3), np.full(3, -np.inf), np.full(3, np.inf)
    if previous_deg is not None:
        ref[:n] = np.radians(np.asarray(previous_deg, dtype=float).reshape(n))
    if hint_deg is not None:
        hint = np.radians(np.asarray(hint_deg, dtype=float).reshape(n))
        ref[:n] = np.where(np.isfinite(hint), hint, ref[:n])
    if limits_deg is not None:
        lo[:n], hi[:n] = np.radians(np.asarray(limits_deg, dtype=float).reshape(2, n))
    band = 0.0 if previous_deg is None and hint_deg is None else SINGULAR_BAND
    out = np.zeros(3)
    solve(c.kind, c.index, c.sign, c.third_sign, r, ref, band, lo, hi, out,
          np.empty((3, 3, 3)))
    return np.degrees(out[:n])


@kernel
def _near(angle, ref):
    """`angle` + k·2π nearest `ref`."""
    return angle + _TAU * math.floor((ref - angle) / _TAU + 0.5)


@kernel
def _pick(angle, ref, lo, hi):
    """`angle` + k·2π inside [lo, hi] if one is (a servo's range is under a turn, so
    at most one is), else the one nearest `ref`."""
    near = _near(angle, ref)
    if near < lo - _LIMIT_EPS:
        up = near + _TAU * math.ceil((lo - _LIMIT_EPS - near) / _TAU)
        return up if up <= hi + _LIMIT_EPS else near
    if near > hi + _LIMIT_EPS:
        down = near - _TAU * math.ceil((near - hi - _LIMIT_EPS) / _TAU)
        return down if down >= lo - _LIMIT_EPS else near
    return near


@kernel
def twist_angle(sin_part, cos_part, ref, lo, hi):
    """A one-axis chain's angle (rad) for the rotation m in its canonical frame, from
    sin_part = m₂₁ − m₁₂ and cos_part = m₁₁ + m₂₂ (the twist about e1), `_pick`ed: inside
    [lo, hi], else nearest ref. `solve`'s one-axis case; the rig's tick calls it on those
    two sums blended directly."""
    return _pick(math.atan2(sin_part, cos_part), ref, lo, hi)


@kernel
def _outside(angle, lo, hi):
    return max(0.0, lo - angle, angle - hi)


@kernel(inline="always")
def _canon(r, index, sign, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = sign[i] * sign[j] * r[index[i], index[j]]


@kernel(inline="always")
def _xy(m, p0, p1, lo0, hi0, lo1, hi1, band):
    """(θ1, θ2) of the rotation R_x(θ1) R_y(θ2) nearest to m; p (the reference), lo, hi
    per angle. With band > 0 the other solution, θ1 + π, is taken instead when it is
    within `band` (rad, geodesic) of the nearest and is inside the limits or nearer p."""
    # When m takes y to ±x every θ1 is equally near; keep the reference.
    t1 = p0 if m[2, 1] == 0.0 and m[1, 1] == 0.0 else math.atan2(m[2, 1], m[1, 1])
    c, s = math.cos(t1), math.sin(t1)
    # Twist about y of R_x(-θ1) m, of which only these entries are needed.
    n20 = c * m[2, 0] - s * m[1, 0]
    n22 = c * m[2, 2] - s * m[1, 2]
    a, b = _pick(t1, p0, lo0, hi0), _pick(math.atan2(m[0, 2] - n20, m[0, 0] + n22), p1, lo1, hi1)
    if band > 0.0:
        # tr(R(θ1, θ2)ᵀ m) = 1 + 2 cos(geodesic distance), for each branch's best θ2.
        n11 = c * m[1, 1] + s * m[2, 1]
        near = math.hypot(m[0, 2] - n20, m[0, 0] + n22) + n11
        other = math.hypot(m[0, 2] + n20, m[0, 0] - n22) - n11
        # d(geodesic)/d(trace) ≤ −1/2, so a trace gap over 2·band is a distance gap over
        # band: the common case, decided without the two arccosines.
        if near - other <= 2.0 * band and (
                math.acos(min(1.0, max(-1.0, 0.5 * (other - 1.0))))
                - math.acos(min(1.0, max(-1.0, 0.5 * (near - 1.0)))) <= band):
            a2 = _pick(t1 + math.pi, p0, lo0, hi0)
            b2 = _pick(math.atan2(m[0, 2] + n20, m[0, 0] - n22), p1, lo1, hi1)
            out1 = _outside(a, lo0, hi0) + _outside(b, lo1, hi1)
            out2 = _outside(a2, lo0, hi0) + _outside(b2, lo1, hi1)
            if out2 < out1 - _LIMIT_EPS or (
                    out2 <= out1 + _LIMIT_EPS
                    and (a2 - p0) ** 2 + (b2 - p1) ** 2 < (a - p0) ** 2 + (b - p1) ** 2):
                return a2, b2
    return a, b


_TB_REST = (np.array([1, 2, 0], dtype=np.int64), np.array([1.0, 1.0, 1.0]))  # "yz" → "xy"
_PROPER_REST = (np.array([1, 0, 2], dtype=np.int64), np.array([1.0, 1.0, -1.0]))  # "yx" → "xy"


@kernel(inline="always")
def _three(m, proper, p0, p1, p2, lo0, hi0, lo1, hi1, lo2, hi2, n, rest):
    """Euler angles of m for canonical "xyz" (proper=False) or "xyx"; n, rest: 3×3 scratch."""
    if proper:
        lock = math.hypot(m[1, 0], m[2, 0])  # |sin θ2|
        k = 1.0 if m[0, 0] > 0.0 else -1.0
        sigma = math.atan2(-m[1, 2], m[1, 1])  # θ3 + kθ1 at lock
        first = math.atan2(m[1, 0], -m[2, 0])
        rest_index, rest_sign = _PROPER_REST
    else:
        lock = math.hypot(m[1, 2], m[2, 2])  # |cos θ2|
        k = 1.0 if m[0, 2] > 0.0 else -1.0
        sigma = math.atan2(m[1, 0], m[1, 1])
        first = math.atan2(-m[1, 2], m[2, 2])
        rest_index, rest_sign = _TB_REST
    if lock < LOCK_EPS:
        e = _near(sigma - p2 - k * p0, 0.0)
        candidates = (p0 + 0.5 * k * e, p0 + 0.5 * k * e)
    else:
        candidates = (first, first + math.pi)
    best_outside, best_distance = np.inf, np.inf
    best = (0.0, 0.0, 0.0)
    for t1 in candidates:
        c, s = math.cos(t1), math.sin(t1)
        for j in range(3):  # n = R_x(-θ1) m
            n[0, j] = m[0, j]
            n[1, j] = c * m[1, j] + s * m[2, j]
            n[2, j] = c * m[2, j] - s * m[1, j]
        _canon(n, rest_index, rest_sign, rest)
        a = _pick(t1, p0, lo0, hi0)
        b, d = _xy(rest, p1, p2, lo1, hi1, lo2, hi2, 0.0)  # rest is reachable: one branch
        # Inside the limits first, then nearest the previous angles.
        outside = _outside(a, lo0, hi0) + _outside(b, lo1, hi1) + _outside(d, lo2, hi2)
        distance = (a - p0) ** 2 + (b - p1) ** 2 + (d - p2) ** 2
        if outside < best_outside - _LIMIT_EPS or (
                outside <= best_outside + _LIMIT_EPS and distance < best_distance):
            best_outside, best_distance = outside, distance
            best = (a, b, d)
    return best


@kernel
def solve(kind, index, sign, third_sign, r, prev, band, lo, hi, out, work):
    """out[:n] ← servo angles (rad) of chain (kind, index, sign, third_sign) for
    rotation r (3, 3): inside [lo, hi] (3,) where possible, else nearest prev (3,), the
    reference (the previous tick's angles, or the keys' blended hint); `band` (rad) is
    the 2-axis chain's hysteresis at its singularity (0: none). `work` is (3, 3, 3)
    scratch, so a caller looping over joints allocates nothing. The live loop's entry
    point."""
    m = work[0]
    _canon(r, index, sign, m)
    if kind == TWIST:
        out[0] = twist_angle(m[2, 1] - m[1, 2], m[1, 1] + m[2, 2], prev[0], lo[0], hi[0])
    elif kind == TWO_AXIS:
        out[0], out[1] = _xy(m, prev[0], prev[1], lo[0], hi[0], lo[1], hi[1], band)
    else:
        # The canonical third angle is third_sign · θ3: flip its previous value and limits.
        t = third_sign
        a, b, d = _three(m, kind == PROPER_EULER, prev[0], prev[1], t * prev[2],
                         lo[0], hi[0], lo[1], hi[1], min(t * lo[2], t * hi[2]),
                         max(t * lo[2], t * hi[2]), work[1], work[2])
        out[0], out[1], out[2] = a, b, t * d

"""Rotations: orthonormalising blended matrices, and quaternion ⇄ matrix.

A blend of rotation matrices is not a rotation; this module owns turning it
back into one, batched over any leading axes:

- ``"polar"`` (default): the nearest rotation in the Frobenius norm, the
  orthogonal polar factor with det +1 (SVD, smallest singular direction flipped
  when the blend's determinant is negative). Well defined for every input.
- ``"paper"``: iterative cross-product refinement, our reading of the paper's
  orthonormalisation: each column is averaged with the cross product of the
  other two and normalised, all three at once, repeated until no entry moves
  more than `PAPER_TOL`. Converges to a rotation near, but not at, the
  nearest one.
- ``"gram-schmidt"``: what the seed used (Unity ``Vector3.OrthoNormalize``):
  column x normalised, y made orthogonal to it, z = x × y. Biased towards the
  first column.

How far they land from the nearest rotation, measured on blends of three
rotations scattered up to S degrees about a random one, with random convex
weights (2000 blends each; `tests/spatialkey/test_rotations.py` checks the
30° row). Frobenius distance, median / max, and the largest angle between the
result and the nearest rotation:

    S      "paper"                       "gram-schmidt"
    10°    5e-7 / 2e-5   (0.001°)        1e-3 / 9e-3   (0.4°)
    30°    4e-5 / 2e-3   (0.07°)         1e-2 / 8e-2   (3.2°)
    60°    6e-4 / 3e-2   (1.1°)          4e-2 / 0.37   (15°)
    120°   1e-2 / 1.1    (45°)           0.18 / 1.7    (71°)

On blends of keys drawn at random from all of SO(3) (`spatialkey bench --only
core`: 32 keys, 20 joints) the medians are 0.09 ("paper") and 0.53
("gram-schmidt").

Every method returns a rotation (RᵀR = I and det +1 to 1e-12) for every finite
matrix, and refuses a non-finite one (ValueError naming it). "paper" and
"gram-schmidt" are undefined on some blends — a zero column (half way between
two keys 180° apart the blend is diag(0, 0, 1)), two parallel columns, and for
"paper" any reflection, where each column's cross product points against it
and their sum vanishes (diag(1, 1, −0.5) gave NaN). Such a matrix, and any on
which the method does not end at a rotation, gets the polar factor instead:
the rotation nearest to it, which is defined for every matrix. Each matrix is
scaled to unit largest entry first, so no entry size overflows.

Quaternions are scalar-last (x, y, z, w), converted as
`scipy.spatial.transform.Rotation` converts them (the same formulas, in the same
order: `tests/spatialkey/test_rotations.py` compares them), in numpy: importing
scipy's `Rotation` costs a live run a tenth of a second of CPU for a few
multiplications. `axes_rotation` is the rotation of intrinsic turns about named
axes (`Rotation.from_euler` with upper-case axes).
"""

from __future__ import annotations

import math

import numpy as np

METHODS = ("polar", "paper", "gram-schmidt")
#: The paper's refinement stops when no column moves more than this, or after this many rounds.
PAPER_TOL = 1e-14
PAPER_MAX_ROUNDS = 200
#: What every method's result is checked against: max |RᵀR − I| and |det R − 1|.
ROTATION_ATOL = 1e-12


def _as_matrices(m) -> np.ndarray:
    a = np.asarray(m, dtype=float)
    if a.ndim < 2 or a.shape[-2:] != (3, 3):
        raise ValueError(f"Expected matrices of shape (..., 3, 3), got {a.shape}.")
    return a


def _check_finite(a: np.ndarray) -> None:
    ok = np.isfinite(a).all(axis=(-2, -1))
    if not ok.all():
        bad = np.unravel_index(int(np.argmin(ok.reshape(-1))), ok.shape)
        where = f"matrix {list(map(int, bad))} " if bad else "the matrix "
        raise ValueError(f"{where}is not finite ({a[bad].tolist()}); only finite matrices "
                         f"can be turned into rotations")


#: Entries below this fraction of their matrix's largest are zero to working precision;
#: kept, they are subnormal after scaling and LAPACK's det divides by zero on them.
_NEGLIGIBLE = 1e-200


def _unit_scaled(a: np.ndarray) -> np.ndarray:
    """Each matrix divided by its largest |entry| (zero matrices left alone), negligible
    entries zeroed."""
    top = np.abs(a).max(axis=(-2, -1), keepdims=True)
    out = a / np.where(top > 0, top, 1.0)
    out[np.abs(out) < _NEGLIGIBLE] = 0.0
    return out


def _det3(a: np.ndarray) -> np.ndarray:
    """det of each 3×3 matrix of a (..., 3, 3) by the triple product x · (y × z) of its columns.

    Not `np.linalg.det`: its LU raises a spurious divide-by-zero flag on entries near the
    underflow threshold (a rotation with a 1e-160 entry), an error under the suite's
    filterwarnings, though the value it returns is right."""
    return np.einsum("...i,...i->...", a[..., :, 0], np.cross(a[..., :, 1], a[..., :, 2]))


def nearest_rotation(m) -> np.ndarray:
    """The rotation nearest to each 3×3 matrix of m (..., 3, 3) in the Frobenius norm."""
    a = _as_matrices(m)
    _check_finite(a)
    size = np.abs(a)
    top = size.max() if a.size else 1.0
    # Squares of the entries would under- or overflow, or some are negligible: scale.
    if not 1e-150 < top < 1e150 or np.any((size > 0) & (size < 1e-150 * top)):
        a = _unit_scaled(a)
    u, _, vt = np.linalg.svd(a)
    # Flip the direction of the smallest singular value when U·Vᵀ is a reflection.
    sign = np.sign(_det3(u @ vt))
    u = u.copy()
    u[..., :, 2] *= sign[..., None]
    return u @ vt


def _normalise_columns(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(columns scaled to unit length, which matrices had a zero column)."""
    norm = np.linalg.norm(a, axis=-2, keepdims=True)
    zero = ~(norm > 0).all(axis=(-2, -1))
    return a / np.where(norm > 0, norm, 1.0), zero


def _paper(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the refined matrices (k, 3, 3), which of them the refinement could not handle)."""
    r, failed = _normalise_columns(a)
    # Each matrix stops on its own: one slow matrix must not keep refining the others (it
    # would not change them, but the test over the batch let a NaN stop none or all).
    active = np.flatnonzero(~failed)
    for _ in range(PAPER_MAX_ROUNDS):
        if not active.size:
            break
        cur = r[active]
        x, y, z = cur[..., :, 0], cur[..., :, 1], cur[..., :, 2]
        crossed = np.stack([np.cross(y, z), np.cross(z, x), np.cross(x, y)], axis=-1)
        new, vanished = _normalise_columns(cur + crossed)
        moved = np.abs(new - cur).max(axis=(-2, -1))
        r[active] = new
        failed[active[vanished]] = True
        active = active[~vanished & (moved >= PAPER_TOL)]
    return r, failed


def _gram_schmidt(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, zero_x = _normalise_columns(a[..., :, :1])
    y = a[..., :, 1:2] - np.sum(a[..., :, 1:2] * x, axis=-2, keepdims=True) * x
    y, zero_y = _normalise_columns(y)
    x, y = x[..., 0], y[..., 0]
    return np.stack([x, y, np.cross(x, y)], axis=-1), zero_x | zero_y


def orthonormalize(m, method: str = "polar") -> np.ndarray:
    """Turn each 3×3 blend in m (..., 3, 3) into a rotation by the named method.

    Always a rotation (to 1e-12): where "paper" or "gram-schmidt" is undefined or does not
    end at one, that matrix gets the polar factor (see the module docstring)."""
    if method == "polar":
        return nearest_rotation(m)
    if method not in METHODS:
        raise ValueError(f"unknown orthonormalisation method {method!r}; choose from "
                         f"{', '.join(METHODS)}")
    a = _as_matrices(m)
    _check_finite(a)
    flat = _unit_scaled(a.reshape(-1, 3, 3))
    out, failed = (_paper if method == "paper" else _gram_schmidt)(flat.copy())
    failed |= ~(rotation_error(out) <= ROTATION_ATOL)
    if failed.any():
        out[failed] = nearest_rotation(flat[failed])
    return out.reshape(a.shape)


def rotation_error(m) -> np.ndarray:
    """max |RᵀR − I| and |det R − 1| per matrix: 0 for an exact rotation."""
    a = _as_matrices(m)
    gram = np.swapaxes(a, -1, -2) @ a
    off = np.max(np.abs(gram - np.eye(3)), axis=(-2, -1))
    return np.maximum(off, np.abs(_det3(a) - 1.0))


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (k, 3, 3) from unit quaternions (k, 4), scalar last."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.stack([x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw),
                     2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw),
                     2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2],
                    axis=-1).reshape(-1, 3, 3)


def _normalised(q: np.ndarray) -> np.ndarray:
    """Quaternions (k, 4) scaled to unit length."""
    return q / np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2]
                       + q[:, 3] * q[:, 3])[:, None]


def quat_xyzw_to_matrix(q) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4), scalar last; normalised first."""
    a = np.asarray(q, dtype=float)
    if a.ndim < 1 or a.shape[-1] != 4:
        raise ValueError(f"Expected quaternions of shape (..., 4), got {a.shape}.")
    norm = np.linalg.norm(a, axis=-1)
    if np.any(~np.isfinite(norm)) or np.any(norm == 0):
        raise ValueError("quaternions must be finite and non-zero")
    return _quat_to_matrix(_normalised(a.reshape(-1, 4))).reshape(*a.shape[:-1], 3, 3)


def matrix_to_quat_xyzw(m) -> np.ndarray:
    """Unit quaternions (..., 4), scalar last with w ≥ 0, from rotation matrices (..., 3, 3).

    A matrix that is not orthogonal (to 1e-12) is taken as its nearest orthogonal one
    first; one with det ≤ 0 is refused (ValueError)."""
    a = _as_matrices(m)
    flat = np.array(a.reshape(-1, 3, 3))
    det = np.linalg.det(flat) if len(flat) else np.ones(0)
    if np.any(det <= 0):
        bad = int(np.flatnonzero(det <= 0)[0])
        raise ValueError(f"Non-positive determinant (left-handed or null coordinate frame) in "
                         f"rotation matrix {bad}: {flat[bad].tolist()}.")
    gram = flat @ np.swapaxes(flat, -1, -2)
    skew = ~np.all(np.isclose(gram, np.eye(3), atol=1e-12), axis=(-2, -1))
    if skew.any():
        u, _, vt = np.linalg.svd(flat[skew])
        flat[skew] = u @ vt
    # Markley's method: from the largest of the diagonal and the trace, so nothing cancels.
    trace = flat[:, 0, 0] + flat[:, 1, 1] + flat[:, 2, 2]
    choice = np.argmax(np.stack([flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2], trace], -1), -1)
    q = np.empty((len(flat), 4))
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        at = choice == i
        r = flat[at]
        q[at, i] = 1 - trace[at] + 2 * r[:, i, i]
        q[at, j] = r[:, j, i] + r[:, i, j]
        q[at, k] = r[:, k, i] + r[:, i, k]
        q[at, 3] = r[:, k, j] - r[:, j, k]
    at = choice == 3
    r = flat[at]
    q[at, 0] = r[:, 2, 1] - r[:, 1, 2]
    q[at, 1] = r[:, 0, 2] - r[:, 2, 0]
    q[at, 2] = r[:, 1, 0] - r[:, 0, 1]
    q[at, 3] = 1 + trace[at]
    q = _normalised(q)
    # Canonical: w ≥ 0, and on w = 0 the first non-zero of x, y, z positive.
    flip = q[:, 3] < 0
    tied = q[:, 3] == 0
    for c in range(3):
        flip |= tied & (q[:, c] < 0)
        tied &= q[:, c] == 0
    q[flip] = -q[flip]
    return q.reshape(*a.shape[:-2], 4)


def axes_rotation(axes: str, angles_deg) -> np.ndarray:
    """The rotation (3, 3) of turns by `angles_deg` about `axes` ("x", "y", "z"; 1 to 3,
    consecutive letters different), each about the axis as the turns before left it
    (intrinsic: R = R_a1 · R_a2 · R_a3), composed as quaternions."""
    angles = [math.radians(float(a)) for a in np.asarray(angles_deg, dtype=float).reshape(-1)]
    if not 1 <= len(axes) <= 3 or set(axes) - set("xyz"):
        raise ValueError(f"axes {axes!r} must be 1 to 3 of x, y, z")
    if len(angles) != len(axes):
        raise ValueError(f"{len(axes)} axes {axes!r} take {len(axes)} angles, got {len(angles)}")
    q = None
    for axis, angle in zip(axes, angles, strict=True):
        e = [0.0, 0.0, 0.0, math.cos(angle / 2)]
        e["xyz".index(axis)] = math.sin(angle / 2)
        if q is None:
            q = e
            continue
        cross = (q[1] * e[2] - q[2] * e[1], q[2] * e[0] - q[0] * e[2],
                 q[0] * e[1] - q[1] * e[0])
        q = [q[3] * e[0] + e[3] * q[0] + cross[0], q[3] * e[1] + e[3] * q[1] + cross[1],
             q[3] * e[2] + e[3] * q[2] + cross[2],
             q[3] * e[3] - q[0] * e[0] - q[1] * e[1] - q[2] * e[2]]
    return _quat_to_matrix(np.array([q]))[0]

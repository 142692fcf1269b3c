"""The live loop's fast path: one cursor → J rotations and the root, compiled with numba.

`Evaluator` runs the same math as `KeyframeSet.pose_at(..., compiled=False)`
(the numpy reference the tests compare it against, to 1e-12): the key
distances, one mat-vec with the fitted coefficient matrix, then the nearest
rotation of each joint's blend. It refuses what the reference refuses, with
the same message naming the cursor: a cursor not finite, or more than
`spatialkey.rbf.REACH_RATIO` layout sizes from the keys. `pose_at` itself
takes this path once the kernel is loaded in the process.

The nearest rotation uses the quaternion form of the problem (Horn 1987;
Higham & Noferini 2016 for the 3×3 polar decomposition): the rotation R(q)
maximising tr(Rᵀ A) has for q the eigenvector of the largest eigenvalue λ₁ of
a symmetric 4×4 matrix K(A). λ₁ is the largest root of the characteristic
quartic λ⁴ − 2λ² − 8 det(A) λ + det(K) (A scaled to unit Frobenius norm),
found by Newton's method from the upper bound √3, which converges
monotonically; q is a column of the adjugate of K − λ₁I. That is a few
hundred flops with no branches on the sign of det A (the quaternion is always
a proper rotation), where a LAPACK SVD per joint would cost more than the rest
of the tick. When λ₁ is nearly double — the blend is near rank one, or
reflected with its two smaller singular values nearly equal, which is exactly
when the nearest rotation itself is ill-conditioned — that joint falls back to
the reference's own SVD path (`spatialkey.rotations.nearest_rotation`).
"""

from __future__ import annotations

import numpy as np

from spatialkey.errors import KeyframeError
from spatialkey.jit import kernel
from spatialkey.rbf import beyond_reach
from spatialkey.rotations import nearest_rotation

#: Below this |adj(K − λ₁I)| (≈ the eigen-gap λ₁ − λ₂ for unit-norm A) the SVD path is used.
DEGENERATE_GAP = 1e-2
_MAX_NEWTON = 60


@kernel
def _det3(a, b, c, d, e, f, g, h, i):
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


@kernel(inline="always")
def _cofactor(n, row, col):
    # The other three rows (columns) of 0..3, in order: i + (row <= i) for i = 0, 1, 2.
    r0, r1, r2 = int(row <= 0), 1 + int(row <= 1), 2 + int(row <= 2)
    c0, c1, c2 = int(col <= 0), 1 + int(col <= 1), 2 + int(col <= 2)
    minor = _det3(n[r0, c0], n[r0, c1], n[r0, c2], n[r1, c0], n[r1, c1], n[r1, c2],
                  n[r2, c0], n[r2, c1], n[r2, c2])
    return -minor if (row + col) % 2 else minor


@kernel(inline="always")
def _fill_k(b, o, n):
    """n[:4, :4] ← K(m) for m = b[o:o + 9] (row-major) scaled to unit Frobenius norm;
    returns det m, or NaN when m is zero or not finite."""
    sq = 0.0
    for i in range(9):
        sq += b[o + i] * b[o + i]
    if not (sq > 0.0 and sq < np.inf):
        return np.nan
    inv = 1.0 / np.sqrt(sq)
    m00, m01, m02 = b[o] * inv, b[o + 1] * inv, b[o + 2] * inv
    m10, m11, m12 = b[o + 3] * inv, b[o + 4] * inv, b[o + 5] * inv
    m20, m21, m22 = b[o + 6] * inv, b[o + 7] * inv, b[o + 8] * inv
    # K(m): qᵀKq = tr(R(q)ᵀ m) for unit q = (w, x, y, z).
    n[0, 0] = m00 + m11 + m22
    n[1, 1] = m00 - m11 - m22
    n[2, 2] = m11 - m00 - m22
    n[3, 3] = m22 - m00 - m11
    n[0, 1] = n[1, 0] = m21 - m12
    n[0, 2] = n[2, 0] = m02 - m20
    n[0, 3] = n[3, 0] = m10 - m01
    n[1, 2] = n[2, 1] = m01 + m10
    n[1, 3] = n[3, 1] = m02 + m20
    n[2, 3] = n[3, 2] = m12 + m21
    return _det3(m00, m01, m02, m10, m11, m12, m20, m21, m22)


@kernel(inline="always")
def _write_rotation(w, x, y, z, out):
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - w * z)
    out[0, 2] = 2.0 * (x * z + w * y)
    out[1, 0] = 2.0 * (x * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - w * x)
    out[2, 0] = 2.0 * (x * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * x)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@kernel
def _polar_rotation(b, o, out, n):
    """out ← the rotation nearest to the 3×3 matrix b[o:o + 9] (row-major), and True;
    n is (4, 4) scratch or larger.

    Returns False, leaving out alone, when the blend is degenerate (see the module docstring).
    """
    det_m = _fill_k(b, o, n)
    if not np.isfinite(det_m):
        return False
    det_k = 0.0
    for c in range(4):
        det_k += n[0, c] * _cofactor(n, 0, c)
    c1 = -8.0 * det_m
    lam = np.sqrt(3.0)  # λ₁ = σ₁ + σ₂ ± σ₃ ≤ √3 for unit Frobenius norm
    converged = False
    for _ in range(_MAX_NEWTON):
        value = ((lam * lam - 2.0) * lam + c1) * lam + det_k
        slope = (4.0 * lam * lam - 4.0) * lam + c1
        if not slope > 0.0:
            break
        step = value / slope
        lam -= step
        if abs(step) <= 1e-15 * lam:
            converged = True
            break
    if not converged:
        return False
    for i in range(4):
        n[i, i] -= lam
    # adj(K − λ₁I) = (Π of the other eigen-gaps) · q qᵀ: take its largest column.
    best, k = 0.0, 0
    for i in range(4):
        c = abs(_cofactor(n, i, i))
        if c > best:
            best, k = c, i
    if not best > DEGENERATE_GAP:
        return False
    # Newton leaves λ₁ off by ~ε/gap and q by ~ε/gap²; the Rayleigh quotient of q has that
    # error squared, so one more adjugate column brings q to ~ε/gap, as good as an SVD.
    w = x = y = z = 0.0
    for again in range(2):
        if again:
            shift = (n[0, 0] * w * w + n[1, 1] * x * x + n[2, 2] * y * y + n[3, 3] * z * z
                     + 2.0 * (n[0, 1] * w * x + n[0, 2] * w * y + n[0, 3] * w * z
                              + n[1, 2] * x * y + n[1, 3] * x * z + n[2, 3] * y * z))
            for i in range(4):
                n[i, i] -= shift
        q0 = _cofactor(n, k, 0)
        q1 = _cofactor(n, k, 1)
        q2 = _cofactor(n, k, 2)
        q3 = _cofactor(n, k, 3)
        s = 1.0 / np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        w, x, y, z = q0 * s, q1 * s, q2 * s, q3 * s
    _write_rotation(w, x, y, z, out)
    return True


@kernel
def _polar_rotation_jacobi(b, o, out, n):
    """out ← the rotation nearest to b[o:o + 9] by the cyclic Jacobi eigen-decomposition of
    the same K(m) (n: (8, 4) scratch, rows 4..7 the eigenvectors). For the blends
    `_polar_rotation` gives up on: a Jacobi sweep is exact for repeated eigenvalues and
    as accurate as an SVD near them, and compiles in a fraction of numba's LAPACK glue.
    A zero or non-finite blend leaves out alone."""
    if not np.isfinite(_fill_k(b, o, n)):
        return
    for i in range(4):
        for j in range(4):
            n[4 + i, j] = 1.0 if i == j else 0.0
    for _ in range(32):
        off = 0.0
        for p in range(3):
            for q in range(p + 1, 4):
                off += n[p, q] * n[p, q]
        if off < 1e-36:
            break
        for p in range(3):
            for q in range(p + 1, 4):
                apq = n[p, q]
                if apq == 0.0:
                    continue
                theta = (n[q, q] - n[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for r in range(4):  # K ← Jᵀ K J, V ← V J, J the (p, q) plane rotation
                    kp, kq = n[r, p], n[r, q]
                    n[r, p], n[r, q] = c * kp - s * kq, s * kp + c * kq
                for r in range(4):
                    kp, kq = n[p, r], n[q, r]
                    n[p, r], n[q, r] = c * kp - s * kq, s * kp + c * kq
                for r in range(4):
                    vp, vq = n[4 + r, p], n[4 + r, q]
                    n[4 + r, p], n[4 + r, q] = c * vp - s * vq, s * vp + c * vq
    k = 0
    for i in range(1, 4):
        if n[i, i] > n[k, k]:
            k = i
    w, x, y, z = n[4, k], n[5, k], n[6, k], n[7, k]
    s = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
    _write_rotation(w * s, x * s, y * s, z * s, out)


@kernel(inline="always")
def rbf_blend(cursor, centers, mean, coefficients):
    """[|x − c_k| ..., 1, x − mean] @ coefficients (m,) for one cursor (3,): a fitted φ(r) = r
    RBF (`spatialkey.rbf.Fitted`'s arrays) at x, in a new array (`rbf_blend_into`)."""
    blend = np.empty(coefficients.shape[1])
    rbf_blend_into(cursor, centers, mean, coefficients, blend)
    return blend


@kernel(inline="always")
def rbf_blend_into(cursor, centers, mean, coefficients, blend):
    """blend (m,) ← `rbf_blend`'s values, written out to avoid temporaries. Compiled
    callers share it: the set's evaluator here, the rig's tick in `driver.tickmath` (which
    blends into its own buffer, so a tick allocates nothing)."""
    n = centers.shape[0]
    m = coefficients.shape[1]
    for c in range(m):
        blend[c] = coefficients[n, c]
    for k in range(n + 3):
        if k < n:
            f = np.sqrt((cursor[0] - centers[k, 0]) ** 2 + (cursor[1] - centers[k, 1]) ** 2
                        + (cursor[2] - centers[k, 2]) ** 2)
            row = k
        else:
            f = cursor[k - n] - mean[k - n]
            row = k + 1
        for c in range(m):
            blend[c] += f * coefficients[row, c]


@kernel
def _evaluate(cursor, centers, mean, coefficients, reach, degenerate):
    """(rotations (J, 3, 3), root (3,), how many joints are left for the SVD) at cursor;
    degenerate (J,) ← which those are (the raw blend is in their place). A cursor that is
    not finite or further than `reach` from mean (max norm) gives -1 (the caller says
    which): the same refusal as `KeyframeSet.pose_at`, where squared distances overflow."""
    n_joints = degenerate.shape[0]
    rotations = np.empty((n_joints, 3, 3))
    root = np.empty(3)
    for axis in range(3):
        if not abs(cursor[axis] - mean[axis]) <= reach:  # also False for NaN
            return rotations, root, -1
    blend = rbf_blend(cursor, centers, mean, coefficients)
    n_degenerate = 0
    scratch = np.empty((4, 4))
    for j in range(n_joints):
        degenerate[j] = not _polar_rotation(blend, 9 * j, rotations[j], scratch)
        if degenerate[j]:
            for i in range(9):
                rotations[j, i // 3, i % 3] = blend[9 * j + i]
            n_degenerate += 1
    for i in range(3):
        root[i] = blend[9 * n_joints + i]
    return rotations, root, n_degenerate


def nearest_rotation_fast(m) -> np.ndarray:
    """The compiled nearest rotation of m (..., 3, 3), for testing against the SVD path."""
    a = np.array(m, dtype=float)  # a private C-contiguous copy: one compiled signature
    flat = a.reshape(-1, 9)
    out = np.empty((len(flat), 3, 3))
    scratch = np.empty((4, 4))
    for i in range(len(flat)):
        if not _polar_rotation(flat[i], 0, out[i], scratch):
            out[i] = nearest_rotation(flat[i].reshape(3, 3))
    return out.reshape(a.shape)


class Evaluator:
    """A compiled `cursor -> (rotations (J, 3, 3), root (3,))` for one fitted key set.

    Every array the kernel sees is the evaluator's own (C-contiguous, writable float64):
    the cursor is copied into a buffer, so a list, a float32, strided or read-only
    cursor runs the one compiled signature instead of compiling another mid-run.
    """

    def __init__(self, joints: tuple[str, ...], fitted):
        if fitted.centers.shape[1] != 3:
            raise ValueError(f"Expected 3D key cursors, got {fitted.centers.shape[1]}D.")
        self.joints = tuple(joints)
        self._centers = own_array(fitted.centers)
        self._mean = own_array(fitted.mean)
        self._coefficients = own_array(fitted.coefficients)
        self._reach = float(fitted.reach)
        self._cursor = np.zeros(3)
        self._degenerate = np.zeros(len(self.joints), dtype=np.bool_)
        self(self._mean)  # compile (or load the cache) now, not on the first live tick

    def __call__(self, cursor) -> tuple[np.ndarray, np.ndarray]:
        """(rotations (J, 3, 3), root (3,)) at cursor (3,): new arrays, the caller's to keep.
        Refuses (`KeyframeError`, naming the cursor) what `KeyframeSet.pose_at` refuses."""
        if np.shape(cursor) != (3,):
            raise KeyframeError(f"Expected a finite cursor of shape (3,), got shape "
                                f"{np.shape(cursor)}.")
        self._cursor[...] = cursor
        rotations, root, n_degenerate = _evaluate(
            self._cursor, self._centers, self._mean, self._coefficients, self._reach,
            self._degenerate)
        if n_degenerate:  # an int: cheaper to test than the mask, on every tick
            if n_degenerate < 0:
                raise KeyframeError(self._refusal(self._cursor))
            mask = self._degenerate
            rotations[mask] = nearest_rotation(rotations[mask])
        return rotations, root

    def unshared(self, cursor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As calling it, for a finite float cursor (3,), with buffers of this call's own:
        safe to share one evaluator between threads (`KeyframeSet.pose_at` does)."""
        degenerate = np.zeros(len(self.joints), dtype=np.bool_)
        rotations, root, n_degenerate = _evaluate(
            np.array(cursor, dtype=float), self._centers, self._mean, self._coefficients,
            self._reach, degenerate)
        if n_degenerate:
            if n_degenerate < 0:
                raise KeyframeError(self._refusal(cursor))
            rotations[degenerate] = nearest_rotation(rotations[degenerate])
        return rotations, root

    def _refusal(self, cursor) -> str:
        cursor = np.array(cursor, dtype=float)
        if not np.all(np.isfinite(cursor)):
            return f"cursor {cursor.tolist()} is not finite; pass numbers"
        return beyond_reach("cursor", cursor, self._reach)


def is_loaded() -> bool:
    """The evaluator's kernel is compiled or loaded in this process (`Evaluator` calls it
    with one signature only), so a new evaluator costs no compiling."""
    return bool(_evaluate.overloads)


def own_array(a, dtype=float) -> np.ndarray:
    """A private C-contiguous, writable copy of `a`: the one array type compiled for."""
    return np.array(a, dtype=dtype, order="C", copy=True)

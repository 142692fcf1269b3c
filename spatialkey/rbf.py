"""The paper's radial basis function interpolator, robust on degenerate layouts.

f(x) = Σ_j d_j |x − c_j| + p(x), with p of degree one (Igarashi, Moscovich &
Hughes 2005, after Turk & O'Brien). This module owns the fit (one solve of the
layout's system for all value columns together), evaluation
at one point or many, the cardinal weights, and the layout checks (rank,
closest pair, condition number).

Why not `scipy.interpolate.RBFInterpolator(kernel="linear", degree=1)`: it
takes the polynomial over all d coordinates, so its system is singular for
1–3 keys and for any collinear or coplanar layout — the normal case when a
performer sets a few keys. Here the polynomial is written in the layout's own
principal frame (keys centred, directions from an SVD, everything in units of
the layout's size, so nothing depends on the origin, the axes or the units),
and each direction the keys barely spread along gets a penalty on its
gradient: the system is

    [ A   P ] [d]   [v]        A = |c_i − c_j|, P = [1, principal coordinates]
    [ Pᵀ  Λ ] [c] = [0]        Λ = diag(penalty of each direction) ≥ 0.

The first block row is untouched, so every key is reproduced exactly, however
flat the layout. Λ = 0 on layouts whose thinnest spread is at least
`FLAT_SPREAD` of the widest: there this is exactly scipy's interpolant (the
tests check it). Below that the penalty fades in smoothly (C¹ in the spreads,
a function of the layout's covariance, so also continuous where two spreads
cross and the SVD's directions jump), and on an exactly flat layout that
direction's column is zero and its coefficient decouples: the polynomial on
the span, as before. A key dragged across a flat layout therefore moves the
pose continuously; a hard cut-off (the old "spread below 1e-3 drops out")
turned a joint by 85° for a key moved 4e-12 across it (a square of keys and
its centre, `tests/spatialkey/test_keyframes.py`). With Λ ≥ 0 the system is
regular for every layout of distinct keys (φ(r) = r is conditionally negative
definite: a null vector would need dᵀAd = cᵀΛc ≥ 0 with Σd = 0, so d = 0,
then c = 0). Why this form and not a blend of two fits: a blend of the full
and the reduced fit is continuous only where the reduced fit's directions are,
and those jump where two small spreads cross.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Keys closer than this fraction of the layout's diameter count as one place.
DUPLICATE_RTOL = 1e-6
#: Principal spreads below this fraction of the largest are reported as outside the span
#: (`rank`, `spatialkey keys`): keys taught by hand on a plane are never exactly on it.
#: Reporting only: the fit itself has no cut-off (see `FLAT_SPREAD`).
RANK_RTOL = 1e-3
#: A principal spread below this fraction of the largest gets a penalty on the polynomial's
#: gradient along it, fading in smoothly from 0 here to full at 0 (keys exactly flat). At or
#: above it the fit is scipy's. 0.1 with `FLAT_PENALTY` 3 keeps the pose's sensitivity to a
#: key dragged through the plane of the others within ~5–20× of what it is on a well-spread
#: layout (sweeps of one key's offset, as in `tests/spatialkey/test_rbf.py`); a narrower
#: fade is steeper (0.03: ~100–500×), and so is a weaker penalty off the plane (1: ~3×).
FLAT_SPREAD = 0.1
#: The full penalty, in units of (`FLAT_SPREAD` · the largest spread)²: the penalty weighs
#: against the spread² along the direction, so this sets where in the fade it takes over.
FLAT_PENALTY = 3.0
#: A cursor further than this many layout sizes from the keys' mean is no place to evaluate.
REACH_RATIO = 1e6


class DuplicateCentersError(ValueError):
    """Two centres are at the same place; `pair` holds their indices."""

    def __init__(self, message: str, pair: tuple[int, int], distance: float = 0.0,
                 size: float = 0.0):
        self.pair = pair
        self.distance = distance
        #: The layout's diameter, which the distance was too small a share of.
        self.size = size
        super().__init__(message)


def _as_points(x, d: int | None, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 1 and d is not None:
        a = a[None, :]
    if a.ndim != 2 or (d is not None and a.shape[1] != d):
        want = f"(k, {d})" if d is not None else "(n, d)"
        raise ValueError(f"Expected `{name}` to have shape {want}, got {a.shape}.")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"`{name}` contains non-finite numbers.")
    return a


def pairwise_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, m) Euclidean distances between the rows of a (n, d) and b (m, d)."""
    return np.sqrt(np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1))


def closest_pair(centers) -> tuple[int, int, float] | None:
    """(i, j, distance) of the two closest centres, i < j; None for fewer than 2."""
    c = _as_points(centers, None, "centers")
    if len(c) < 2:
        return None
    dist = pairwise_distances(c, c)
    dist[np.tril_indices(len(c))] = np.inf
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    return int(i), int(j), float(dist[i, j])


def layout_size(centers) -> float:
    """The layout's diameter: the largest distance between two centres."""
    c = _as_points(centers, None, "centers")
    return float(pairwise_distances(c, c).max()) if len(c) > 1 else 0.0


def check_distinct(centers) -> float:
    """Raise `DuplicateCentersError` if two centres are within `DUPLICATE_RTOL` of the
    layout's diameter of each other; return the diameter."""
    c = _as_points(centers, None, "centers")
    size = layout_size(c)
    pair = closest_pair(c)
    if pair is not None and pair[2] <= DUPLICATE_RTOL * size:
        i, j, dist = pair
        raise DuplicateCentersError(
            f"centres {i} and {j} are at the same place ({dist:.3g} apart, layout size "
            f"{size:.3g}); move one of them or remove it", (i, j), dist, size)
    return size


def beyond_reach(name: str, point, reach: float) -> str:
    """The message for a point further than `reach` from the keys (see `check_reach`)."""
    return (f"{name} {np.asarray(point, dtype=float).tolist()} is more than "
            f"{REACH_RATIO:.0e} times the layout's size ({reach / REACH_RATIO:.3g}) from the "
            f"keys; pass one near them")


def flat_penalty(spread) -> np.ndarray:
    """The penalty (d,) on the gradient along principal directions with these spreads
    (singular values of the centred, scaled keys, largest first): 0 for a spread ratio
    r ≥ `FLAT_SPREAD`, FLAT_PENALTY·(FLAT_SPREAD·σ₀)²·(1 − r²/FLAT_SPREAD²)² below.

    A polynomial in r² = σ²/σ₀², so the penalty matrix V·diag(penalty)·Vᵀ is a C¹ function
    of the keys' covariance: continuous in the keys even where the SVD's frame is not."""
    s = np.asarray(spread, dtype=float)
    if not s.size or not s[0] > 0:
        return np.full(s.shape, FLAT_PENALTY * FLAT_SPREAD ** 2)  # one key: nothing spans
    fade = np.clip(1.0 - (s / s[0]) ** 2 / FLAT_SPREAD ** 2, 0.0, 1.0)
    return FLAT_PENALTY * (FLAT_SPREAD * s[0]) ** 2 * fade ** 2


@dataclass(frozen=True)
class Fitted:
    """An RBF fitted to values: `f(x) = Σ d_j |x − c_j| + a + (x − mean)·g`.

    `rbf_weights` (n, m) are the d_j; the polynomial is stored about the keys'
    mean (`offset` (m,), `gradient` (d, m)) because that keeps translation
    invariance exact in floating point. `poly_constant` gives it about the origin.
    """

    centers: np.ndarray
    mean: np.ndarray
    rbf_weights: np.ndarray
    offset: np.ndarray
    gradient: np.ndarray
    #: The largest max-norm distance from `mean` at which the fit is meant to be evaluated
    #: (`REACH_RATIO` layout sizes); `LinearRBF.check_reach` and the compiled path refuse
    #: points beyond it.
    reach: float = np.inf

    @property
    def poly_constant(self) -> np.ndarray:
        """The polynomial's value at the origin, (m,)."""
        return self.offset - self.mean @ self.gradient

    @property
    def coefficients(self) -> np.ndarray:
        """(n + 1 + d, m): the rows `[d_1..d_n, a, g]` that multiply `[|x − c_j|, 1, x − mean]`."""
        return np.vstack([self.rbf_weights, self.offset[None, :], self.gradient])

    def __call__(self, x) -> np.ndarray:
        """Values at points x (k, d) (or one point (d,)), shape (k, m)."""
        p = _as_points(x, self.centers.shape[1], "x")
        return (pairwise_distances(p, self.centers) @ self.rbf_weights
                + self.offset + (p - self.mean) @ self.gradient)


class LinearRBF:
    """The paper's φ(r) = r interpolator with a degree-1 polynomial, damped off a flat span.

    Built once per key layout: the system is set up here; `fit` then solves it for
    any number of value columns at once (`numpy.linalg.solve`: LAPACK's gesv, the LU
    factorisation with partial pivoting that scipy's `lu_factor` and `lu_solve` do, with
    no scipy to import in a live run).
    """

    def __init__(self, centers):
        c = _as_points(centers, None, "centers")
        if len(c) == 0:
            raise ValueError("Expected at least one centre, got none.")
        self.centers = c
        self.size = check_distinct(c)
        self.mean = c.mean(axis=0)
        # Work in units of the layout size; 1 key has no size and needs no scale.
        self._scale = self.size if self.size > 0 else 1.0
        centred = (c - self.mean) / self._scale
        d = c.shape[1]
        # All d directions, also for fewer than d keys (zero rows: no spread, no n×n U): the
        # penalty, not a cut, handles the thin ones.
        padded = np.vstack([centred, np.zeros((max(0, d - len(c)), d))])
        _, spread, vt = np.linalg.svd(padded, full_matrices=False)
        rank = int(np.sum(spread > RANK_RTOL * spread[0])) if spread[0] > 0 else 0
        self.rank = rank
        #: Smallest principal spread of the span over the largest (1 for one key): near
        #: RANK_RTOL the keys are nearly in a plane (rank 3) or on a line (rank 2).
        self.spread_ratio = float(spread[rank - 1] / spread[0]) if rank else 1.0
        #: (d, rank) orthonormal principal directions of the layout's span (as reported).
        self.directions = vt[:rank].T
        #: (d, d) the whole principal frame, the polynomial's coordinates.
        self._frame = vt.T
        #: (d,) the penalty on the polynomial's gradient along each principal direction.
        self.penalty = flat_penalty(spread)
        n = len(c)
        poly = np.hstack([np.ones((n, 1)), centred @ self._frame])
        system = np.zeros((n + 1 + d, n + 1 + d))
        system[:n, :n] = pairwise_distances(c, c) / self._scale
        system[:n, n:] = poly
        system[n:, :n] = poly.T
        system[n + 1:, n + 1:] = np.diag(self.penalty)
        # Regular for distinct centres and any penalty ≥ 0 (see the module docstring).
        self._system = system

    def check_reach(self, x, name: str = "point") -> np.ndarray:
        """x (k, d) (or one point (d,)) as points, refused (ValueError) when one lies more
        than `REACH_RATIO` layout sizes from the keys' mean: there the distances swamp the
        polynomial and squaring them overflows, which no caller means."""
        p = _as_points(x, self.centers.shape[1], "x")
        far = np.abs(p - self.mean).max(axis=1) > REACH_RATIO * self._scale
        if far.any():
            raise ValueError(beyond_reach(name, p[int(np.argmax(far))], REACH_RATIO * self._scale))
        return p

    @property
    def flat_slope_kept(self) -> float:
        """How much of its slope the fit keeps along the span's thinnest direction (the one
        `spread_ratio` measures): that slope over the slope the same fit gives with no
        flatness penalty on the span (scipy's there), for any key values. 1 at
        `spread_ratio` ≥ `FLAT_SPREAD`; it falls towards 0 as the keys flatten (on the
        test layouts 0.4–0.5 at a ratio of 0.05, 0.07–0.1 at 0.02, 0.01–0.02 at 0.01), so
        the pose off a nearly flat layout follows the keys' small offsets from it less.

        Exact, one factor for all values, when only that direction is damped (the penalty
        then scales that slope component alone: Sherman–Morrison on the reduced system);
        with several damped directions, the ratio of the norms of the maps from the key
        values to that slope. The span's directions are the `rank` widest."""
        k = self.rank - 1
        if k < 1 or self.penalty[k] == 0:
            return 1.0
        n = len(self.centers)
        values = np.vstack([np.eye(n), np.zeros((len(self.penalty) + 1, n))])
        damped = np.linalg.solve(self._system, values)[n + 1 + k]
        free = self._system.copy()
        free[n + 1:n + 1 + self.rank, n + 1:n + 1 + self.rank] = 0.0  # no penalty on the span
        undamped = np.linalg.solve(free, values)[n + 1 + k]
        return float(np.linalg.norm(damped) / np.linalg.norm(undamped))

    @property
    def condition_number(self) -> float:
        """2-norm condition number of the (scale-free) interpolation system."""
        return float(np.linalg.cond(self._system))

    def fit(self, values) -> Fitted:
        """Fit values (n, m) (or (n,)) given at the centres; one solve for all columns."""
        v = np.asarray(values, dtype=float)
        n = len(self.centers)
        if v.ndim == 1:
            v = v[:, None]
        if v.ndim != 2 or v.shape[0] != n:
            raise ValueError(f"Expected the first axis of `values` to have length {n}, "
                             f"got shape {v.shape}.")
        if not np.all(np.isfinite(v)):
            raise ValueError("`values` contains non-finite numbers.")
        rhs = np.vstack([v, np.zeros((1 + len(self._frame), v.shape[1]))])
        sol = np.linalg.solve(self._system, rhs)
        return Fitted(
            centers=self.centers,
            mean=self.mean,
            rbf_weights=sol[:n] / self._scale,
            offset=sol[n],
            gradient=self._frame @ sol[n + 1:] / self._scale,
            reach=REACH_RATIO * self._scale,
        )

    def cardinal(self, x) -> np.ndarray:
        """Cardinal weights w (k, n): f(x) = Σ_j w_j · value_j for any values; rows sum to 1."""
        p = _as_points(x, self.centers.shape[1], "x")
        row = np.hstack([
            pairwise_distances(p, self.centers) / self._scale,
            np.ones((len(p), 1)),
            (p - self.mean) / self._scale @ self._frame,
        ])
        # The system is symmetric, so the cardinal weights are A⁻¹ applied to each row.
        return np.linalg.solve(self._system, row.T)[: len(self.centers)].T

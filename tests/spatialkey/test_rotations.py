"""Orthonormalisation methods and quaternion conversion."""

import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from spatialkey.rotations import (
    METHODS,
    axes_rotation,
    matrix_to_quat_xyzw,
    nearest_rotation,
    orthonormalize,
    quat_xyzw_to_matrix,
    rotation_error,
)


def blends(spread_deg: float, n: int = 2000, seed: int = 1) -> np.ndarray:
    """Convex blends of three rotations scattered up to spread_deg about a random one."""
    rng = np.random.default_rng(seed)
    base = Rotation.random(n, random_state=seed)
    out = np.zeros((n, 3, 3))
    w = rng.random((n, 3))
    w /= w.sum(axis=1, keepdims=True)
    for k in range(3):
        axis = rng.normal(size=(n, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        turn = axis * np.radians(spread_deg) * rng.random((n, 1))
        out += w[:, k, None, None] * (base * Rotation.from_rotvec(turn)).as_matrix()
    return out


def test_nearest_rotation_is_an_exact_rotation():
    m = np.random.default_rng(0).normal(size=(500, 3, 3))  # about half have det < 0
    assert np.any(np.linalg.det(m) < 0)
    assert rotation_error(nearest_rotation(m)).max() <= 1e-12


def test_nearest_rotation_is_nearest():
    # No rotation from a dense random sample may be closer than the polar factor.
    rng = np.random.default_rng(1)
    m = rng.normal(size=(3, 3))
    best = np.linalg.norm(nearest_rotation(m) - m)
    others = Rotation.random(20000, random_state=2).as_matrix()
    assert best <= np.linalg.norm(others - m, axis=(1, 2)).min() + 1e-12


def test_nearest_rotation_keeps_rotations_and_batch_shape():
    r = Rotation.random(12, random_state=3).as_matrix().reshape(3, 4, 3, 3)
    np.testing.assert_allclose(nearest_rotation(r), r, atol=1e-14)


def test_nearest_rotation_of_a_scaled_rotation_is_the_rotation():
    r = Rotation.random(random_state=4).as_matrix()
    np.testing.assert_allclose(nearest_rotation(0.3 * r), r, atol=1e-14)


@pytest.mark.parametrize("method", ["polar", "paper", "gram-schmidt"])
def test_every_method_returns_rotations(method):
    assert rotation_error(orthonormalize(blends(90, n=300), method)).max() <= 1e-12


def test_paper_and_gram_schmidt_distance_from_nearest_as_documented():
    # The 30° row of the table in spatialkey.rotations.
    b = blends(30)
    nearest = nearest_rotation(b)
    paper = np.linalg.norm(orthonormalize(b, "paper") - nearest, axis=(1, 2))
    gs = np.linalg.norm(orthonormalize(b, "gram-schmidt") - nearest, axis=(1, 2))
    assert np.median(paper) < 1e-4 and paper.max() < 5e-3
    assert 3e-3 < np.median(gs) < 3e-2 and gs.max() < 0.15
    # The polar factor is the nearest: both others are never closer to the blend.
    d_polar = np.linalg.norm(nearest - b, axis=(1, 2))
    for method in ("paper", "gram-schmidt"):
        d = np.linalg.norm(orthonormalize(b, method) - b, axis=(1, 2))
        assert np.all(d >= d_polar - 1e-12)


def test_gram_schmidt_keeps_the_first_column_direction():
    b = blends(40, n=50)
    gs = orthonormalize(b, "gram-schmidt")
    x = b[:, :, 0] / np.linalg.norm(b[:, :, 0], axis=1, keepdims=True)
    np.testing.assert_allclose(gs[:, :, 0], x, atol=1e-14)


def test_unknown_method_is_an_error():
    with pytest.raises(ValueError, match=r"unknown orthonormalisation method 'svd'"):
        orthonormalize(np.eye(3), "svd")


def test_wrong_matrix_shape_is_an_error():
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3, 3\), got \(3, 4\)"):
        nearest_rotation(np.zeros((3, 4)))


def test_quaternion_round_trip_and_scalar_last_convention():
    # A quarter turn about z: (x, y, z, w) = (0, 0, sin 45°, cos 45°).
    q = np.array([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(quat_xyzw_to_matrix(q), [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
                               atol=1e-15)
    r = Rotation.random(50, random_state=5).as_matrix()
    q = matrix_to_quat_xyzw(r)
    assert q.shape == (50, 4) and np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(quat_xyzw_to_matrix(q), r, atol=1e-14)


def test_quaternion_conversions_are_scipys():
    # Done in numpy (no scipy import in a live run), as scipy's Rotation does them: the same
    # numbers, also for quaternions of any length and matrices a little off a rotation.
    rng = np.random.default_rng(6)
    q = rng.normal(size=(500, 4)) * rng.uniform(1e-3, 1e3, size=(500, 1))
    q[:20, :3] = 0.0  # the identity, and turns about one axis
    q[20:40, 1:] = 0.0
    np.testing.assert_allclose(quat_xyzw_to_matrix(q), Rotation.from_quat(q).as_matrix(),
                               rtol=0, atol=1e-15)
    r = np.concatenate([Rotation.random(500, random_state=7).as_matrix(),
                        [np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]])
    for m in (r, r + rng.normal(size=r.shape) * 1e-9, r + rng.normal(size=r.shape) * 1e-3):
        np.testing.assert_allclose(matrix_to_quat_xyzw(m),
                                   Rotation.from_matrix(m).as_quat(canonical=True),
                                   rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="Non-positive determinant"):
        matrix_to_quat_xyzw(np.diag([1.0, 1, -1]))


@pytest.mark.parametrize("axes", ["x", "y", "z", "zy", "xz", "yx", "zyx", "xyz", "xyx", "zxz"])
def test_axes_rotation_is_scipys_intrinsic_euler(axes):
    rng = np.random.default_rng(len(axes))
    for angles in rng.uniform(-400, 400, size=(200, len(axes))):
        np.testing.assert_allclose(axes_rotation(axes, angles),
                                   Rotation.from_euler(axes.upper(), angles,
                                                       degrees=True).as_matrix(),
                                   rtol=0, atol=1e-15)


def test_axes_rotation_wants_one_angle_per_axis():
    with pytest.raises(ValueError, match=r"2 axes 'zy' take 2 angles, got 3"):
        axes_rotation("zy", [1, 2, 3])
    with pytest.raises(ValueError, match=r"axes 'zw' must be 1 to 3 of x, y, z"):
        axes_rotation("zw", [1, 2])


def test_quaternions_are_normalised():
    np.testing.assert_allclose(quat_xyzw_to_matrix([0, 0, 0, 2.0]), np.eye(3), atol=1e-15)


def test_zero_quaternion_is_an_error():
    with pytest.raises(ValueError, match=r"finite and non-zero"):
        quat_xyzw_to_matrix([0, 0, 0, 0])


def test_wrong_quaternion_shape_is_an_error():
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 4\), got \(3,\)"):
        quat_xyzw_to_matrix([0, 0, 1])


# --- every method, every finite matrix: a rotation ------------------------------------------

def _quietly(fn, *args):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's RuntimeWarning was the only sign before
        return fn(*args)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("m", [
    np.diag([1.0, 1.0, -0.5]),  # a reflection: "paper" gave NaN
    -np.eye(3),
    np.zeros((3, 3)),
    np.diag([0.0, 0.0, 1.0]),  # half way between two keys 180° apart: det 0, error 1.0
    np.diag([0.0, 1.0, 1.0]),  # a zero first column (Gram-Schmidt's pivot)
    np.ones((3, 3)),  # rank one: all columns parallel
    np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),  # x ∥ y
    np.diag([1e300, 1e-300, 5e-324]),
], ids=["reflection", "minus-identity", "zero", "half-turn-blend", "zero-column", "rank-one",
        "parallel-columns", "extreme-scales"])
def test_every_method_returns_a_rotation_where_it_is_undefined(method, m):
    r = _quietly(orthonormalize, m, method)
    assert rotation_error(r) <= 1e-12


@pytest.mark.parametrize("method", ["paper", "gram-schmidt"])
def test_where_undefined_the_method_gives_the_nearest_rotation(method):
    m = np.diag([1.0, 1.0, -0.5])
    np.testing.assert_allclose(_quietly(orthonormalize, m, method), nearest_rotation(m),
                               atol=1e-15)


@pytest.mark.parametrize("method", METHODS)
def test_midpoint_of_two_keys_half_a_turn_apart_is_a_rotation(method):
    # The regression: the pose half way between two keys 180° apart was det 0, error 1.0.
    from spatialkey import KeyframeSet

    half_turn = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    ks = KeyframeSet(("j",)).add("a", [0, 0, 0], [np.eye(3)]).add("b", [1, 0, 0], [half_turn])
    pose = _quietly(ks.pose_at, [0.5, 0, 0], method)
    assert rotation_error(pose.rotations).max() <= 1e-12


def test_paper_stops_each_matrix_on_its_own():
    # A matrix in a batch comes out exactly as it does alone, whatever else is in the batch
    # (a reflection, a zero blend, one that needs many rounds).
    rng = np.random.default_rng(7)
    batch = np.stack([np.eye(3) + 0.1 * rng.normal(size=(3, 3)), np.diag([1.0, 1.0, -0.5]),
                      np.zeros((3, 3)), rng.normal(size=(3, 3))])
    together = _quietly(orthonormalize, batch, "paper")
    for i, m in enumerate(batch):
        np.testing.assert_array_equal(together[i], _quietly(orthonormalize, m, "paper"))


@pytest.mark.parametrize("method", METHODS)
def test_non_finite_matrix_is_an_error(method):
    batch = np.stack([np.eye(3)] * 3)
    batch[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match=r"matrix \[1\] is not finite .*only finite matrices"):
        orthonormalize(batch, method)
    with pytest.raises(ValueError, match=r"the matrix is not finite"):
        orthonormalize(np.diag([1.0, np.inf, 1.0]), method)


_ENTRIES = st.one_of(st.floats(-1e6, 1e6, allow_nan=False), st.sampled_from([0.0, 1.0, -1.0]),
                     st.floats(allow_nan=False, allow_infinity=False))


@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, (3, 3), elements=_ENTRIES),
       st.sampled_from(["as is", "zero column", "reflected", "rank one", "rank two"]))
# Found by hypothesis: scaled by 6.7e153 the blend has entries near the underflow threshold,
# and every method but "polar" ends at a rotation with a 1e-160 entry, on which numpy's det
# raised a divide-by-zero RuntimeWarning.
@example(np.array([[1.0, 1e-160, 0.0], [0.0, 0.0, 0.0], [6.7e153, 0.0, 0.0]]), "rank one")
def test_property_every_method_returns_a_rotation_for_any_finite_matrix(m, shape):
    if shape == "zero column":
        m[:, 1] = 0.0
    elif shape == "reflected":
        m = m @ np.diag([1.0, 1.0, -1.0])
    elif shape == "rank one":
        u = m[:, 0]
        m = np.outer(u / max(1.0, np.abs(u).max()), m[0, :])
    elif shape == "rank two":
        m[:, 2] = m[:, 0]
    for method in METHODS:
        r = _quietly(orthonormalize, m, method)
        assert rotation_error(r) <= 1e-12, (method, m)

"""Spatial keyframing: the math and the data.

RBF fit/evaluate (`rbf`), orthonormalisation and quaternions (`rotations`),
keyframe sets and the pose between keys (`keyframes`), their files (`files`),
the compiled live-loop evaluator (`fast`), the compiler wrapper every compiled
function in the project uses (`jit`: numba with a cache keyed on all it is built
from), performance recordings (`performance`). Imports numpy (numba and
its llvmlite for `fast` and `jit`) only; never `driver` or `sim`.
"""

from spatialkey.errors import KeyframeError
from spatialkey.keyframes import Keyframe, KeyframeSet, Layout, Pose
from spatialkey.rbf import LinearRBF
from spatialkey.rotations import (
    matrix_to_quat_xyzw,
    nearest_rotation,
    orthonormalize,
    quat_xyzw_to_matrix,
)

__all__ = [
    "Keyframe",
    "KeyframeError",
    "KeyframeSet",
    "Layout",
    "LinearRBF",
    "Pose",
    "matrix_to_quat_xyzw",
    "nearest_rotation",
    "orthonormalize",
    "quat_xyzw_to_matrix",
]

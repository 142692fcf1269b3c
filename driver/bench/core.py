"""One tick's pose compute: cursor → orthonormal joint rotations + root, 32 keys, 20 joints.

Three ways, measured in the same run on the same key set and cursors:

- `tick_us`: `KeyframeSet.compile()`, the live loop's numba path.
- `pose_at_us`: `KeyframeSet.pose_at`, the public API: the compiled path once its
  kernel is loaded in the process (as here), wrapped in a `Pose`.
- `reference_us`: `KeyframeSet.pose_at(..., compiled=False)`, the plain numpy path
  the tests trust.
- `baseline_us`: how a user would write it with scipy: one
  `RBFInterpolator(kernel="linear", degree=1)` on the 183 value columns
  (20 × 9 entries + root), then `numpy.linalg.svd` per joint for the nearest
  rotation. (The layout is full rank, so scipy can fit it at all.)

The key rotations are random in SO(3), which is harder on the fast path than
a real figure (its blends are far from orthogonal and sometimes reflected).
The second headline is the whole tick, cursor → servo ticks (`whole_tick_us`,
the tick section's headline from `driver.bench.tick.tick_figures`: `Ticker.step`
on a 20-joint, 35-servo synthetic rig of 32 keys, against the pose alone on the
same keys), with the same 10 µs goal.
Each figure is the median over rounds of the mean over a batch of calls,
after a warm-up (`driver.bench._timing`). Also reported: how far the "paper" and "gram-schmidt"
orthonormalisations land from the nearest rotation on this key set.
"""

from __future__ import annotations

import numpy as np

NAME = "core"
TITLE = "Pose compute: cursor → 20 joint rotations + root from 32 keys, per tick"
KEYS, JOINTS = 32, 20


def _key_set(seed: int = 0):
    from scipy.spatial.transform import Rotation

    from spatialkey import Keyframe, KeyframeSet

    rng = np.random.default_rng(seed)
    keys = [Keyframe(f"k{i}", rng.uniform(-1, 1, 3), rng.normal(scale=0.1, size=3),
                     Rotation.random(JOINTS, random_state=seed + i).as_matrix())
            for i in range(KEYS)]
    return KeyframeSet.from_keys([f"j{i}" for i in range(JOINTS)], keys)


def _baseline(ks):
    """The scipy way, fitted once like ours; returns the per-tick function."""
    from scipy.interpolate import RBFInterpolator

    centers = np.stack([k.cursor for k in ks.keys])
    values = np.stack([np.concatenate([k.rotations.reshape(-1), k.root]) for k in ks.keys])
    rbf = RBFInterpolator(centers, values, kernel="linear", degree=1)

    def tick(cursor):
        blend = rbf(cursor[None, :])[0]
        rotations = np.empty((JOINTS, 3, 3))
        for j in range(JOINTS):
            u, _, vt = np.linalg.svd(blend[9 * j: 9 * j + 9].reshape(3, 3))
            if np.linalg.det(u @ vt) < 0:
                u[:, 2] = -u[:, 2]
            rotations[j] = u @ vt
        return rotations, blend[9 * JOINTS:]

    return tick


def run(quick: bool = False) -> dict:
    from driver.bench._timing import per_call_us
    from spatialkey.rbf import LinearRBF
    from spatialkey.rotations import nearest_rotation, orthonormalize

    ks = _key_set()
    compiled = ks.compile()
    baseline = _baseline(ks)
    cursors = np.random.default_rng(1).uniform(-1, 1, (200, 3))
    worst = max(float(np.abs(compiled(c)[0] - baseline(c)[0]).max()) for c in cursors[:50])
    rounds = 5 if quick else 31
    tick_us, pose_at_us = per_call_us([compiled, ks.pose_at], cursors, rounds)
    baseline_us, reference_us = per_call_us(
        [baseline, lambda c: ks.pose_at(c, compiled=False)], cursors[:50], max(3, rounds // 3))
    centers = np.stack([k.cursor for k in ks.keys])
    rotations = np.stack([k.rotations.reshape(-1) for k in ks.keys])
    blends = LinearRBF(centers).fit(rotations)(cursors).reshape(-1, 3, 3)
    nearest = nearest_rotation(blends)

    def distance(method: str) -> float:
        return float(np.median(np.linalg.norm(orthonormalize(blends, method) - nearest,
                                              axis=(1, 2))))

    from driver.bench.tick import tick_figures

    whole = tick_figures(quick)
    return {
        "whole_tick_us": whole["full_tick_us"],
        "whole_tick_pose_us": whole["pose_only_us"],
        "whole_tick_ratio": whole["ratio"],
        "whole_tick_servos": whole["servos"],
        "tick_us": tick_us,
        "baseline_us": baseline_us,
        "ratio": baseline_us / tick_us,
        "pose_at_us": pose_at_us,
        "reference_us": reference_us,
        "reference_ratio": reference_us / tick_us,
        "max_diff_vs_baseline": worst,
        "paper_median_dist": distance("paper"),
        "gram_schmidt_median_dist": distance("gram-schmidt"),
        "keys": KEYS,
        "joints": JOINTS,
    }


def headline(f: dict):
    from driver.bench import Headline, at_most, detail
    from driver.bench.tick import GOAL_SOURCE, GOAL_US, tick_headline

    pose = Headline(
        f"pose compute, compiled ({f['keys']} keys, {f['joints']} joints)", f["tick_us"], "µs",
        baseline=f["baseline_us"], baseline_name="scipy RBFInterpolator + SVD per joint",
        ratio=f["ratio"], ratio_name="× faster than the baseline",
        goal=at_most(GOAL_US, source=GOAL_SOURCE),
        details=[
            detail("KeyframeSet.pose_at, the public API", f["pose_at_us"], "µs"),
            detail("  pose_at(compiled=False), the numpy reference", f["reference_us"], "µs"),
            detail("largest difference from scipy's", f"{f['max_diff_vs_baseline']:.1e}"),
            detail("'paper' / 'gram-schmidt' median distance to nearest rotation",
                   f"{f['paper_median_dist']:.2g} / {f['gram_schmidt_median_dist']:.2g}"),
        ])
    whole = tick_headline({"servos": f["whole_tick_servos"], "keys": f["keys"],
                           "joints": f["joints"], "full_tick_us": f["whole_tick_us"],
                           "pose_only_us": f["whole_tick_pose_us"],
                           "ratio": f["whole_tick_ratio"]})
    return [pose, whole]

"""Taught angles (`Keyframe.angles_deg`) choose the solution branch the figure performs,
and a 2-axis joint crossing its singularity does not swing half a turn in one tick."""

from __future__ import annotations

import numpy as np
import pytest

from driver.kinematics import SINGULAR_BAND, joint_rotation, servo_angles_deg
from driver.profile import load_profile
from driver.tickmath import TickMath
from spatialkey import KeyframeError, KeyframeSet

WRIST_PROFILE = """
name = "wrist"

[buses.body]
protocol = "dynamixel2"
port = "/dev/ttyUSB0"
baudrate = 1000000

[servos.yaw]
bus = "body"
id = 1
model = "XM430-W350"
zero = 2048
direction = 1
min_deg = -170.0
max_deg = 170.0
max_speed_dps = 250.0

[servos.pitch]
bus = "body"
id = 2
model = "XM430-W350"
zero = 2048
direction = 1
min_deg = -170.0
max_deg = 170.0
max_speed_dps = 250.0

[servos.roll]
bus = "body"
id = 3
model = "XM430-W350"
zero = 2048
direction = 1
min_deg = -170.0
max_deg = 170.0
max_speed_dps = 250.0

[servos.pan]
bus = "body"
id = 4
model = "XM430-W350"
zero = 2048
direction = 1
min_deg = -170.0
max_deg = 170.0
max_speed_dps = 250.0

[servos.tilt]
bus = "body"
id = 5
model = "XM430-W350"
zero = 2048
direction = 1
min_deg = -170.0
max_deg = 170.0
max_speed_dps = 250.0

[joints.wrist]
axes = "zyx"
servos = ["yaw", "pitch", "roll"]

[joints.head]
axes = "zy"
servos = ["pan", "tilt"]
"""

TAUGHT = [100.0, 120.0, 100.0]
OTHER = [-80.0, 60.0, -80.0]  # the same rotation on the other branch


@pytest.fixture
def wrist(tmp_path):
    path = tmp_path / "wrist.toml"
    path.write_text(WRIST_PROFILE)
    return load_profile(path)


def wrist_keys(hints: bool) -> KeyframeSet:
    keys = KeyframeSet(("wrist",))
    keys = keys.add("rest", [-1, 0, 0], {"wrist": np.eye(3)},
                    angles_deg={"wrist": [0, 0, 0]} if hints else None)
    return keys.add("twist", [1, 0, 0], {"wrist": joint_rotation("zyx", TAUGHT)},
                    angles_deg={"wrist": TAUGHT} if hints else None)


def test_the_two_branches_are_one_rotation():
    np.testing.assert_allclose(joint_rotation("zyx", TAUGHT), joint_rotation("zyx", OTHER),
                               atol=1e-12)


def test_a_taught_key_is_performed_on_its_taught_branch(wrist):
    previous = np.zeros(5)  # the figure starts at rest
    with_hints = TickMath(wrist, [wrist_keys(hints=True)])
    np.testing.assert_allclose(with_hints.angles_deg([1, 0, 0], previous)[:3], TAUGHT, atol=1e-9)
    # Without the hint the same rotation is reached the way nearest the previous angles.
    without = TickMath(wrist, [wrist_keys(hints=False)])
    np.testing.assert_allclose(without.angles_deg([1, 0, 0], previous)[:3], OTHER, atol=1e-9)


def test_between_taught_keys_the_branch_follows_the_blended_hint(wrist):
    rig = TickMath(wrist, [wrist_keys(hints=True)])
    angles = np.zeros(5)
    steps = []
    for x in np.linspace(-1, 1, 201):
        new = rig.angles_deg([x, 0, 0], angles)
        r = wrist_keys(True).pose_at([x, 0, 0]).rotations[0]
        # Still exactly the blended rotation, whatever branch.
        np.testing.assert_allclose(joint_rotation("zyx", new[:3]), r, atol=1e-9)
        steps.append(np.abs(new - angles).max())
        angles = new
    np.testing.assert_allclose(angles[:3], TAUGHT, atol=1e-9)
    # Rest and the taught pose are on different branches of the blend's path, so it changes
    # branch once, where the blended hint crosses over (the speed clamp then spreads it).
    assert sum(step > 5.0 for step in steps[1:]) == 1


def test_keys_without_a_hint_count_as_their_own_solution(wrist):
    mixed = (KeyframeSet(("wrist",))
             .add("rest", [-1, 0, 0], {"wrist": np.eye(3)})  # no hint: (0, 0, 0) is its own
             .add("twist", [1, 0, 0], {"wrist": joint_rotation("zyx", TAUGHT)},
                  angles_deg={"wrist": TAUGHT}))
    rig = TickMath(wrist, [mixed])
    np.testing.assert_allclose(rig.angles_deg([1, 0, 0], np.zeros(5))[:3], TAUGHT, atol=1e-9)
    np.testing.assert_allclose(rig.angles_deg([-1, 0, 0], np.full(5, 90.0))[:3], [0, 0, 0],
                               atol=1e-9)


def test_a_hint_with_the_wrong_number_of_angles_names_key_and_joint(wrist):
    keys = KeyframeSet(("wrist",)).add("k", [0, 0, 0], {"wrist": np.eye(3)},
                                       angles_deg={"wrist": [1.0, 2.0]})
    with pytest.raises(KeyframeError, match=r"keyframe 'k' has 2 angles_deg for joint 'wrist'"):
        TickMath(wrist, [keys], sources=["keys.json"])


def target(alpha_deg: float) -> np.ndarray:
    """R_x(α): for "zy" the second axis (y) lies on the first (z) at α = 90°, where the
    nearest reachable rotation jumps from (0, 0) to (180°, 180°)."""
    return joint_rotation("x", [alpha_deg])


def test_without_a_reference_the_nearest_solution_flips_at_the_singularity():
    # What the band is for: the nearest reachable rotation itself jumps half a turn.
    np.testing.assert_allclose(servo_angles_deg("zy", target(89.9)), [0, 0], atol=1e-9)
    np.testing.assert_allclose(np.abs(servo_angles_deg("zy", target(90.1))), [180, 180],
                               atol=1e-9)


def test_a_two_axis_chain_trembling_across_its_singularity_never_flips():
    # A cursor trembling about the singular pose, ±2°, crossing it every few ticks.
    rng = np.random.default_rng(4)
    alphas = 90.0 + np.clip(np.cumsum(rng.normal(0, 0.3, 600)), -2.0, 2.0)
    prev = servo_angles_deg("zy", target(85.0))
    steps = []
    for a in alphas:
        got = servo_angles_deg("zy", target(a), prev)
        steps.append(np.abs(got - prev).max())
        prev = got
    assert max(steps) < 1.0, max(steps)


def test_past_the_band_the_nearest_solution_is_taken_once():
    prev = servo_angles_deg("zy", target(80.0))
    flips = 0
    for a in np.linspace(80.0, 100.0, 401):
        got = servo_angles_deg("zy", target(a), prev)
        flips += np.abs(got - prev).max() > 90.0
        prev = got
    assert flips == 1
    far = target(90.0 + 2 * np.degrees(SINGULAR_BAND))
    np.testing.assert_allclose(servo_angles_deg("zy", far, prev), servo_angles_deg("zy", far),
                               atol=1e-9)


def test_the_rig_keeps_a_two_axis_joint_on_its_side_across_the_singularity(wrist):
    keys = (KeyframeSet(("head",))
            .add("a", [0, 0, 0], {"head": target(86.0)})
            .add("b", [1, 0, 0], {"head": target(92.0)}))
    rig = TickMath(wrist, [keys])
    angles = rig.angles_deg([0, 0, 0], np.zeros(5))
    steps = []
    for x in np.concatenate([np.linspace(0, 1, 200), np.linspace(1, 0, 200)] * 3):
        new = rig.angles_deg([x, 0, 0], angles)
        steps.append(np.abs(new - angles).max())
        angles = new
    assert max(steps) < 1.0, max(steps)


def test_shipped_keys_are_performed_at_their_taught_angles_and_reproduced():
    from importlib.resources import files
    from pathlib import Path

    from driver.kinematics import joint_rotation as chain_rotation

    figure = load_profile(Path(__file__).resolve().parents[2] / "hw_profiles" / "dxl_figure.toml")
    keys = KeyframeSet.load(files("spatialkey") / "examples" / "figure_keys.json")
    rig = TickMath(figure, [keys])
    for key in keys.keys:
        angles = rig.angles_deg(key.cursor, np.full(len(rig.servo_names), 33.0))
        for j, name in enumerate(keys.joints):
            spec = figure.joint(name)
            got = angles[[rig.index[s] for s in spec.servos]]
            np.testing.assert_allclose(got, key.angles_deg[name], atol=1e-9)
            if spec.space == "rotation":
                np.testing.assert_allclose(chain_rotation(spec.axes, got), key.rotations[j],
                                           atol=1e-9)

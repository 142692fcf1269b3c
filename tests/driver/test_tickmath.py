"""TickMath: layered keyframe sets → servo angles and goal ticks, against the
reference path (`KeyframeSet.pose_at` + kinematics), and back for teach."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from driver.errors import ProfileError
from driver.kinematics import joint_rotation, servo_angles_deg
from driver.profile import load_profile
from driver.tickmath import TickMath
from spatialkey import KeyframeError, KeyframeSet
from spatialkey.rbf import REACH_RATIO

SHIPPED = Path(__file__).resolve().parents[2] / "hw_profiles"
FIGURE = load_profile(SHIPPED / "dxl_figure.toml")
ARM_JOINTS = ("l_shoulder", "l_elbow", "r_shoulder", "r_elbow")


def head_set() -> KeyframeSet:
    keys = KeyframeSet(("neck", "jaw"))
    for name, cursor, neck, jaw in [("rest", [0, 0, 0], [0, 0], [5]),
                                    ("left", [1, 0, 0], [60, 20], [30]),
                                    ("down", [0, 1, 0], [-40, -10], [10]),
                                    ("up", [0, 0, 1], [10, 35], [0])]:
        keys = keys.add(name, cursor, {"neck": joint_rotation("zy", neck),
                                       "jaw": joint_rotation("x", jaw)})
    return keys


def arm_set(n_keys: int = 5) -> KeyframeSet:
    rng = np.random.default_rng(7)
    keys = KeyframeSet(ARM_JOINTS)
    for k in range(n_keys):
        shoulder = rng.uniform(-10, 80, 2)
        keys = keys.add(f"k{k}", rng.uniform(-1, 1, 3), {
            "l_shoulder": joint_rotation("yx", shoulder), "l_elbow": joint_rotation("y", [40.0]),
            "r_shoulder": joint_rotation("yx", -shoulder), "r_elbow": joint_rotation("y", [60.0])})
    return keys


def reference_angles(rig, sets, cursors, previous_deg):
    """The slow path: pose_at, then kinematics per joint; angle joints by cardinal weights."""
    out = np.array(previous_deg, dtype=float)
    for kset, cursor in zip(sets, cursors, strict=True):
        pose = kset.pose_at(cursor)
        weights = kset.key_weights(cursor)
        for j, name in enumerate(kset.joints):
            spec = FIGURE.joint(name)
            idx = [rig.index[s] for s in spec.servos]
            if spec.space == "angle":
                per_key = np.array([servo_angles_deg(spec.axes, k.rotations[j],
                                                     limits_deg=rig.limits_deg(spec.servos))
                                    for k in kset.keys])
                out[idx] = weights @ per_key
            else:
                out[idx] = servo_angles_deg(spec.axes, pose.rotations[j], out[idx],
                                            rig.limits_deg(spec.servos))
    return out


def test_layers_match_the_reference_path_and_leave_uncovered_servos():
    sets = [head_set(), arm_set()]
    rig = TickMath(FIGURE, sets)
    assert rig.servo_names == tuple(s.name for s in FIGURE.servos)
    rng = np.random.default_rng(1)
    previous = rng.uniform(-5, 5, len(rig.servo_names))
    for _ in range(20):
        cursors = rng.uniform(-1.2, 1.2, (2, 3))
        got = rig.angles_deg(cursors, previous)
        np.testing.assert_allclose(got, reference_angles(rig, sets, cursors, previous), atol=1e-9)
    only_head = TickMath(FIGURE, [head_set()])
    got = only_head.angles_deg([0.3, 0.1, 0.2], previous)
    arm_servos = [only_head.index[s] for j in ARM_JOINTS for s in FIGURE.joint(j).servos]
    np.testing.assert_array_equal(got[arm_servos], previous[arm_servos])


def test_keys_are_reproduced_in_ticks():
    rig = TickMath(FIGURE, [head_set()])
    zero = np.zeros(len(rig.servo_names))
    ticks, angles = rig.goal_ticks([1, 0, 0], zero)
    pan, tilt, jaw = (rig.index[s] for s in ("neck_pan", "neck_tilt", "jaw"))
    np.testing.assert_allclose(angles[[pan, tilt, jaw]], [60, 20, 30], atol=1e-9)
    np.testing.assert_allclose(ticks[[pan, tilt, jaw]],
                               2048 + np.array([60, 20, 30]) * 4096 / 360, atol=1e-7)
    # r_elbow has direction -1: its ticks run the other way.
    r_elbow = rig.index["r_elbow"]
    np.testing.assert_allclose(rig.angles_to_ticks(np.full(9, 10.0))[r_elbow],
                               2048 - 10 * 4096 / 360)
    np.testing.assert_allclose(rig.ticks_to_angles(ticks), angles, atol=1e-12)


def test_angle_space_blends_angles_not_rotations():
    keys = (KeyframeSet(("jaw",))
            .add("shut", [0, 0, 0], {"jaw": joint_rotation("x", [0])})
            .add("open", [1, 0, 0], {"jaw": joint_rotation("x", [35])}))
    rig = TickMath(FIGURE, [keys])
    jaw = rig.index["jaw"]
    for t in np.linspace(0, 1, 7):
        assert rig.angles_deg([t, 0, 0], np.zeros(9))[jaw] == pytest.approx(35 * t, abs=1e-9)


def test_a_far_key_is_reached_inside_the_limits_not_by_the_short_way():
    # l_shoulder_pitch may turn -120..120: from -96 to 96 the short way is -264.
    keys = (KeyframeSet(("l_shoulder",))
            .add("back", [0, 0, 0], {"l_shoulder": joint_rotation("yx", [-96, 5])})
            .add("front", [1, 0, 0], {"l_shoulder": joint_rotation("yx", [96, 5])}))
    rig = TickMath(FIGURE, [keys])
    pitch = rig.index["l_shoulder_pitch"]
    angles = rig.angles_deg([0, 0, 0], np.zeros(9))
    assert angles[pitch] == pytest.approx(-96)
    assert rig.angles_deg([1, 0, 0], angles)[pitch] == pytest.approx(96)


def test_a_nan_previous_angle_does_not_stick():
    rig = TickMath(FIGURE, [head_set()])
    previous = np.zeros(9)
    previous[rig.index["neck_pan"]] = np.nan
    got = rig.angles_deg([1, 0, 0], previous)
    assert got[rig.index["neck_pan"]] == pytest.approx(60)


def test_previous_angles_choose_the_branch():
    keys = KeyframeSet(("neck",)).add("back", [0, 0, 0], {"neck": joint_rotation("zy", [178, 5])})
    rig = TickMath(FIGURE, [keys])
    previous = np.zeros(9)
    previous[rig.index["neck_pan"]] = -170.0
    got = rig.angles_deg([0, 0, 0], previous)
    assert got[rig.index["neck_pan"]] == pytest.approx(-182.0)


def test_pose_from_ticks_round_trips_for_teach():
    rig = TickMath(FIGURE, [head_set(), arm_set()])
    rng = np.random.default_rng(3)
    angles = np.array([rng.uniform(s.min_deg, s.max_deg) for s in FIGURE.servos])
    ticks = rig.angles_to_ticks(angles)
    joints = ("neck", "jaw", *ARM_JOINTS)
    rotations, root = rig.pose_from_ticks(ticks, joints)
    for j, name in enumerate(joints):
        spec = FIGURE.joint(name)
        idx = [rig.index[s] for s in spec.servos]
        np.testing.assert_allclose(rotations[j], joint_rotation(spec.axes, angles[idx]), atol=1e-12)
        np.testing.assert_allclose(servo_angles_deg(spec.axes, rotations[j], angles[idx]),
                                   angles[idx], atol=1e-9)
    np.testing.assert_array_equal(root, np.zeros(3))


ROOTED = """\
name = "lift"
[buses.b]
protocol = "feetech-sts"
port = "/dev/null"
baudrate = 1000000
[servos.pan]
bus = "b"
id = 1
model = "STS3215"
zero = 2048
direction = 1
min_deg = -90.0
max_deg = 90.0
max_speed_dps = 200.0
[servos.lift]
bus = "b"
id = 2
model = "STS3215"
zero = 2048
direction = -1
min_deg = -170.0
max_deg = 170.0
max_speed_dps = 200.0
[joints.turn]
axes = "z"
servos = ["pan"]
[root]
axes = "z"
servos = ["lift"]
deg_per_unit = [360.0]
"""


def test_root_translation_drives_its_servo(tmp_path):
    path = tmp_path / "lift.toml"
    path.write_text(ROOTED)
    profile = load_profile(path)
    keys = (KeyframeSet(("turn",))
            .add("low", [0, 0, 0], {"turn": np.eye(3)}, root=[0, 0, -0.25])
            .add("high", [1, 0, 0], {"turn": joint_rotation("z", [45])}, root=[0.1, 0, 0.25]))
    rig = TickMath(profile, [keys])
    ticks, angles = rig.goal_ticks([0.5, 0, 0], np.zeros(2))
    assert angles[1] == pytest.approx(0.0, abs=1e-9)
    ticks, angles = rig.goal_ticks([1, 0, 0], np.zeros(2))
    np.testing.assert_allclose(angles, [45.0, 90.0], atol=1e-9)
    assert ticks[1] == pytest.approx(2048 - 1024)
    rotations, root = rig.pose_from_ticks(ticks, ["turn"])
    np.testing.assert_allclose(root, [0, 0, 0.25], atol=1e-12)
    np.testing.assert_allclose(rotations[0], joint_rotation("z", [45]), atol=1e-12)
    with pytest.raises(ProfileError, match="root_set 1 is not one of the 1 keyframe sets"):
        TickMath(profile, [keys], root_set=1)
    teach = TickMath(profile, [])  # teach mode: no sets yet, only the way back
    np.testing.assert_array_equal(teach.angles_deg([0, 0, 0], [5.0, -7.0]), [5.0, -7.0])
    np.testing.assert_allclose(teach.pose_from_ticks(ticks, ["turn"])[1], [0, 0, 0.25])


def test_coverage_and_shape_errors():
    with pytest.raises(ProfileError, match=r"dxl_figure\.toml: keyframe set 1 names joint 'tail', "
                                           r"which profile 'dxl_figure' does not have"):
        TickMath(FIGURE, [head_set(), KeyframeSet(("tail",)).add("a", [0, 0, 0], [np.eye(3)])])
    with pytest.raises(ProfileError, match="joint 'neck' is covered by keyframe sets 0 and 1"):
        TickMath(FIGURE, [head_set(), head_set()])
    # Given the sets' files, the error names the file to fix, and the profile.
    tail = KeyframeSet(("tail",)).add("a", [0, 0, 0], [np.eye(3)])
    with pytest.raises(ProfileError, match=r"^keys/tail\.json: names joint 'tail', which profile "
                                           r"'dxl_figure' \(.*dxl_figure\.toml\) does not have") as info:
        TickMath(FIGURE, [head_set(), tail], sources=["keys/head.json", "keys/tail.json"])
    assert info.value.path == "keys/tail.json"
    with pytest.raises(ProfileError, match=r"^b\.json: joint 'neck' is also in a\.json; each joint "
                                           r"may come from one set only"):
        TickMath(FIGURE, [head_set(), head_set()], sources=["a.json", "b.json"])
    with pytest.raises(ProfileError, match=r"^a\.json: joint 'neck' is covered twice: this "
                                           r"file is given as keyframe sets 0 and 1; each joint"):
        TickMath(FIGURE, [head_set(), head_set()], sources=["a.json", "a.json"])
    with pytest.raises(ValueError, match="2 keyframe sets but 1 source"):
        TickMath(FIGURE, [head_set(), arm_set()], sources=["a.json"])
    rig = TickMath(FIGURE, [head_set(), arm_set()])
    with pytest.raises(ValueError, match=r"one cursor per keyframe set, shape \(2, 3\)"):
        rig.angles_deg(np.zeros((3, 3)), np.zeros(9))
    with pytest.raises(ValueError, match="previous angles for 9 servos"):
        rig.angles_deg(np.zeros(3), np.zeros(4))


def test_32_keys_far_outside_the_key_box_match_the_reference():
    sets = [arm_set(32)]
    rig = TickMath(FIGURE, sets)
    rng = np.random.default_rng(5)
    angles = np.zeros(9)
    for cursor in rng.uniform(-3, 3, (30, 3)):
        expected = reference_angles(rig, sets, [cursor], angles)
        ticks, angles = rig.goal_ticks(cursor, angles)
        np.testing.assert_allclose(angles, expected, atol=1e-8)
        np.testing.assert_allclose(ticks, rig.angles_to_ticks(expected), atol=1e-6)


def test_a_nearly_degenerate_blend_takes_the_svd_path_and_matches_the_reference():
    # Half way between a rotation and its half turn the blend is diag(δ, δ, 1): the
    # quaternion polar factor gives up there and the kernel's SVD takes over.
    keys = (KeyframeSet(("neck",))
            .add("ahead", [0, 0, 0], {"neck": joint_rotation("zy", [0, 0])})
            .add("behind", [1, 0, 0], {"neck": joint_rotation("zy", [180, 0])}))
    rig = TickMath(FIGURE, [keys])
    previous = np.zeros(9)
    for t in (0.49999, 0.50001, 0.3):
        np.testing.assert_allclose(rig.angles_deg([t, 0, 0], previous),
                                   reference_angles(rig, [keys], [[t, 0, 0]], previous),
                                   atol=1e-9)


def test_a_one_axis_joint_with_off_axis_keys_still_takes_the_polar_factor():
    # Keys that turn the elbow off its axis too: the twist of the blend itself would differ.
    tilted = joint_rotation("yx", [50.0, 30.0])
    keys = (KeyframeSet(("l_elbow",))
            .add("a", [0, 0, 0], {"l_elbow": joint_rotation("y", [10.0])})
            .add("b", [1, 0, 0], {"l_elbow": tilted})
            .add("c", [0, 1, 0], {"l_elbow": joint_rotation("y", [90.0])}))
    rig = TickMath(FIGURE, [keys])
    rng = np.random.default_rng(3)
    for cursor in rng.uniform(-1, 1, (10, 3)):
        np.testing.assert_allclose(rig.angles_deg(cursor, np.zeros(9)),
                                   reference_angles(rig, [keys], [cursor], np.zeros(9)),
                                   atol=1e-9)


def test_any_cursor_array_runs_the_one_compiled_kernel():
    from driver.tickmath import _tick

    rig = TickMath(FIGURE, [head_set(), arm_set()])
    cursors = np.array([[0.3, 0.1, 0.2], [-0.4, 0.5, 0.0]])
    expected = rig.goal_ticks(cursors, np.zeros(9))
    frozen = cursors.copy()
    frozen.flags.writeable = False
    previous = np.zeros(9)
    previous.flags.writeable = False
    for variant in (frozen, np.asfortranarray(cursors), cursors.astype(np.float32),
                    cursors.tolist()):
        got = rig.goal_ticks(variant, previous)
        np.testing.assert_allclose(got, expected, atol=1e-5 if variant is not cursors else 0)
    assert len(_tick.signatures) == 1
    # Fresh arrays every tick: the caller may keep them while the next tick runs.
    first = rig.goal_ticks(cursors[0], previous)
    rig.goal_ticks(cursors[1], previous)
    np.testing.assert_array_equal(first[1], rig.angles_deg(cursors[0], previous))
    # Given no files, the refusal says which of its sets, and that there is no file to name.
    with pytest.raises(KeyframeError, match=r"^keyframe set 0 of 2 \(the rig was given no file "
                                            r"names\): cursor \[nan, 0.0, 0.0\] is not "
                                            "finite; pass numbers"):
        rig.goal_ticks([np.nan, 0, 0], previous)


def test_a_cursor_out_of_the_keys_reach_is_refused_as_pose_at_refuses_it():
    # Straight to the rig (not through the live loop's box): refused with pose_at's own
    # words and the set's file, and nothing is computed; just inside the reach the tick
    # is the finite extrapolation, as pose_at's.
    keys = head_set()
    rig = TickMath(FIGURE, [head_set(), arm_set()], sources=["head.json", "arms.json"])
    previous = np.zeros(9)
    reach = REACH_RATIO * keys.layout().size
    far = np.array([2.0 * reach, 0.0, 0.0])
    with pytest.raises(KeyframeError) as pose_at_refusal:
        keys.pose_at(far)
    with pytest.raises(KeyframeError) as refusal:
        rig.goal_ticks([far, [0.0, 0.0, 0.0]], previous)
    assert str(refusal.value) == f"head.json: {pose_at_refusal.value}"
    with pytest.raises(KeyframeError, match=r"^arms.json: cursor \[0.0, -1e\+200, 0.0\] is "
                                            r"more than 1e\+06 times the layout's size"):
        rig.goal_ticks([[0.0, 0.0, 0.0], [0.0, -1e200, 0.0]], previous)
    # 1e200 used to give a NaN jaw angle (the squared distances overflow).
    near = np.array([0.5 * reach, 0.0, 0.0])
    head = TickMath(FIGURE, [keys])
    ticks, angles = head.goal_ticks(near, previous)
    assert np.all(np.isfinite(ticks))
    np.testing.assert_allclose(angles, reference_angles(head, [keys], [near], previous),
                               atol=1e-6)


def test_play_of_an_edited_recording_with_a_far_cursor_is_refused_naming_it(tmp_path):
    # A recording edited by hand (or cut off mid-number and mended badly): with no
    # [cursor] box, playback's box takes in the whole path, so the far cursor reaches the
    # rig as it is and `play --export` refuses it naming the cursor; with the profile's
    # box, the live `play` keeps it inside the box and so does the export.
    import dataclasses

    from driver.play import recorded_cursors, servo_tracks
    from spatialkey.performance import (
        PerformanceError,
        PerformanceWriter,
        RecordedLayer,
        new_header,
    )

    servos = [f"{s.bus}:{s.id}" for s in FIGURE.servos]
    header = new_header(profile=FIGURE.name, rate_hz=100.0, servos=servos, layers=[
        RecordedLayer("head", "head.json", "0" * 64, ("neck", "jaw"), "figure8")])

    def recording(name, xs):
        path = tmp_path / name
        with PerformanceWriter(path, header) as w:
            for i, x in enumerate(xs):
                w.write_tick(i / 100, [[x, 0.0, 0.0]], [0], dict.fromkeys(servos, 2048))
            w.close("exit", "ran its 0.04 s", t_s=0.04)
        return recorded_cursors([path], 1)

    edited = recording("edited.jsonl", [0.0, 0.2, 3e9, 0.1])
    no_box = dataclasses.replace(FIGURE, cursor_box=None)
    with pytest.raises(KeyframeError, match=r"cursor \[3000000000.0, 0.0, 0.0\] is more than "
                                            r"1e\+06 times the layout's size \(1.41\)"):
        servo_tracks(no_box, [head_set()], edited)
    # A cursor that is not a number is the reader's to refuse, naming the line, before
    # any playback or export sees it.
    with pytest.raises(PerformanceError, match=r"nan.jsonl, line 3: the tick's 'cursor' must "
                                               r"be finite numbers, got \[nan, 0.0, 0.0\]"):
        recording("nan.jsonl", [0.0, np.nan, 0.1, 0.1])
    high_x = FIGURE.cursor_box[1][0]
    _, at_edge = servo_tracks(FIGURE, [head_set()], recording("edge.jsonl",
                                                              [0.0, 0.2, high_x, 0.1]))
    _, boxed = servo_tracks(FIGURE, [head_set()], edited)
    np.testing.assert_array_equal(boxed, at_edge)


def test_the_live_loops_rig_names_each_set_by_its_file():
    # make_tick_math (perform, play, view, demo and the live loop build their rig with it) gives
    # the rig the sets' files: a far cursor's refusal, and a set that does not fit, name
    # the file, not "keyframe set 0".
    from driver.live import make_tick_math

    rig = make_tick_math(FIGURE, [head_set(), arm_set()], ["keys/head.json", Path("keys/arms.json")])
    previous = np.zeros(9)
    with pytest.raises(KeyframeError, match=r"^keys/arms\.json: cursor \[0.0, 1e\+200, 0.0\] "
                                            r"is more than 1e\+06 times the layout's size"):
        rig.goal_ticks([[0.0, 0.0, 0.0], [0.0, 1e200, 0.0]], previous)
    with pytest.raises(KeyframeError, match=r"^keys/head\.json: cursor \[inf, 0.0, 0.0\] is not "
                                            r"finite"):
        rig.goal_ticks([[np.inf, 0.0, 0.0], [0.0, 0.0, 0.0]], previous)
    tail = KeyframeSet(("tail",)).add("a", [0, 0, 0], [np.eye(3)])
    with pytest.raises(ProfileError, match=r"^keys/tail\.json: names joint 'tail', which profile "
                                           r"'dxl_figure' \(.*dxl_figure\.toml\) does not have"):
        make_tick_math(FIGURE, [head_set(), tail], ["keys/head.json", "keys/tail.json"])


def test_first_refused_finds_on_a_path_what_the_tick_refuses():
    # The check `play` runs on a whole recording before anything moves: the same cursors
    # as the compiled tick refuses, no more, and the first of them.
    rig = TickMath(FIGURE, [head_set(), arm_set()], sources=["head.json", "arms.json"])
    reach = REACH_RATIO * head_set().layout().size
    mean = np.mean([k.cursor for k in head_set().keys], axis=0)
    rng = np.random.default_rng(7)
    # Either side of the reach on each axis (by a part in 1e6), and some not finite.
    path = mean + reach * rng.choice([-1, 1], (40, 3)) * rng.uniform(0.999999, 1.000001, (40, 3))
    path[rng.integers(0, 40, 3), rng.integers(0, 3, 3)] = [np.nan, np.inf, -np.inf]
    refused = []
    for row, cursor in enumerate(path):
        try:
            rig.goal_ticks([cursor, [0.0, 0.0, 0.0]], np.zeros(9))
        except KeyframeError:
            refused.append(row)
    assert 0 < len(refused) < len(path)  # both kinds are on the path
    assert rig.first_refused(0, path)[0] == refused[0]
    for row in range(len(path)):
        got = rig.first_refused(0, path[row:row + 1])
        assert (got is not None) == (row in refused), (row, path[row])
        if got is not None:
            assert got[1] == ("not finite" if not np.all(np.isfinite(path[row])) else
                              f"more than 1e+06 times the layout's size ({reach / REACH_RATIO:.3g}) "
                              "from the keys")
    assert rig.first_refused(0, path[[r for r in range(len(path)) if r not in refused]]) is None
    assert rig.first_refused(1, np.zeros((5, 3))) is None


def test_ticker_step_is_goal_ticks_then_safety_step_in_one_call():
    # The Ticker runs the rig's angles, ticks and safety's ramp in one compiled call, on
    # tables packed from every layer: tick for tick, it is the two-step path exactly.
    from driver import safety
    from driver.tickmath import Ticker

    sets = [head_set(), arm_set()]
    rig = TickMath(FIGURE, sets)
    limits = safety.Limits.from_profile(FIGURE)
    start = safety.start(limits, rig.zero_ticks)
    ticker = Ticker(rig, start)
    state, previous = start, rig.ticks_to_angles(start.position_ticks)
    rng = np.random.default_rng(5)
    for k in range(60):
        cursors = rng.uniform(-1.5, 1.5, (2, 3)) if k % 7 else rng.uniform(-1, 1, 3)
        dt_s = [0.01, 0.0, 0.2, -0.01][k % 4]  # late ticks and a clock that went back too
        goal, previous = rig.goal_ticks(cursors, previous)
        state = safety.step(state, goal, dt_s)
        got = ticker.step(cursors, dt_s)
        np.testing.assert_array_equal(got.position_ticks, state.position_ticks)
        np.testing.assert_array_equal(got.command_ticks, state.command_ticks)
        np.testing.assert_array_equal(ticker.previous_deg, previous)
        assert got.command_ticks.dtype == np.int64 and not got.command_ticks.flags.writeable
        assert not got.position_ticks.flags.writeable and got.limits is limits
    # A refused cursor changes nothing: the next tick goes on from the same state.
    before, angles = ticker.state, ticker.previous_deg
    with pytest.raises(KeyframeError, match=r"^keyframe set 1 of 2 .*cursor \[0.0, nan, 0.0\] "
                                            "is not finite"):
        ticker.step([[0.1, 0.2, 0.3], [0.0, np.nan, 0.0]], 0.01)
    assert ticker.state is before
    np.testing.assert_array_equal(ticker.previous_deg, angles)
    ticker.touch([0.9, 0.9, 0.9])  # thrown away
    assert ticker.state is before
    np.testing.assert_array_equal(ticker.previous_deg, angles)


def test_the_ticks_kernel_allocates_nothing():
    # Its blend, rotations and kinematics work in the ticker's (or the call's) own buffer:
    # the compiled code allocates nothing a tick (numba counts its allocations only when
    # started so, hence the child process). Before, each layer's call allocated six arrays.
    import os
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(f"""
        import numba
        import numpy as np
        from numba.core.runtime import rtsys
        from driver import safety
        from driver.profile import load_profile
        from driver.tickmath import TickMath, Ticker
        from tests.driver.test_tickmath import arm_set, head_set
        figure = load_profile({str(SHIPPED / "dxl_figure.toml")!r})
        rig = TickMath(figure, [head_set(), arm_set()])
        ticker = Ticker(rig, safety.start(safety.Limits.from_profile(figure), rig.zero_ticks))
        cursors = np.array([[0.3, 0.1, 0.2], [-0.4, 0.5, 0.0]])
        @numba.njit
        def nothing(a, b, c, d, e, f, g, h):  # the tick kernel's eight array arguments
            pass

        def allocations(call):
            call()
            before = rtsys.get_allocation_stats().alloc
            for _ in range(20):
                call()
            return rtsys.get_allocation_stats().alloc - before

        a = np.zeros(3)
        # Passing an array in costs numba one allocation (its wrapper); nothing else may.
        print(allocations(lambda: nothing(a, a, a, a, a, a, a, a)),
              allocations(lambda: ticker.step(cursors, 0.01)),
              allocations(lambda: rig.goal_ticks(cursors, ticker.previous_deg)))
    """)
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=root, timeout=600,
                          env=dict(os.environ, NUMBA_NRT_STATS="1", PYTHONPATH=str(root)))
    assert done.returncode == 0, done.stderr[-3000:]
    passing, step, goal_ticks = map(int, done.stdout.split())
    assert step == goal_ticks == passing, done.stdout


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_one_axis_joints_blend_their_twist_and_match_the_reference(axis, tmp_path):
    # A one-axis joint whose keys all turn about its axis blends only the two sums its
    # twist is read from; keys far apart (up to ±165°, across ±180 between them) and
    # cursors beyond the keys give the reference's angles, and each key exactly.
    from driver.bench._synthetic import profile_text

    path = tmp_path / "twist.toml"
    path.write_text(profile_text([axis, "zy" if axis != "z" else "xy"]))
    profile = load_profile(path)
    rng = np.random.default_rng(ord(axis))
    keys = KeyframeSet(("j0", "j1"))
    twists = [0.0, 165.0, -165.0, 90.0, -120.0, 30.0]
    for k, twist in enumerate(twists):
        keys = keys.add(f"k{k}", rng.uniform(-1, 1, 3), {
            "j0": joint_rotation(axis, [twist]),
            "j1": joint_rotation(profile.joint("j1").axes, rng.uniform(-60, 60, 2))})
    rig = TickMath(profile, [keys])
    limits = rig.limits_deg(profile.joint("j0").servos)
    for k, twist in zip(keys.keys, twists, strict=True):
        assert rig.angles_deg(k.cursor, np.zeros(3))[0] == pytest.approx(twist, abs=1e-9)
    for cursor in rng.uniform(-2, 2, (30, 3)):
        pose = keys.pose_at(cursor, compiled=False)
        expected = servo_angles_deg(axis, pose.rotations[0], [0.0], limits)
        np.testing.assert_allclose(rig.angles_deg(cursor, np.zeros(3))[:1], expected,
                                   atol=1e-9)


def test_the_ticks_polar_factor_on_identity_half_turns_and_reflected_blends():
    # Keys at I, a half turn about x and one about y: blends between them are reflections
    # (det < 0) over much of the triangle, near-degenerate on its edges, and I at a key.
    # Every tick solves the reference's nearest rotation (SVD, pose_at(compiled=False)).
    half_x, half_y = joint_rotation("x", [180.0]), joint_rotation("y", [180.0])
    keys = (KeyframeSet(("neck",)).add("rest", [0, 0, 0], {"neck": np.eye(3)})
            .add("x", [1, 0, 0], {"neck": half_x}).add("y", [0, 1, 0], {"neck": half_y}))
    rig = TickMath(FIGURE, [keys])
    neck = [rig.index[s] for s in FIGURE.joint("neck").servos]
    previous = np.zeros(9)
    np.testing.assert_allclose(rig.angles_deg([0, 0, 0], previous), np.zeros(9), atol=1e-12)
    rng = np.random.default_rng(9)
    reflected = 0
    for cursor in [*rng.uniform(-0.2, 1.2, (40, 2)), [0.3, 0.45], [0.5, 0.0]]:
        cursor = [*cursor, 0.0]
        w = keys.key_weights(cursor)
        blend = w[0] * np.eye(3) + w[1] * half_x + w[2] * half_y
        s = np.linalg.svd(blend, compute_uv=False)
        if s[1] + np.sign(np.linalg.det(blend)) * s[2] < 1e-6 * s[0]:
            continue  # the nearest rotation is not unique there: nothing to compare
        reflected += np.linalg.det(blend) < 0
        pose = keys.pose_at(cursor, compiled=False)
        expected = servo_angles_deg("zy", pose.rotations[0], previous[neck],
                                    rig.limits_deg(FIGURE.joint("neck").servos))
        got = rig.angles_deg(cursor, previous)[neck]
        np.testing.assert_allclose(joint_rotation("zy", got), joint_rotation("zy", expected),
                                   atol=1e-9)
    assert reflected >= 5

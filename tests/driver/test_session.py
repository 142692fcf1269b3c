"""The session helpers the commands share (`driver.session`)."""

from pathlib import Path

import numpy as np
import pytest

from driver.session import CursorBoxWarning, cursor_box, input_config

FIGURE = Path(__file__).resolve().parents[2] / "hw_profiles" / "dxl_figure.toml"


def test_cursor_box_without_a_profile_box_is_the_keys_bounding_box_padded(tmp_path):
    from driver.bench.loop import _keys, _profile

    profile = _profile(tmp_path, 2)  # no [cursor] table
    assert profile.cursor_box is None
    lo, hi = cursor_box(profile, [_keys(profile)])  # keys span -1..1, -1..1, 0..1
    np.testing.assert_allclose(lo, [-1.2, -1.2, -0.2])
    np.testing.assert_allclose(hi, [1.2, 1.2, 1.2])
    assert cursor_box(profile) is None  # no keys either: the input's default box
    config = input_config(profile, [_keys(profile)])
    assert config.box_min == pytest.approx((-1.2, -1.2, -0.2))


def test_cursor_box_of_the_profile_warns_about_keys_it_leaves_out(tmp_path):
    from driver.kinematics import joint_rotation
    from driver.profile import load_profile
    from spatialkey import KeyframeSet

    profile = load_profile(FIGURE)
    lo, hi = profile.cursor_box
    rest = {j.name: joint_rotation(j.axes, [0.0] * len(j.axes)) for j in profile.joints}
    far = [hi[0] + 1.0, 0.0, 0.0]
    keys = (KeyframeSet(tuple(rest)).add("home", [0.0, 0.0, 0.0], rest)
            .add("far_right", far, rest))
    with pytest.warns(CursorBoxWarning, match=r"dxl_figure.toml: key\(s\) far_right lie outside "
                                              r"the \[cursor\] box"):
        box = cursor_box(profile, [keys])
    np.testing.assert_array_equal(box[0], lo)
    np.testing.assert_array_equal(box[1], hi)


def test_the_keys_box_keeps_figure8_inside_what_was_taught(tmp_path):
    # The shipped figure's keys span less than its [cursor] box; the figure-eight swept the
    # whole box, so the pose was extrapolated past the keys (neck_pan -46.7 deg where -30
    # was taught). By default it now keeps to the keys' own box; a live input keeps the
    # profile's unless told (--box keys).
    from driver.session import open_input
    from spatialkey import KeyframeSet

    profile = load_profile(FIGURE)
    keys = KeyframeSet.load(FIGURE.parents[1] / "spatialkey" / "examples" / "figure_keys.json")
    cursors = np.stack([k.cursor for k in keys.keys])
    lo, hi = cursor_box(profile, [keys], "keys")
    np.testing.assert_array_equal(lo, cursors.min(axis=0))
    np.testing.assert_array_equal(hi, cursors.max(axis=0))
    assert np.any(lo > profile.cursor_box[0]) or np.any(hi < profile.cursor_box[1])
    now = [0.0]
    with open_input("figure8", profile, clock=lambda: now[0], key_sets=[keys]) as path:
        seen = []
        for step in range(800):  # one 8 s period at 100 Hz
            now[0] = step / 100
            seen.append(path.poll(now[0]).cursor)
    seen = np.array(seen)
    assert np.all(seen >= lo - 1e-12) and np.all(seen <= hi + 1e-12)
    span = (seen.max(axis=0) - seen.min(axis=0))[:2]
    assert np.all(span >= 0.7 * (hi - lo)[:2])  # it still sweeps most of the keys' box
    with pytest.raises(ValueError, match="unknown cursor box 'hull'"):
        cursor_box(profile, [keys], "hull")


def load_profile(path):
    from driver.profile import load_profile as load

    return load(path)


def test_the_keys_box_of_keys_on_a_line_has_room_on_every_side():
    # A jaw of two keys, closed at x = 0 and open at x = 1: its keys' box was flat on y and
    # z, and a flat box was refused (min below max), so --box keys could not drive it.
    from driver.input.config import InputConfig
    from spatialkey import KeyframeSet

    profile = load_profile(FIGURE)
    eye = np.eye(3)
    keys = (KeyframeSet(("jaw",)).add("closed", [0.0, 0.0, 0.0], {"jaw": eye})
            .add("open", [1.0, 0.0, 0.0], {"jaw": eye}))
    lo, hi = cursor_box(profile, [keys], "keys")
    np.testing.assert_allclose(lo, [0.0, -0.1, -0.1])
    np.testing.assert_allclose(hi, [1.0, 0.1, 0.1])
    InputConfig().with_box((lo, hi))  # a box an input takes

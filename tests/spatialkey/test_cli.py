"""``spatialkey pose``, ``keys`` and ``import-seed``, through the real entry point."""

import json
import subprocess
import sys
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest

from driver.cli import main
from spatialkey import KeyframeSet

FIGURE = str(files("spatialkey") / "examples" / "figure_keys.json")
SEED = str(Path(__file__).parent / "data" / "SpatialKeyFrame.txt")


def test_pose_json_is_one_object_per_cursor(capsys):
    assert main(["pose", FIGURE, "0.1", "0.2", "0.3", "-1", "0", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [o["cursor"] for o in out] == [[0.1, 0.2, 0.3], [-1.0, 0.0, 0.0]]
    ks = KeyframeSet.load(FIGURE)
    for o in out:
        assert set(o) == {"cursor", "root", "rotations"}
        assert list(o["rotations"]) == list(ks.joints)
        pose = ks.pose_at(o["cursor"])
        np.testing.assert_allclose([o["rotations"][j] for j in ks.joints], pose.rotations,
                                   atol=1e-15)
        np.testing.assert_allclose(o["root"], pose.root, atol=1e-15)
    # At a key's cursor the key's own pose comes back.
    np.testing.assert_allclose(out[1]["rotations"]["neck"], ks.get("look_left").rotations[0],
                               atol=1e-9)


def test_pose_text_names_joints_and_strongest_keys(capsys):
    assert main(["pose", FIGURE, "1", "0", "0"]) == 0
    out = capsys.readouterr().out
    assert "largest shares of the pose: look_right 100%" in out
    assert all(j in out for j in KeyframeSet.load(FIGURE).joints)


def test_pose_method_is_selectable(capsys):
    assert main(["pose", FIGURE, "0.4", "0.4", "0.4", "--json", "--method", "gram-schmidt"]) == 0
    gs = json.loads(capsys.readouterr().out)[0]["rotations"]["l_shoulder"]
    main(["pose", FIGURE, "0.4", "0.4", "0.4", "--json"])
    polar = json.loads(capsys.readouterr().out)[0]["rotations"]["l_shoulder"]
    assert 1e-3 < np.abs(np.array(gs) - polar).max() < 0.2


def test_pose_needs_coordinates_in_threes(capsys):
    assert main(["pose", FIGURE, "1", "2"]) == 1
    assert "cursor positions come in threes (X Y Z); got 2 numbers" in capsys.readouterr().err


def test_pose_of_a_bad_file_names_file_and_key(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "spatialkey.keyframes/1", "joints": ["a"],
                               "keyframes": [{"name": "k", "cursor": [0, 0],
                                              "rotations": {"a": {"quat_xyzw": [0, 0, 0, 1]}}}]}))
    assert main(["pose", str(bad), "0", "0", "0"]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "keyframes[0].cursor" in err and "must be 3 numbers" in err


def test_keys_lists_keys_and_checks_the_layout(capsys):
    assert main(["keys", FIGURE]) == 0
    out = capsys.readouterr().out
    assert "8 keys" in out and "look_left" in out
    assert "rank 3" in out
    assert "closest pair: look_right and point" in out
    assert "condition number:" in out


def test_keys_warns_about_a_flat_layout(tmp_path, capsys):
    ks = KeyframeSet.load(FIGURE)
    for k in ks.keys:
        ks = ks.move(k.name, [k.cursor[0], k.cursor[1], 0.0])
    ks.save(tmp_path / "flat.json")
    assert main(["keys", str(tmp_path / "flat.json")]) == 0
    out = capsys.readouterr().out
    assert "rank 2, the keys span a plane" in out and "add a key off it" in out


def test_import_seed_writes_a_keyframe_file(tmp_path, capsys):
    target = tmp_path / "seed.json"
    assert main(["import-seed", SEED, str(target), "--joint", "head"]) == 0
    assert "4 keys for joint 'head'" in capsys.readouterr().out
    ks = KeyframeSet.load(target)
    assert ks.joints == ("head",) and len(ks) == 4


def test_keys_blames_a_nearly_flat_layout_not_close_keys(tmp_path, capsys):
    out = _keys_of(_thinned(0.005), tmp_path, capsys)
    assert "rank 3" in out and "keys nearly in a plane: " in out, out
    assert "add a key off it to control that direction" in out
    assert "near the close keys" not in out


def _thinned(z_scale: float) -> KeyframeSet:
    """The shipped figure's keys with their z squeezed: thinner the smaller `z_scale`."""
    ks = KeyframeSet.load(FIGURE)
    for k in ks.keys:
        ks = ks.move(k.name, [k.cursor[0], k.cursor[1], z_scale * k.cursor[2]])
    return ks


def _keys_of(ks: KeyframeSet, tmp_path, capsys) -> str:
    ks.save(tmp_path / "keys.json")
    assert main(["keys", str(tmp_path / "keys.json")]) == 0
    out = capsys.readouterr().out
    return out[out.index("\nlayout: "):]  # the check, not the file name (tmp_path has the test's)


def test_keys_says_nearly_flat_where_the_fit_starts_damping_and_by_how_much(tmp_path, capsys):
    from spatialkey.rbf import FLAT_SPREAD

    # Just above FLAT_SPREAD the fit is scipy's, undamped: no nearly-flat line (it still
    # swings hard along the thin spread, and says so). Just below it, and further down,
    # the line gives the spread and the share of the slope off the plane the fit keeps.
    above = _thinned(0.14)
    assert FLAT_SPREAD < above.layout().spread_ratio < 1.1 * FLAT_SPREAD
    out = _keys_of(above, tmp_path, capsys)
    assert "nearly in a plane" not in out and "damped" not in out, out
    assert "-- cursor moves along the thinnest spread swing the pose hard" in out, out
    for z_scale, kept in [(0.125, (0.7, 1.0)), (0.07, (0.2, 0.7)), (0.03, (0.0, 0.2))]:
        layout = _thinned(z_scale).layout()
        assert layout.spread_ratio < FLAT_SPREAD and kept[0] < layout.flat_slope_kept < kept[1]
        out = _keys_of(_thinned(z_scale), tmp_path, capsys)
        assert (f"keys nearly in a plane: the thinnest spread is {layout.spread_ratio:.1%} of "
                f"the widest, under the 10% where the fit starts damping slopes; off it the "
                f"pose's slope is damped to {layout.flat_slope_kept:.1%} of what the keys' "
                f"offsets from it give: add a key off it") in out, out
    assert "swing the pose hard" in _keys_of(_thinned(0.07), tmp_path, capsys)
    assert "swing the pose hard" not in _keys_of(_thinned(0.03), tmp_path, capsys)
    assert "nearly" not in _keys_of(_thinned(1.0), tmp_path, capsys)


def test_keys_says_all_but_mirrored_only_where_the_pose_is(tmp_path, capsys):
    # The stronger line: off the plane the weights are (nearly) those of the keys pressed
    # onto it, so the same step either side of it gives (nearly) the same pose.
    def asymmetry(ks):
        cursors = np.stack([k.cursor for k in ks.keys])
        normal = np.linalg.svd(cursors - cursors.mean(axis=0))[2][2]
        step = 0.1 * ks.layout().size * normal
        return max(np.abs(ks.key_weights(c + step) - ks.key_weights(c - step)).max()
                   for c in cursors)

    flat, thin = _thinned(0.005), _thinned(0.03)
    assert asymmetry(flat) < 0.1 < asymmetry(thin)
    out = _keys_of(flat, tmp_path, capsys)
    assert "-- off it the pose is all but mirrored about it (key weights within 0.0" in out, out
    assert "mirrored" not in _keys_of(thin, tmp_path, capsys)


def test_import_seed_refuses_to_overwrite_without_force(tmp_path, capsys):
    target = tmp_path / "seed.json"
    target.write_text("precious")
    assert main(["import-seed", SEED, str(target), "--joint", "head"]) == 1
    assert (f"{target} exists; write to a new file, or give --force to replace it"
            in capsys.readouterr().err)
    assert target.read_text() == "precious"
    assert main(["import-seed", SEED, str(target), "--joint", "head", "--force"]) == 0
    assert len(KeyframeSet.load(target)) == 4


def test_import_seed_into_a_missing_folder_names_the_target(tmp_path, capsys):
    target = tmp_path / "nope" / "seed.json"
    assert main(["import-seed", SEED, str(target), "--joint", "head"]) == 1
    err = capsys.readouterr().err
    assert f"cannot write {target}: the folder" in err and ".tmp" not in err, err


def test_pose_into_a_closed_pipe_exits_quietly():
    # ``spatialkey pose ... | head -1``: the reader leaves; no "Broken pipe" error, exit 141.
    coords = ["0.1", "0.2", "0.3"] * 3000
    proc = subprocess.Popen([sys.executable, "-m", "driver.cli", "pose", FIGURE, *coords],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.readline().startswith(b"cursor [+0.100")
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == 141
    assert err == b""


def test_import_seed_needs_a_joint(capsys):
    with pytest.raises(SystemExit):
        main(["import-seed", SEED, "out.json"])
    assert "--joint" in capsys.readouterr().err


def test_keys_and_pose_on_a_set_with_no_keys(tmp_path, capsys):
    KeyframeSet(("neck",)).save(tmp_path / "empty.json")
    assert main(["keys", str(tmp_path / "empty.json")]) == 0
    assert "0 keys" in capsys.readouterr().out
    assert main(["pose", str(tmp_path / "empty.json"), "0", "0", "0"]) == 1
    assert "has no keys; add one" in capsys.readouterr().err

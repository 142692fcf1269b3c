"""Keyframe files: round trip, kept unknown keys, atomic writes, one test per error, seed import."""

import copy
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from spatialkey import KeyframeError, KeyframeSet
from spatialkey.files import check_output, import_seed
from spatialkey.rotations import quat_xyzw_to_matrix
from tests.spatialkey.test_keyframes import random_set

DATA = Path(__file__).parent / "data"

GOOD = {
    "format": "spatialkey.keyframes/1",
    "joints": ["neck", "jaw"],
    "keyframes": [
        {"name": "rest", "cursor": [0, 0, 0], "root": [0, 0, 0],
         "rotations": {"neck": {"quat_xyzw": [0, 0, 0, 1]}, "jaw": {"matrix": [[1, 0, 0],
                                                                             [0, 1, 0],
                                                                             [0, 0, 1]]}}},
        {"name": "look", "cursor": [1, 0, 0], "root": [0, 0, 0.1],
         "rotations": {"neck": {"quat_xyzw": [0, 0, 0.5, 0.8660254037844386]},
                       "jaw": {"quat_xyzw": [0.2588190451025208, 0, 0, 0.9659258262890683]}}},
    ],
}


def write(tmp_path: Path, doc, name="keys.json") -> Path:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


def edited(edit) -> dict:
    doc = copy.deepcopy(GOOD)
    edit(doc)
    return doc


def test_load_reads_quaternions_and_matrices(tmp_path):
    ks = KeyframeSet.load(write(tmp_path, GOOD))
    assert ks.joints == ("neck", "jaw") and ks.names == ("rest", "look")
    np.testing.assert_allclose(ks.get("look").rotations[0],
                               quat_xyzw_to_matrix([0, 0, 0.5, 0.8660254037844386]), atol=1e-15)
    np.testing.assert_allclose(ks.get("rest").rotations[1], np.eye(3))
    np.testing.assert_allclose(ks.get("look").root, [0, 0, 0.1])


def test_root_may_be_left_out(tmp_path):
    ks = KeyframeSet.load(write(tmp_path, edited(lambda d: d["keyframes"][0].pop("root"))))
    np.testing.assert_array_equal(ks.get("rest").root, [0, 0, 0])


@pytest.mark.parametrize("rotation_format", ["quat_xyzw", "matrix"])
def test_save_load_round_trip(tmp_path, rotation_format):
    ks = random_set(6, spread_deg=170)
    path = tmp_path / "out.json"
    ks.save(path, rotation_format=rotation_format)
    back = KeyframeSet.load(path)
    assert back.joints == ks.joints and back.names == ks.names
    for a, b in zip(ks.keys, back.keys, strict=True):
        np.testing.assert_array_equal(a.cursor, b.cursor)
        np.testing.assert_array_equal(a.root, b.root)
        np.testing.assert_allclose(a.rotations, b.rotations, atol=1e-15)


def test_unknown_keys_are_kept_on_rewrite(tmp_path):
    doc = edited(lambda d: (d.update(author="ada", notes={"take": 3}),
                            d["keyframes"][1].update(color="#ff0000", tags=["wide"])))
    path = write(tmp_path, doc)
    ks = KeyframeSet.load(path).rename("rest", "home")
    ks.save(path)
    again = json.loads(path.read_text())
    assert again["author"] == "ada" and again["notes"] == {"take": 3}
    assert again["keyframes"][1]["color"] == "#ff0000" and again["keyframes"][1]["tags"] == ["wide"]
    assert again["keyframes"][0]["name"] == "home"
    assert list(again)[:3] == ["format", "joints", "keyframes"]


def test_saved_file_is_the_documented_format(tmp_path):
    path = tmp_path / "k.json"
    KeyframeSet.load(write(tmp_path, GOOD)).save(path)
    doc = json.loads(path.read_text())
    assert doc["format"] == "spatialkey.keyframes/1" and doc["joints"] == ["neck", "jaw"]
    key = doc["keyframes"][1]
    assert set(key) == {"name", "cursor", "root", "rotations"}
    np.testing.assert_allclose(key["rotations"]["neck"]["quat_xyzw"],
                               [0, 0, 0.5, 0.8660254037844386], atol=1e-15)


# --- atomic writes ----------------------------------------------------------------------------

def test_failure_mid_write_leaves_the_old_file(tmp_path, monkeypatch):
    path = write(tmp_path, GOOD)
    before = path.read_bytes()

    def disk_full(fd):
        raise OSError(28, "No space left on device")

    # The temp file has been written when fsync fails: a real failure in the middle of a save.
    monkeypatch.setattr(os, "fsync", disk_full)
    with pytest.raises(OSError, match="No space left"):
        random_set(4, joints=("neck", "jaw")).save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keys.json"]  # no temp file left


def test_failure_to_serialise_leaves_the_old_file(tmp_path):
    path = write(tmp_path, GOOD)
    before = path.read_bytes()
    ks = KeyframeSet.load(path)
    bad = KeyframeSet(ks.joints, ks.keys, {"callback": object()})
    with pytest.raises(TypeError):
        bad.save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keys.json"]


@pytest.fixture
def umask():
    """Set the process umask for a test (a plain open() takes 0666 less it)."""
    old = os.umask(0o022)
    yield os.umask
    os.umask(old)


@pytest.mark.parametrize("mode", [0o664, 0o640, 0o600, 0o644])
def test_a_rewritten_file_keeps_its_mode(tmp_path, mode):
    path = write(tmp_path, GOOD)
    path.chmod(mode)
    KeyframeSet.load(path).save(path)
    assert (path.stat().st_mode & 0o7777) == mode


@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_a_new_file_gets_the_mode_open_gives_under_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    random_set(2).save(tmp_path / "new.json")
    with open(tmp_path / "plain.txt", "w"):
        pass
    assert (tmp_path / "new.json").stat().st_mode & 0o7777 == mode
    assert (tmp_path / "plain.txt").stat().st_mode & 0o7777 == mode


def test_check_output_refuses_an_existing_file_without_force_and_an_input_always(tmp_path):
    path = write(tmp_path, GOOD)
    check_output(tmp_path / "new.json")  # nothing there: fine
    with pytest.raises(FileExistsError, match=rf"^{re.escape(str(path))} exists; export to a "
                                              r"new file, or give --force to replace it$"):
        check_output(path, verb="export")
    check_output(path, force=True, inputs=[tmp_path / "other.json"])
    link = tmp_path / "same.json"
    os.link(path, link)  # another name of the same file is still the input
    with pytest.raises(FileExistsError, match=r"same.json: that is one of this run's inputs; "
                                              r"record to a new file"):
        check_output(link, force=True, inputs=[path], verb="record")


def test_a_save_that_may_not_replace_leaves_a_file_that_appeared_meanwhile(tmp_path):
    path = write(tmp_path, "precious")
    with pytest.raises(FileExistsError, match=r"keys.json exists; write to a new file, or give "
                                              r"--force"):
        random_set(2).save(path, replace=False)
    assert path.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keys.json"]  # no temp file left
    random_set(2).save(tmp_path / "fresh.json", replace=False)
    assert len(KeyframeSet.load(tmp_path / "fresh.json")) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fresh.json", "keys.json"]


def test_save_into_a_missing_folder_names_the_target_not_the_temp_file(tmp_path):
    target = tmp_path / "nope" / "k.json"
    with pytest.raises(FileNotFoundError, match=r"cannot write .*k\.json: the folder .*nope "
                                                r"does not exist; create it") as e:
        random_set(2).save(target)
    assert ".tmp" not in str(e.value)


# --- one test per error message ---------------------------------------------------------------

def load_error(tmp_path, doc) -> str:
    path = write(tmp_path, doc)
    with pytest.raises(KeyframeError) as e:
        KeyframeSet.load(path)
    assert str(path) in str(e.value)
    return str(e.value)


def expect(tmp_path, doc, key: str | None, message: str):
    text = load_error(tmp_path, doc)
    if key is not None:
        assert f"key {key!r}" in text, text
    assert re.search(message, text), text


def test_error_not_json(tmp_path):
    expect(tmp_path, '{"format": x}', None, r"is not valid JSON \(line 1, column 12.*fix the "
                                            r"JSON there")


def test_error_truncated_json_says_the_file_is_cut_off(tmp_path):
    text = json.dumps(GOOD, indent=2)
    expect(tmp_path, text[: len(text) // 2], None, r"is not valid JSON \(line \d+.*the file is "
                                                   r"cut off: restore it")


def test_error_file_cut_inside_a_string_is_cut_off(tmp_path):
    expect(tmp_path, '{"format": "spatialkey.key', None, r"Unterminated string.*the file is cut off")


def test_error_empty_file(tmp_path):
    expect(tmp_path, "\n", None, r"is empty; a keyframe file holds a JSON object")


def test_utf8_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "bom.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(GOOD).encode())
    assert KeyframeSet.load(path).names == ("rest", "look")


def test_error_not_utf8_names_file_and_fix(tmp_path):
    path = tmp_path / "latin1.json"
    path.write_bytes(json.dumps(edited(lambda d: d["keyframes"][0].update(name="caf\u00e9")),
                                ensure_ascii=False).encode("latin-1"))
    with pytest.raises(KeyframeError, match=r"latin1\.json: is not UTF-8 text \(byte 0xe9 at "
                                            r"offset \d+\); save the file as UTF-8"):
        KeyframeSet.load(path)


def test_error_missing_file_names_it_and_the_fix(tmp_path):
    with pytest.raises(KeyframeError, match=r"missing\.json: no such keyframe file; check the "
                                            r"path"):
        KeyframeSet.load(tmp_path / "missing.json")


def test_error_folder_instead_of_a_file(tmp_path):
    with pytest.raises(KeyframeError, match=r": is a folder, not a keyframe file"):
        KeyframeSet.load(tmp_path)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_error_unreadable_file(tmp_path):
    path = write(tmp_path, GOOD)
    path.chmod(0)
    with pytest.raises(KeyframeError, match=r"keys\.json: cannot be read \(Permission denied\)"):
        KeyframeSet.load(path)


def test_error_not_an_object(tmp_path):
    expect(tmp_path, "[1, 2]", None, r"must hold a JSON object")


def test_error_wrong_format_tag(tmp_path):
    expect(tmp_path, edited(lambda d: d.update(format="spatialkey.keyframes/9")), "format",
           r"must be 'spatialkey.keyframes/1', got \"spatialkey.keyframes/9\"")


def test_error_missing_format_tag(tmp_path):
    expect(tmp_path, edited(lambda d: d.pop("format")), "format", r"got null")


def test_error_joints_not_a_list_of_names(tmp_path):
    expect(tmp_path, edited(lambda d: d.update(joints="neck")), "joints",
           r"must be a list of joint names")


def test_error_duplicate_joint(tmp_path):
    expect(tmp_path, edited(lambda d: d.update(joints=["neck", "jaw", "neck"])), "joints[2]",
           r"joint 'neck' is listed twice")


def test_error_keyframes_not_a_list(tmp_path):
    expect(tmp_path, edited(lambda d: d.update(keyframes={})), "keyframes",
           r"must be a list of keyframe objects")


def test_error_keyframe_not_an_object(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"].append(3)), "keyframes[2]",
           r"must be an object")


def test_error_missing_name(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][1].pop("name")), "keyframes[1].name",
           r"must be a non-empty string, got null")


def test_error_duplicate_names(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][1].update(name="rest")), "keyframes[1].name",
           r"'rest' is also the name of keyframes\[0\]")


def test_error_missing_cursor(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][0].pop("cursor")), "keyframes[0].cursor",
           r"is missing from keyframe 'rest'")


def test_error_cursor_wrong_shape(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][1].update(cursor=[1, 2])),
           "keyframes[1].cursor", r"must be 3 numbers \[x, y, z\], got \[1, 2\]")


def test_error_cursor_not_numbers(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][1].update(cursor=[1, "2", 3])),
           "keyframes[1].cursor", r"must be 3 numbers")


def test_error_cursor_non_finite(tmp_path):
    doc = json.dumps(GOOD).replace('"cursor": [1, 0, 0]', '"cursor": [1, NaN, 0]')
    expect(tmp_path, doc, "keyframes[1].cursor", r"must be finite numbers")


def test_error_root_wrong_shape(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][0].update(root=[[0, 0, 0]])),
           "keyframes[0].root", r"must be 3 numbers")


def test_error_root_non_finite(tmp_path):
    doc = json.dumps(GOOD).replace('"root": [0, 0, 0.1]', '"root": [0, 0, Infinity]')
    expect(tmp_path, doc, "keyframes[1].root", r"must be finite numbers")


def test_error_rotations_not_an_object(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][0].update(rotations=[])),
           "keyframes[0].rotations", r"must be an object \{joint: rotation\}")


def test_error_unknown_joint(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][1]["rotations"].update(
        tail={"quat_xyzw": [0, 0, 0, 1]})), "keyframes[1].rotations.tail",
        r"unknown joint 'tail'; the file's joints are neck, jaw")


def test_error_missing_joint(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][1]["rotations"].pop("jaw")),
           "keyframes[1].rotations", r"keyframe 'look' has no rotation for joint\(s\) jaw")


def test_error_rotation_entry_without_a_form(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][0]["rotations"].update(neck=[0, 0, 0, 1])),
           "keyframes[0].rotations.neck", r"exactly one of \"quat_xyzw\"")


def test_error_rotation_entry_with_both_forms(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][0]["rotations"]["jaw"].update(
        quat_xyzw=[0, 0, 0, 1])), "keyframes[0].rotations.jaw", r"exactly one of")


def test_error_rotation_entry_with_an_unknown_field(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][0]["rotations"]["jaw"].update(scale=2)),
           "keyframes[0].rotations.jaw.scale", r"is not a rotation field")


def test_error_quaternion_wrong_shape(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][1]["rotations"]["neck"].update(
        quat_xyzw=[0, 0, 1])), "keyframes[1].rotations.neck.quat_xyzw",
        r"must be 4 numbers \[x, y, z, w\]")


def test_error_quaternion_non_finite(tmp_path):
    doc = json.dumps(GOOD).replace('"quat_xyzw": [0, 0, 0, 1]', '"quat_xyzw": [0, 0, NaN, 1]')
    expect(tmp_path, doc, "keyframes[0].rotations.neck.quat_xyzw", r"must be finite numbers")


def test_error_quaternion_not_unit_length(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][1]["rotations"]["jaw"].update(
        quat_xyzw=[0, 0, 0.5, 0.9])), "keyframes[1].rotations.jaw.quat_xyzw",
        r"is not a unit quaternion \(length 1.02956, off 1 by more than 0.001\)")


def test_quaternion_rounded_to_seven_digits_is_accepted(tmp_path):
    path = write(tmp_path, edited(lambda d: d["keyframes"][1]["rotations"]["neck"].update(
        quat_xyzw=[0, 0, 0.5000002, 0.8660254])))
    assert KeyframeSet.load(path).names == ("rest", "look")


def test_error_zero_quaternion(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][1]["rotations"]["jaw"].update(
        quat_xyzw=[0, 0, 0, 0])), "keyframes[1].rotations.jaw.quat_xyzw", r"zero quaternion")


def test_error_matrix_wrong_shape(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][0]["rotations"]["jaw"].update(
        matrix=[[1, 0, 0], [0, 1, 0]])), "keyframes[0].rotations.jaw.matrix",
        r"must be 3 rows of 3 numbers")


def test_error_matrix_non_finite(tmp_path):
    doc = json.dumps(GOOD).replace("[0, 0, 1]]", "[0, 0, NaN]]")
    expect(tmp_path, doc, "keyframes[0].rotations.jaw.matrix", r"must be finite numbers")


def test_error_matrix_not_a_rotation(tmp_path):
    expect(tmp_path, edited(lambda d: d["keyframes"][0]["rotations"]["jaw"].update(
        matrix=[[1, 0, 0], [0, 1, 0], [0, 0, -1]])), "keyframes[0].rotations.jaw.matrix",
        r"is not a rotation .*orthonormal with det \+1")


def test_error_keys_at_the_same_place_name_both(tmp_path):
    def near_rest(d):
        d["keyframes"].append(copy.deepcopy(d["keyframes"][1]))
        d["keyframes"][2].update(name="blink", cursor=[0, 1e-9, 0])

    expect(tmp_path, edited(near_rest), "keyframes[2].cursor",
           r"keyframes 'rest' and 'blink' are at nearly the same cursor position, "
           r"\[0.0, 0.0, 0.0\] and \[0.0, 1e-09, 0.0\]: 1e-09 apart, under 1e-06 of the "
           r"layout's size \(1\), too close to blend between; move or remove one of them")


def test_error_unknown_rotation_format_on_save(tmp_path):
    with pytest.raises(ValueError, match=r"unknown rotation format 'euler'"):
        random_set(2).save(tmp_path / "k.json", rotation_format="euler")


# --- the seed's SpatialKeyFrame.txt -----------------------------------------------------------

def test_import_seed_file():
    ks = import_seed(DATA / "SpatialKeyFrame.txt", joint="head")
    assert ks.joints == ("head",)
    assert ks.names == ("key1", "key2", "key3", "key4")
    np.testing.assert_allclose(ks.get("key1").cursor, [1.083972, 0.7394111, -9.309])
    np.testing.assert_allclose(ks.get("key2").rotations[0], quat_xyzw_to_matrix(
        [0.5796403, 0.2554487, 0.3599544, -0.6849789]), atol=1e-15)
    # The seed's 3D example: first rotation entries of its two poses (its "HMatrix").
    assert ks.get("key3").rotations[0, 0, 0] == pytest.approx(-0.0625619, abs=1e-6)
    assert ks.get("key4").rotations[0, 0, 0] == pytest.approx(0.0661447, abs=1e-6)
    for k in ks.keys:
        np.testing.assert_allclose(ks.pose_at(k.cursor).rotations, k.rotations, atol=1e-9)


def test_imported_seed_set_saves_and_loads(tmp_path):
    ks = import_seed(DATA / "SpatialKeyFrame.txt", joint="head")
    ks.save(tmp_path / "seed.json")
    back = KeyframeSet.load(tmp_path / "seed.json")
    assert back.get("key2").extra == {"source_line": 5}


def seed_error(tmp_path, text: str, message: str):
    path = tmp_path / "SpatialKeyFrame.txt"
    path.write_text(text)
    with pytest.raises(KeyframeError, match=message) as e:
        import_seed(path, joint="head")
    assert str(path) in str(e.value)


def test_seed_error_cursor_first(tmp_path):
    seed_error(tmp_path, "Cursor[1, 2, 3]\n", r"line 1: expected a quaternion line")


def test_seed_error_missing_cursor(tmp_path):
    seed_error(tmp_path, "[0, 0, 0, 1]\n[0, 0, 0, 1]\n",
               r"line 2: expected 'Cursor\[x, y, z\]' after the quaternion on line 1")


def test_seed_error_trailing_quaternion(tmp_path):
    seed_error(tmp_path, "[0, 0, 0, 1]\nCursor[1, 2, 3]\n\n[0, 0, 0, 1]\n",
               r"line 4: the last quaternion has no 'Cursor")


def test_seed_error_zero_quaternion(tmp_path):
    seed_error(tmp_path, "[0, 0, 0, 0]\nCursor[1, 2, 3]\n", r"line 1: is a zero quaternion")


def test_seed_error_same_place_names_both_lines(tmp_path):
    seed_error(tmp_path, "[0, 0, 0, 1]\nCursor[1, 2, 3]\n\n[0, 1, 0, 0]\nCursor[1, 2, 3]\n",
               r"line 4: the key on line 4 \(key2\) and the one on line 1 \(key1\) are at "
               r"the same cursor position \[1.0, 2.0, 3.0\]; move or remove one of them")


def test_seed_error_nearly_same_place_shows_both_positions(tmp_path):
    seed_error(tmp_path, "[0, 0, 0, 1]\nCursor[1, 2, 3]\n\n[0, 1, 0, 0]\nCursor[1, 2, 3.0000001]\n"
               "[0, 0, 1, 0]\nCursor[4, 2, 3]\n",
               r"line 4: the key on line 4 \(key2\) and the one on line 1 \(key1\) are at "
               r"nearly the same cursor position, \[1.0, 2.0, 3.0000001\] and \[1.0, 2.0, 3.0\]: "
               r"1e-07 apart")


def test_seed_error_quaternion_not_unit_length(tmp_path):
    seed_error(tmp_path, "[0, 0, 0, 1]\nCursor[1, 2, 3]\n[0, 1, 0, 1]\nCursor[1, 2, 4]\n",
               r"line 3: is not a unit quaternion \(length 1.41421")


# --- taught angles (angles_deg) ---------------------------------------------------------------

def test_angles_deg_are_read_kept_and_written_back(tmp_path):
    doc = edited(lambda d: d["keyframes"][1].update(angles_deg={"neck": [30, -10.5]}, note="x"))
    path = write(tmp_path, doc)
    ks = KeyframeSet.load(path)
    assert ks.get("look").angles_deg == {"neck": (30.0, -10.5)}
    assert ks.get("rest").angles_deg == {} and "angles_deg" not in ks.get("look").extra
    ks.move("look", [1, 1, 0]).rename("look", "glance").save(path)
    again = json.loads(path.read_text())["keyframes"]
    assert again[1]["angles_deg"] == {"neck": [30.0, -10.5]} and again[1]["note"] == "x"
    assert "angles_deg" not in again[0]  # a key without hints stays without


def test_added_keys_carry_their_hints_through_a_round_trip(tmp_path):
    ks = KeyframeSet(("neck", "jaw")).add("k", [0, 0, 0], np.stack([np.eye(3)] * 2),
                                          angles_deg={"jaw": [12.5]})
    ks.save(tmp_path / "k.json")
    assert KeyframeSet.load(tmp_path / "k.json").get("k").angles_deg == {"jaw": (12.5,)}


@pytest.mark.parametrize("hints, key, message", [
    ([1, 2], "keyframes[1].angles_deg", "must be an object"),
    ({"tail": [1]}, "keyframes[1].angles_deg.tail", "unknown joint 'tail'"),
    ({"neck": []}, "keyframes[1].angles_deg.neck", "1 to 3 numbers"),
    ({"neck": [1, 2, 3, 4]}, "keyframes[1].angles_deg.neck", "1 to 3 numbers"),
    ({"neck": ["a", 1]}, "keyframes[1].angles_deg.neck", "1 to 3 numbers"),
    ({"neck": 5}, "keyframes[1].angles_deg.neck", "1 to 3 numbers"),
], ids=["not-object", "unknown-joint", "empty", "four", "strings", "scalar"])
def test_error_angles_deg(tmp_path, hints, key, message):
    path = write(tmp_path, edited(lambda d: d["keyframes"][1].update(angles_deg=hints)))
    with pytest.raises(KeyframeError, match=re.escape(key) + ".*" + re.escape(message)):
        KeyframeSet.load(path)


def test_error_angles_deg_in_python_names_the_key_and_joint():
    ks = KeyframeSet(("neck",))
    with pytest.raises(KeyframeError, match=r"keyframe 'k': angles_deg for unknown joint"):
        ks.add("k", [0, 0, 0], np.eye(3)[None], angles_deg={"tail": [1]})
    with pytest.raises(KeyframeError, match=r"keyframe 'k' angles_deg of joint 'neck' must be"):
        ks.add("k", [0, 0, 0], np.eye(3)[None], angles_deg={"neck": [np.nan]})


def test_parse_json_bounds_nesting_but_not_brackets_in_strings():
    from spatialkey.files import MAX_JSON_DEPTH, parse_json

    deep = "[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH
    assert parse_json(deep) == json.loads(deep)
    text = '{"a": "[[[[\\"{{{{", "b": [' + '"[[[[[[[[", ' * 40 + '1]}'
    assert parse_json(text, max_depth=2) == json.loads(text)
    with pytest.raises(json.JSONDecodeError, match=r"nested more than 2 deep: line 2 column 7"):
        parse_json('{"a":\n  [1, [[2]]]}', max_depth=2)


def _hand_written(path: Path) -> bytes:
    """A key file as another tool or a hand writes one: 7-digit quaternions (unit to 1e-7,
    one with w < 0), a matrix, integer cursors, a key without a root, hints, an extra key."""
    from spatialkey.files import dumps

    doc = {"format": "spatialkey.keyframes/1", "joints": ["neck", "jaw"], "keyframes": [
        {"name": "left", "cursor": [1, 0, 0],
         "rotations": {"neck": {"quat_xyzw": [0.0, 0.0, 0.7071068, 0.7071068]},
                       "jaw": {"quat_xyzw": [0.1825742, 0.3651484, 0.5477226, -0.7302967]}},
         "angles_deg": {"neck": [90, 0]}, "note": "by hand"},
        {"name": "right", "cursor": [-1, 0, 0.25], "root": [0, 0, 0.1],
         "rotations": {"neck": {"matrix": [[0, -1, 0], [1, 0, 0], [0, 0, 1]]},
                       "jaw": {"quat_xyzw": [0.258819, 0.0, 0.0, 0.9659258]}}}]}
    text = (dumps(doc) + "\n").encode()
    path.write_bytes(text)
    return text


def test_a_save_writes_back_what_was_read(tmp_path):
    path = tmp_path / "keys.json"
    original = _hand_written(path)
    ks = KeyframeSet.load(path)
    ks.save(path)  # nothing edited: the very bytes
    assert path.read_bytes() == original
    doc = json.loads(original)
    left, right = doc["keyframes"]
    # A key added: the others as they were, the new one in the file's format.
    ks.add("up", [0, 1, 0], ks.get("left").rotations).save(path)
    saved = json.loads(path.read_bytes())
    assert saved["keyframes"][:2] == [left, right]
    assert set(saved["keyframes"][2]["rotations"]["neck"]) == {"quat_xyzw"}
    ks.save(path)  # and taken away again (an undo): the file as it was
    assert path.read_bytes() == original
    # Moved and renamed: the rotations, hints and root as read, the new values written.
    ks.move("left", [0.5, 0, 0]).rename("right", "back").save(path)
    moved, renamed = json.loads(path.read_bytes())["keyframes"]
    assert moved == {**left, "cursor": [0.5, 0.0, 0.0]}
    assert renamed == {**right, "name": "back"}
    # A format asked for converts every rotation; a changed pose is written from its value.
    ks.save(path, rotation_format="quat_xyzw")
    assert set(json.loads(path.read_bytes())["keyframes"][1]["rotations"]["neck"]) == {
        "quat_xyzw"}
    ks.add("up", [0, 1, 0], ks.get("right").rotations).remove("left").save(path)
    assert json.loads(path.read_bytes())["keyframes"][0] == right

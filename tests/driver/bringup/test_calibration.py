"""The pure parts of bring-up: calibration arithmetic, profile edits that keep the file,
LeRobot calibration files and their errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from driver.bringup.calibrate import Calibration, CalibrationError
from driver.bringup.edit import ProfileEdit
from driver.bringup.lerobot import import_calibration, limits_deg, read_calibration
from driver.errors import ProfileError
from driver.profile import load_profile

ROOT = Path(__file__).resolve().parents[3]
SO101 = ROOT / "hw_profiles" / "so101_follower.toml"
TPD = 4096 / 360  # ticks per degree of every shipped model


def _servos():
    return load_profile(SO101).servos[:2]  # shoulder_pan, shoulder_lift


def test_limits_are_the_range_seen_two_degrees_inside_rounded_inwards():
    # 1000..3000 ticks around zero 2100: -96.68..79.10 degrees.
    assert limits_deg(1000, 3000, 2100, 1, TPD) == {"min_deg": -94.6, "max_deg": 77.1}
    # Direction -1 mirrors them.
    assert limits_deg(1000, 3000, 2100, -1, TPD) == {"min_deg": -77.1, "max_deg": 94.6}


def test_limits_keep_a_rest_pose_at_the_end_of_the_range():
    # A gripper at rest closed, at one end: the margin may not push its limit past 0.
    assert limits_deg(2032, 3288, 2032, 1, TPD) == {"min_deg": 0.0, "max_deg": 108.3}


def test_calibration_from_readings():
    cal = Calibration(_servos())
    for pan, lift in [(2048, 2048), (1200, 2500), (3300, 1700), (2000, 2050)]:
        cal.observe({"shoulder_pan": pan, "shoulder_lift": lift})
    cal.check_ranges()
    cal.set_rest({"shoulder_pan": 2100, "shoulder_lift": 2000})
    assert cal.set_direction("shoulder_pan", 2100, 2400) == 1
    assert cal.set_direction("shoulder_lift", 2000, 1700) == -1
    pan, lift = cal.results()
    assert (pan.zero, pan.direction, pan.seen_ticks) == (2100, 1, (1200, 3300))
    # Seen -79.10..105.47 degrees from the rest pose; 2 inside, rounded inwards.
    assert (pan.min_deg, pan.max_deg) == (-77.1, 103.4)
    assert (lift.zero, lift.direction) == (2000, -1)
    assert (lift.min_deg, lift.max_deg) == (-41.9, 24.3)  # seen -43.95..26.37, mirrored


def test_calibration_refuses_a_joint_not_moved_and_a_direction_not_shown():
    cal = Calibration(_servos())
    cal.observe({"shoulder_pan": 2048, "shoulder_lift": 2048})
    cal.observe({"shoulder_pan": 2500, "shoulder_lift": 2060})
    with pytest.raises(CalibrationError, match=r"moved less than 5 degrees: shoulder_lift"):
        cal.check_ranges()
    with pytest.raises(CalibrationError, match=r"shoulder_pan moved only \+1\.0 degrees"):
        cal.set_direction("shoulder_pan", 2048, 2059)


def test_an_edit_changes_only_its_keys_and_keeps_every_comment(tmp_path):
    path = tmp_path / "so101.toml"
    shutil.copy(SO101, path)
    edit = ProfileEdit(path)
    edit.set_servo("elbow_flex", zero=2000, min_deg=-50.0)
    edit.write()
    before, after = SO101.read_text().splitlines(), path.read_text().splitlines()
    changed = [(a, b) for a, b in zip(before, after, strict=True) if a != b]
    assert changed == [("zero = 2048", "zero = 2000"), ("min_deg = -97.0", "min_deg = -50.0")]
    assert load_profile(path).servo("elbow_flex").zero_ticks == 2000


def test_an_edit_keeps_the_profile_file_mode(tmp_path):
    # A profile shared by a group (0664) stays so after calibrate or import-lerobot writes it.
    path = tmp_path / "so101.toml"
    shutil.copy(SO101, path)
    path.chmod(0o664)
    edit = ProfileEdit(path)
    edit.set_servo("elbow_flex", zero=2000)
    edit.write()
    assert path.stat().st_mode & 0o7777 == 0o664


def test_an_edit_that_would_not_load_leaves_the_file(tmp_path):
    path = tmp_path / "so101.toml"
    shutil.copy(SO101, path)
    edit = ProfileEdit(path)
    edit.set_servo("gripper", min_deg=100.0, max_deg=10.0)
    with pytest.raises(ProfileError, match=r"so101.toml, key 'servos.gripper.min_deg'.*left as"):
        edit.write()
    assert path.read_text() == SO101.read_text()


def test_a_key_added_goes_after_its_tables_last_key_not_below_the_next_comment(tmp_path):
    # The shipped SO-101 profile has no homing_offset, and a comment block above
    # [joints.shoulder_pan] that tomlkit counts as [servos.gripper]'s: import-lerobot adds
    # the key to every servo, the gripper's right under its max_speed_dps.
    path = tmp_path / "so101.toml"
    shutil.copy(SO101, path)
    names = [s.name for s in load_profile(SO101).servos]
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({n: {"id": i + 1, "drive_mode": 0, "homing_offset": -10 * (i + 1),
                                   "range_min": 700, "range_max": 3400}
                               for i, n in enumerate(names)}))
    edit, _ = import_calibration(cal, path)
    edit.write()
    lines = path.read_text().splitlines()
    for i, name in enumerate(names):
        table = lines.index(f"[servos.{name}]")
        end = lines.index("", table)  # the table's keys end at its first blank line
        assert lines[end - 1] == f"homing_offset = {-10 * (i + 1)}", lines[table:end + 1]
    geometry = next(k for k, line in enumerate(lines) if line.startswith("# Geometry"))
    assert lines[geometry - 1] == "" and lines[geometry + 5] == "[joints.shoulder_pan]"
    assert load_profile(path).servo("gripper").homing_offset == -60


def test_a_measured_value_drops_its_placeholder_comment(tmp_path):
    from driver.bringup.scan import Found
    from driver.bringup.skeleton import skeleton

    path = tmp_path / "rig.toml"
    path.write_text(skeleton([Found("/dev/ttyUSB0", "dynamixel2", 57600, i, "XL430-W250", 1060,
                                    "46") for i in (1, 2)], "/dev/ttyUSB0", "rig"))
    assert path.read_text().count("zero = 2048              # placeholder: ") == 2
    edit = ProfileEdit(path)
    edit.set_servo("servo_1", zero=2100, direction=1)  # calibrate's measurements
    edit.set_servo("servo_2", zero=2048)  # measured exactly where the placeholder was
    edit.write()
    text = path.read_text()
    assert "zero = 2100\n" in text and "zero = 2048\n" in text
    assert "# placeholder: `spatialkey calibrate` measures it" not in text
    # What calibrate does not measure keeps its placeholder comment.
    assert text.count('axes = "z"               # placeholder: the axis') == 2
    assert edit.changed == {"servo_1": {"zero": 2100}, "servo_2": {"zero": 2048}}


def _calibration(tmp_path, **changes) -> Path:
    motors = {"shoulder_pan": {"id": 1, "drive_mode": 0, "homing_offset": -1196,
                               "range_min": 725, "range_max": 3449}}
    motors["shoulder_pan"].update(changes)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(motors))
    return path


@pytest.mark.parametrize("changes, message", [
    ({"range_min": 3500}, r"cal.json, key 'shoulder_pan.range_min': range_min 3500 must be below"),
    ({"drive_mode": 2}, r"key 'shoulder_pan.drive_mode': must be 0 or 1"),
    ({"homing_offset": 1.5}, r"key 'shoulder_pan.homing_offset': must be an integer"),
])
def test_a_malformed_calibration_file_names_the_motor_and_field(tmp_path, changes, message):
    with pytest.raises(ProfileError, match=message):
        read_calibration(_calibration(tmp_path, **changes))


def test_a_motor_the_profile_lacks_or_a_different_id_is_refused(tmp_path):
    profile = tmp_path / "so101.toml"
    shutil.copy(SO101, profile)
    with pytest.raises(ProfileError, match="motor shoulder_pan has id 9, but the profile's "
                                           "servo has id 1"):
        import_calibration(_calibration(tmp_path, id=9), profile)
    path = tmp_path / "other.json"
    path.write_text(json.dumps({"base": json.loads(_calibration(tmp_path).read_text())
                                ["shoulder_pan"]}))
    with pytest.raises(ProfileError, match=r"motor\(s\) base are not servos of the profile"):
        import_calibration(path, profile)


def test_a_reversed_dynamixel_motor_keeps_its_reverse_bit_in_the_servo(tmp_path):
    # Koch-style (Dynamixel): LeRobot set the servo's Drive Mode reverse bit and its offset.
    profile = tmp_path / "figure.toml"
    shutil.copy(ROOT / "hw_profiles" / "dxl_figure.toml", profile)
    path = tmp_path / "koch.json"
    path.write_text(json.dumps({"neck_pan": {"id": 1, "drive_mode": 1, "homing_offset": 100,
                                             "range_min": 1000, "range_max": 3000}}))
    edit, _ = import_calibration(path, profile)
    edit.write()
    pan = load_profile(profile).servo("neck_pan")
    # The servo itself counts the other way, so its readings are LeRobot's: direction 1.
    assert (pan.drive_reverse, pan.direction, pan.homing_offset) == (True, 1, 100)
    # (1000 - 2000) / 11.378 = -87.89 degrees, 2 inside, rounded inwards.
    assert (pan.zero_ticks, pan.min_deg, pan.max_deg) == (2000, -85.8, 85.8)
    with pytest.raises(ProfileError, match="was reversed in the servo"):
        import_calibration(path, profile, offsets_in_servo=False)


SCS_PAIR = """name = "face"

[buses.face]
protocol = "feetech-scs"
port = "/dev/ttyACM0"
baudrate = 1000000

[servos.jaw]
bus = "face"
id = 1
model = "SCS0009"
zero = 512
direction = 1
min_deg = -90.0
max_deg = 90.0
max_speed_dps = 100.0

[joints.mouth]
axes = "z"
servos = ["jaw"]
"""


def test_a_servo_without_homing_offset_takes_a_file_with_none_and_refuses_one_with_one(
        tmp_path):
    profile = tmp_path / "face.toml"
    profile.write_text(SCS_PAIR)
    path = tmp_path / "face.json"
    path.write_text(json.dumps({"jaw": {"id": 1, "drive_mode": 1, "homing_offset": 0,
                                        "range_min": 200, "range_max": 800}}))
    edit, _ = import_calibration(path, profile)
    edit.write()
    jaw = load_profile(profile).servo("jaw")
    # No Drive Mode on an SCS: drive_mode 1 is direction -1. 300 ticks / 3.413 = 87.89 deg.
    assert (jaw.zero_ticks, jaw.direction, jaw.min_deg, jaw.max_deg) == (500, -1, -85.8, 85.8)
    path.write_text(json.dumps({"jaw": {"id": 1, "drive_mode": 0, "homing_offset": 40,
                                        "range_min": 200, "range_max": 800}}))
    with pytest.raises(ProfileError, match="a SCS0009 has no Homing Offset register"):
        import_calibration(path, profile)


@pytest.mark.parametrize("model, ticks_per_deg", [
    ("AX-12A", 1024 / 300),  # 10 bit over 300 deg (the e-manual)
    ("MX-28", 4096 / 360),  # 12 bit over a whole turn
    ("SCS0009", 1024 / 300),
    ("SCS15", 1024 / 200),  # 1024 ticks over 200 deg
])
def test_calibration_counts_each_models_own_degrees(model, ticks_per_deg):
    from dataclasses import replace

    servo = replace(_servos()[0], model=model, zero_ticks=500)
    cal = Calibration([servo])
    # The hand takes it 60 degrees down and 90 up from a rest at tick 500.
    low, high = round(500 - 60 * ticks_per_deg), round(500 + 90 * ticks_per_deg)
    for ticks in (500, low, high):
        cal.observe({servo.name: ticks})
    cal.set_rest({servo.name: 500})
    (result,) = cal.results()
    assert result.seen_ticks == (low, high)
    # 2 degrees inside the range seen, rounded inwards to 0.1 (the ticks are whole).
    assert -58.1 <= result.min_deg <= -57.9 and 87.9 <= result.max_deg <= 88.1

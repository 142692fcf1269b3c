"""A LeRobot calibration file (SO-100/101, Koch) → a profile's zero, direction and limits.

LeRobot (``lerobot-calibrate``) writes one JSON object per arm, keyed by motor name
(SO-101: shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper),
each ``{"id", "drive_mode", "homing_offset", "range_min", "range_max"}``, all integers.
Calibrating, LeRobot sets each servo's Homing_Offset register so that the pose the
arm was held in reads as half a turn (2047), then records the present positions'
extremes while the joints are moved through their range, and writes those into the
servo's Min/Max position limits. Present positions are therefore *offset* readings:
Feetech ``present = actual - homing_offset``, Dynamixel ``present = actual + homing_offset``.

What each field becomes (`import_calibration`):

- ``id``: must equal the profile servo's id (a different id is another wiring; run
  ``spatialkey setup``), nothing is written.
- ``range_min``/``range_max``: the joint's limits. ``min_deg``/``max_deg`` are their
  angles from ``zero``, moved inwards by `MARGIN_DEG` (the recorded extremes are where
  a hand stopped, on or near a hard stop).
- ``zero``: where LeRobot's angle is 0: the middle of the range, as its DEGREES and
  RANGE_M100_100 normalisations count; for ``gripper`` (RANGE_0_100) ``range_min``.
  So angles here equal LeRobot's degrees (to its 360/4095 against our 360/4096 scale).
- ``drive_mode`` (1: the joint counts the other way): on a Dynamixel LeRobot sets the
  servo's own Drive Mode reverse bit, so its readings already count LeRobot's way: the
  servo gets ``drive_reverse = true`` (the profile's key for that bit, checked at
  connect) and ``direction = 1``. A Feetech has no such register (LeRobot writes 0
  there); a 1 becomes ``direction = -1``.
- ``homing_offset``: not a tick position. By default the servos are taken to still
  hold it in their Homing_Offset register (the arm as LeRobot left it), so every tick
  above is used as is, and the servo gets ``homing_offset = H``: the connect-time check
  refuses a servo that holds another offset, and ``spatialkey configure`` writes it.
  With ``offsets_in_servo=False`` (the registers were reset to 0) the ticks are
  turned into raw readings, Feetech ``+ H``, Dynamixel ``- H``, and ``homing_offset = 0``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from driver.bringup.edit import ProfileEdit
from driver.errors import ProfileError
from driver.protocols import PROTOCOLS
from spatialkey.files import parse_json

FIELDS = ("id", "drive_mode", "homing_offset", "range_min", "range_max")
MARGIN_DEG = 2.0
ZERO_AT_MIN = ("gripper",)  # RANGE_0_100 motors in LeRobot's SO-100/101 and Koch


@dataclass(frozen=True)
class MotorCalibration:
    name: str
    id: int
    drive_mode: int
    homing_offset: int
    range_min: int
    range_max: int


def read_calibration(path: str | Path) -> dict[str, MotorCalibration]:
    path = Path(path)
    where = str(path)
    try:
        raw = parse_json(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ProfileError("no such calibration file; LeRobot keeps them under "
                           "~/.cache/huggingface/lerobot/calibration/", path=where) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProfileError(f"not a readable JSON file ({exc}); give the .json file "
                           "lerobot-calibrate wrote", path=where) from None
    if not isinstance(raw, dict) or not raw:
        raise ProfileError("expected a JSON object of motors by name, e.g. {\"shoulder_pan\": "
                           "{\"id\": 1, ...}}", path=where)
    motors = {}
    for name, entry in raw.items():
        if not isinstance(entry, dict):
            raise ProfileError("expected an object with " + ", ".join(FIELDS), path=where,
                               key=name)
        missing = [f for f in FIELDS if f not in entry]
        if missing:
            raise ProfileError(f"missing {', '.join(missing)}; a LeRobot calibration has "
                               f"{', '.join(FIELDS)}", path=where, key=name)
        for f in FIELDS:
            if not isinstance(entry[f], int) or isinstance(entry[f], bool):
                raise ProfileError(f"must be an integer, got {entry[f]!r}", path=where,
                                   key=f"{name}.{f}")
        if entry["drive_mode"] not in (0, 1):
            raise ProfileError(f"must be 0 or 1, got {entry['drive_mode']}", path=where,
                               key=f"{name}.drive_mode")
        if not entry["range_min"] < entry["range_max"]:
            raise ProfileError(f"range_min {entry['range_min']} must be below range_max "
                               f"{entry['range_max']}; calibrate the arm again", path=where,
                               key=f"{name}.range_min")
        motors[name] = MotorCalibration(name, *(entry[f] for f in FIELDS))
    return motors


def import_calibration(calibration_path: str | Path, profile_path: str | Path, *,
                       offsets_in_servo: bool = True) -> tuple[ProfileEdit, list[str]]:
    """The edit (not yet written) and notes for the user."""
    from driver.profile import _SUBTABLE_KEYS, load_profile

    motors = read_calibration(calibration_path)
    profile = load_profile(profile_path)
    names = {s.name for s in profile.servos}
    unknown = [m for m in motors if m not in names]
    if unknown:
        raise ProfileError(
            f"{calibration_path}: motor(s) {', '.join(unknown)} are not servos of the profile "
            f"(its servos: {', '.join(sorted(names))}); name the profile's servos as LeRobot "
            "names the motors (hw_profiles/so101_follower.toml does)", path=str(profile_path))
    edit = ProfileEdit(profile_path)
    notes = []
    has_offset_key = "homing_offset" in _SUBTABLE_KEYS["servos"]
    for name, m in motors.items():
        servo = profile.servo(name)
        if m.id != servo.id:
            raise ProfileError(
                f"{calibration_path}: motor {name} has id {m.id}, but the profile's servo has "
                f"id {servo.id}; they are wired differently. Give the servo the profile's id "
                "(`spatialkey setup`) or fix the profile's id", path=str(profile_path),
                key=f"servos.{name}.id")
        protocol = profile.bus(servo.bus).protocol
        if m.homing_offset and not servo.model_info.max_homing_offset:
            # Protocol 1.0 and the SCS have no Homing Offset register (LeRobot writes one only
            # into servos that have it), so these ticks cannot be this servo's readings.
            raise ProfileError(
                f"{calibration_path}: motor {name} has homing_offset {m.homing_offset}, but a "
                f"{servo.model} has no Homing Offset register, so the file was not made with "
                f"this servo; calibrate it with `spatialkey calibrate {profile_path} {name}`",
                path=str(profile_path), key=f"servos.{name}.homing_offset")
        shift = 0
        if not offsets_in_servo:
            # Readings with the offset out of the servo: present - sign × offset.
            shift = -PROTOCOLS[protocol].homing_offset_sign * m.homing_offset
        low, high = m.range_min + shift, m.range_max + shift
        zero = low if name in ZERO_AT_MIN else round((low + high) / 2)
        reverse = bool(m.drive_mode) and PROTOCOLS[protocol].drive_reverse
        if reverse and not offsets_in_servo:
            raise ProfileError(
                f"{calibration_path}: motor {name} was reversed in the servo (drive_mode 1); "
                "with its registers reset its readings no longer match the file: calibrate it "
                f"again (`spatialkey calibrate {profile_path} {name}`)", path=str(profile_path))
        direction = -1 if m.drive_mode and not reverse else 1
        model = servo.model_info
        if not model.min_position_ticks <= low < high <= model.max_position_ticks:
            raise ProfileError(
                f"{calibration_path}: motor {name}'s range {low}..{high} ticks is outside "
                f"{model.name}'s {model.min_position_ticks}..{model.max_position_ticks}"
                + ("" if offsets_in_servo else " once its homing_offset is taken out; are the "
                   "servos' Homing_Offset registers really 0?"), path=str(profile_path))
        values = dict(zero=zero, direction=direction,
                      **limits_deg(low, high, zero, direction, servo.ticks_per_deg))
        if has_offset_key:
            values["homing_offset"] = m.homing_offset if offsets_in_servo else 0
        if PROTOCOLS[protocol].drive_reverse and "drive_reverse" in _SUBTABLE_KEYS["servos"]:
            values["drive_reverse"] = reverse
        edit.set_servo(name, **values)
    skipped = sorted(names - set(motors))
    if skipped:
        notes.append(f"not in the calibration file, left as they were: {', '.join(skipped)}")
    offsets = {m.name: m.homing_offset for m in motors.values() if m.homing_offset}
    if offsets_in_servo and offsets and has_offset_key:
        notes.append("each servo must keep the Homing_Offset LeRobot wrote (now its "
                     "homing_offset in the profile, checked at connect); after a reset, "
                     f"`spatialkey configure {profile_path}` writes it back")
    if offsets_in_servo and offsets and not has_offset_key:
        notes.append("these limits are in the servos' offset readings: keep the Homing_Offset "
                     "registers LeRobot wrote (" + ", ".join(f"{n} {h}" for n, h in
                                                             offsets.items())
                     + "); after a servo reset, import again with --offsets-cleared")
    return edit, notes


def limits_deg(low_ticks: float, high_ticks: float, zero: int, direction: int,
               ticks_per_deg: float, margin_deg: float = MARGIN_DEG) -> dict[str, float]:
    """``min_deg``/``max_deg`` of a tick range, `margin_deg` inside it (at most a quarter of
    the range, so a short range keeps most of itself), but never past 0 degrees: the zero
    pose (a closed gripper at the end of its range) stays inside the limits."""
    a = (low_ticks - zero) * direction / ticks_per_deg
    b = (high_ticks - zero) * direction / ticks_per_deg
    lo, hi = min(a, b), max(a, b)
    margin = min(margin_deg, (hi - lo) / 4)
    lo, hi = min(lo + margin, 0.0), max(hi - margin, 0.0)
    # One decimal, rounded inwards: the written limit never leaves the range seen.
    return {"min_deg": _ceil1(lo), "max_deg": _floor1(hi)}


def _ceil1(x: float) -> float:
    import math

    return math.ceil(round(x * 10, 6)) / 10


def _floor1(x: float) -> float:
    import math

    return math.floor(round(x * 10, 6)) / 10

"""Bring-up end to end, through the CLI, against simulated buses and the real SDKs: scan,
setup, profile new, calibrate, import-lerobot. The commands run in this process
(`run_cli`, `Scripted`); one scan runs as a user's child process, for its exit status. The
module's lines share one simulator process, each taken fresh by a test (`fresh_line`)."""

from __future__ import annotations

import concurrent.futures
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from driver.bringup.scan import Found, render, scan
from driver.bus import RigBus
from driver.profile import load_profile
from sim import SimulatedBus
from tests.cli_run import Scripted, run_cli
from tests.e2e.conftest import factory_bus, walk_pan_then_tilt

ROOT = Path(__file__).resolve().parents[2]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
SO101 = ROOT / "hw_profiles" / "so101_follower.toml"
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(
    p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))


def _lines() -> dict[str, SimulatedBus]:
    """Every line this module's tests take (`fresh_line`), by name; not started."""
    return {
        "dynamixel2 mixed": SimulatedBus(
            "dynamixel2", {1: "XL430-W250", 7: "XM430-W350", 200: "XL330-M288"},
            baudrate=57_600, name="dynamixel2"),
        "sts mixed": SimulatedBus("feetech-sts", {1: "STS3215", 5: "STS3215", 250: "STS3215"},
                                  baudrate=1_000_000, name="sts"),
        "sts 3": SimulatedBus("feetech-sts", {3: "STS3215"}),
        "xl430 at 57600": SimulatedBus("dynamixel2", {1: "XL430-W250"}, baudrate=57_600),
        "sts 1+2": SimulatedBus("feetech-sts", {1: "STS3215", 2: "STS3215"}),
        "sts 2+9": SimulatedBus("feetech-sts", {2: "STS3215", 9: "STS3215"}),
        "body": SimulatedBus("dynamixel2", {s.id: s.model for s in load_profile(FIGURE).servos},
                             baudrate=1_000_000, name="body"),
        "sts 11+12": SimulatedBus("feetech-sts", {11: "STS3215", 12: "STS3215"}),
        "xl430 out of the box": factory_bus("dynamixel2", "1:XL430-W250"),
        "two out of the box": factory_bus("dynamixel2", "1:XL430-W250", "1:XM430-W350"),
    }


def cli_process(*args, timeout: float = 120) -> subprocess.CompletedProcess:
    """`spatialkey ARGS` as a user's shell runs it: a child process of its own."""
    return subprocess.run([sys.executable, "-m", "driver.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=ENV)


def test_scan_finds_servos_at_mixed_ids_and_bauds_on_both_protocols(fresh_line):
    dxl, sts = fresh_line("dynamixel2 mixed"), fresh_line("sts mixed")
    dxl.poke(7, "baud_rate", 3)  # 1 Mbps
    dxl.poke(200, "baud_rate", 6)  # 4 Mbps
    sts.poke(250, "id", 253)  # the highest Feetech id (SimulatedBus starts ids at 0..252)
    sts.poke(5, "baud_rate", 1)  # 500 kbps
    sts.poke(253, "baud_rate", 7)  # 38 400
    sts.poke(253, "min_angle_limit", 1000)
    dxl.inject("hardware_error", 7, kind="overheating")
    # The Feetech sweep (id by id, every rate) once, its report both as `scan --json`
    # gives it and as `scan` prints it (a second sweep for the text took ~3 s more). It
    # runs on a thread of its own while the CLI scans the other port: both mostly wait
    # on the wire, ~5 s each.
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        feetech = pool.submit(scan, [sts.port], ["feetech-sts"])
        run = run_cli("scan", dxl.port, "--protocol", "dynamixel2", "--json")
        report = feetech.result()
    assert run.returncode == 0, run.stderr
    found = {"dynamixel2": {(s["id"], s["baud"]): s for s in json.loads(run.stdout)}}
    found["feetech-sts"] = {(s["id"], s["baud"]): s for s in map(Found.as_json, report.found)}
    text = render(report)
    assert set(found["dynamixel2"]) == {(1, 57_600), (7, 1_000_000), (200, 4_000_000)}
    assert set(found["feetech-sts"]) == {(1, 1_000_000), (5, 500_000), (253, 38_400)}
    assert found["dynamixel2"][7, 1_000_000]["model"] == "XM430-W350"
    assert found["dynamixel2"][200, 4_000_000]["model"] == "XL330-M288"
    assert found["dynamixel2"][7, 1_000_000]["errors"] == ["overheating"]
    sts253 = found["feetech-sts"][253, 38_400]
    assert (sts253["protocol"], sts253["model"], sts253["firmware"]) == (
        "feetech-sts", "STS3215", "3.10")
    assert (sts253["min_limit_ticks"], sts253["max_limit_ticks"]) == (1000, 4095)
    assert sts253["operating_mode_name"] == "position mode"
    assert "id 253  STS3215" in text and "in " in text.splitlines()[-1]


def test_scan_of_an_empty_line_says_what_to_check(fresh_line):
    sts = fresh_line("sts 3")
    sts.inject("absent", 3)
    run = cli_process("scan", sts.port, "--protocol", "feetech-sts", "--baud", "1000000")
    assert run.returncode == 1
    assert "no servo answered; check that the servos are powered" in run.stderr


def test_setup_renumbers_a_factory_servo_and_sets_its_baud(fresh_line):
    dxl = fresh_line("xl430 at 57600")
    run = run_cli("setup", dxl.port, "--id", 4, "--baud", 1_000_000, "--protocol", "dynamixel2")
    assert run.returncode == 0, run.stderr
    assert "id 1 -> 4, 57600 -> 1000000 baud; it answers at the new ones" in run.stdout
    assert "connect the next servo" in run.stdout
    assert dxl.peek(4, "baud_rate") == 3  # the register, read from the servo itself
    after = run_cli("scan", dxl.port, "--protocol", "dynamixel2", "--baud", 1_000_000, "--json")
    assert [(s["id"], s["baud"]) for s in json.loads(after.stdout)] == [(4, 1_000_000)]


def test_setup_refuses_two_servos_on_the_line_and_writes_nothing(fresh_line):
    sts = fresh_line("sts 1+2")
    run = run_cli("setup", sts.port, "--id", 6, "--protocol", "feetech-sts",
                  "--from-baud", 1_000_000)
    assert run.returncode == 1
    assert "2 servos answer" in run.stderr and "nothing was written" in run.stderr
    assert (sts.peek(1, "id"), sts.peek(2, "id")) == (1, 2)
    # Two factory servos, both id 1: their replies collide.
    sts.poke(2, "id", 1)
    run = run_cli("setup", sts.port, "--id", 6, "--protocol", "feetech-sts",
                  "--from-baud", 1_000_000)
    assert run.returncode == 1
    assert "garbled replies" in run.stderr and "Nothing was written" in run.stderr
    with pytest.raises(ValueError, match="2 simulated servos share id 1"):
        sts.peek(1, "id")


def test_profile_new_writes_a_skeleton_that_loads(tmp_path, fresh_line):
    out = tmp_path / "rig.toml"
    sts = fresh_line("sts 2+9")
    sts.poke(9, "homing_offset", -300)  # set by another tool: the profile must expect it
    run = run_cli("profile", "new", sts.port, out, "--protocol", "feetech-sts",
                  "--baud", 1_000_000)
    assert run.returncode == 0, run.stderr
    again = run_cli("profile", "new", sts.port, out, "--protocol", "feetech-sts",
                    "--baud", 1_000_000)
    profile = load_profile(out)
    # Ready for calibrate: the connect check accepts the servos as the skeleton has them.
    with RigBus(profile, timeout_slack_ms=250) as bus:
        assert set(bus.read_positions()) == {"servo_2", "servo_9"}
    assert [(s.name, s.id, s.model) for s in profile.servos] == [
        ("servo_2", 2, "STS3215"), ("servo_9", 9, "STS3215")]
    assert profile.buses[0].protocol == "feetech-sts" and profile.buses[0].baudrate == 1_000_000
    assert [s.homing_offset for s in profile.servos] == [0, -300]
    assert again.returncode == 1 and (f"{out} exists; write to a new file, or give --force to "
                                      "replace it") in again.stderr


def _figure_copy(tmp_path) -> tuple[Path, object]:
    path = tmp_path / "figure.toml"
    shutil.copy(FIGURE, path)
    return path, load_profile(path)


def test_calibrate_with_scripted_hand_moves_writes_zero_limits_and_direction(tmp_path,
                                                                              fresh_line):
    path, profile = _figure_copy(tmp_path)
    sim = fresh_line("body")  # the figure's servos (`path` is a copy of FIGURE)
    for s in profile.servos:
        sim.hand_move(s.id, s.zero_ticks)
    with Scripted("calibrate", path, "neck", "--port", sim.port, "--yes") as run:
        run.until("step 1")
        assert sim.peek(1, "torque_enable") == 0 and sim.peek(2, "torque_enable") == 0
        # The hand takes neck_pan (id 1) and neck_tilt (id 2) to both ends of their range.
        for pan, tilt in [(1000, 1500), (3000, 2600), (2048, 2048)]:
            sim.hand_move(1, pan)
            sim.hand_move(2, tilt)
            run.send("s")
            run.until("range")
        run.send()
        run.until("step 2")
        sim.hand_move(1, 2100)
        sim.hand_move(2, 2000)
        run.send()
        run.until("step 3: move `neck_pan`")
        sim.hand_move(1, 2300)  # positive is up in ticks for the pan ...
        run.send()
        run.until("step 3: move `neck_tilt`")
        sim.hand_move(2, 1800)  # ... and down for the tilt: mounted the other way
        run.send()
        assert run.finish() == 0, run.seen
    assert "-zero = 2048\n+zero = 2100" in run.seen  # the diff, shown before writing
    neck_pan, neck_tilt = load_profile(path).servo("neck_pan"), load_profile(path).servo(
        "neck_tilt")
    # Seen 1000..3000 around 2100: -96.68..79.10 degrees, 2 inside; rounded inwards.
    assert (neck_pan.zero_ticks, neck_pan.direction, neck_pan.min_deg, neck_pan.max_deg) == (
        2100, 1, -94.6, 77.1)
    # Seen 1500..2600 around 2000, direction -1: -52.73..43.95 degrees.
    assert (neck_tilt.zero_ticks, neck_tilt.direction, neck_tilt.min_deg, neck_tilt.max_deg) == (
        2000, -1, -50.7, 41.9)
    before, after = FIGURE.read_text().splitlines(), path.read_text().splitlines()
    assert len(before) == len(after)
    changed = [b for a, b in zip(before, after, strict=True) if a != b]
    assert changed == ["zero = 2100", "min_deg = -94.6", "max_deg = 77.1", "zero = 2000",
                       "direction = -1", "min_deg = -50.7", "max_deg = 41.9"]
    assert sum(line.lstrip().startswith("#") for line in after) == sum(
        line.lstrip().startswith("#") for line in before)


def test_import_lerobot_maps_a_so101_calibration_by_motor_name(tmp_path):
    profile = tmp_path / "so101.toml"
    shutil.copy(SO101, profile)
    # As lerobot-calibrate writes it for an SO-101 follower (values made by hand).
    calibration = {
        "shoulder_pan": {"id": 1, "drive_mode": 0, "homing_offset": -1196,
                         "range_min": 725, "range_max": 3449},
        "shoulder_lift": {"id": 2, "drive_mode": 0, "homing_offset": 1989,
                          "range_min": 862, "range_max": 3253},
        "elbow_flex": {"id": 3, "drive_mode": 0, "homing_offset": -1190,
                       "range_min": 842, "range_max": 3047},
        "wrist_flex": {"id": 4, "drive_mode": 0, "homing_offset": 1761,
                       "range_min": 909, "range_max": 3254},
        "wrist_roll": {"id": 5, "drive_mode": 1, "homing_offset": -678,
                       "range_min": 139, "range_max": 3971},
        "gripper": {"id": 6, "drive_mode": 0, "homing_offset": 1181,
                    "range_min": 2032, "range_max": 3288},
    }
    path = tmp_path / "follower.json"
    path.write_text(json.dumps(calibration, indent=4))
    run = run_cli("import-lerobot", path, profile, "--yes")
    assert run.returncode == 0, run.stderr
    assert "--- " in run.stdout and "+zero = 2087" in run.stdout
    got = {s.name: (s.zero_ticks, s.direction, s.min_deg, s.max_deg)
           for s in load_profile(profile).servos}
    assert got == {
        # zero: the middle of the range (LeRobot's 0 degrees); limits 2 degrees inside.
        "shoulder_pan": (2087, 1, -117.7, 117.7),     # (725-2087)/11.378 = -119.71
        "shoulder_lift": (2058, 1, -103.1, 103.0),
        "elbow_flex": (1944, 1, -94.8, 94.9),
        "wrist_flex": (2082, 1, -101.0, 101.0),
        "wrist_roll": (2055, -1, -166.3, 166.3),      # drive_mode 1: counted the other way
        "gripper": (2032, 1, 0.0, 108.3),             # 0..100 %: zero at range_min, closed
    }
    # The offsets stay in the servos, and the profile now expects them there (checked at
    # connect); the ticks above are readings taken with them.
    assert {s.name: s.homing_offset for s in load_profile(profile).servos} == {
        name: m["homing_offset"] for name, m in calibration.items()}
    assert "must keep the Homing_Offset LeRobot wrote" in run.stdout
    # With the servos' offsets reset to 0 the ticks are raw readings: present + offset
    # (Feetech). Motors the file lacks are left as they were.
    shutil.copy(SO101, profile)
    path.write_text(json.dumps({"shoulder_pan": dict(calibration["shoulder_pan"],
                                                     homing_offset=100)}))
    run = run_cli("import-lerobot", path, profile, "--yes", "--offsets-cleared")
    assert run.returncode == 0, run.stderr
    assert "not in the calibration file, left as they were: elbow_flex, gripper" in run.stdout
    pan = load_profile(profile).servo("shoulder_pan")
    assert (pan.zero_ticks, pan.min_deg, pan.max_deg, pan.homing_offset) == (
        2187, -117.7, 117.7, 0)
    assert "homing_offset" not in profile.read_text()  # 0 is the default: not added
    assert load_profile(profile).servo("gripper") == load_profile(SO101).servo("gripper")


TWO_SERVOS = """name = "pair"

[buses.arm]
protocol = "feetech-sts"
port = "/dev/ttyACM0"
baudrate = 1000000

[servos.pan]
bus = "arm"
id = 1
model = "STS3215"
zero = 2048
direction = 1
min_deg = -90.0
max_deg = 90.0
max_speed_dps = 100.0

[servos.tilt]
bus = "arm"
id = 2
model = "STS3215"
zero = 2048
direction = 1
min_deg = -90.0
max_deg = 90.0
max_speed_dps = 100.0

[joints.neck]
axes = "zy"
servos = ["pan", "tilt"]
"""


def test_setup_walks_a_profile_one_servo_at_a_time(tmp_path, fresh_line):
    path = tmp_path / "pair.toml"
    path.write_text(TWO_SERVOS)
    sts = fresh_line("sts 11+12")
    with Scripted("setup", path, "--port", sts.port, "--from-baud", 1_000_000) as run:
        run.until("connect only `pan`")
        run.send()  # both still connected: refused, nothing written
        assert "2 servos answer" in run.until("press Enter to try again")
        assert (sts.peek(11, "id"), sts.peek(12, "id")) == (11, 12)
        sts.inject("absent", 12)  # unplug the other one
        run.send()
        walk_pan_then_tilt(run, sts)
        sts.clear_faults()
        assert (sts.peek(1, "model_number"), sts.peek(2, "model_number")) == (777, 777)
    assert "all 2 servo(s) set up" in run.seen, run.seen


def test_setup_renumbers_a_servo_out_of_the_box_and_refuses_two(fresh_line):
    port = fresh_line("xl430 out of the box").port
    run = run_cli("setup", port, "--id", 8, "--baud", 1_000_000, "--protocol", "dynamixel2")
    assert run.returncode == 0, run.stderr
    assert "id 1 -> 8, 57600 -> 1000000 baud" in run.stdout
    # At its new rate and no longer at the factory one (a sweep of every 2.0 rate took
    # ~4 s more, and setup touches only these two).
    after = run_cli("scan", port, "--protocol", "dynamixel2", "--baud", 1_000_000, "--baud",
                    57_600, "--json")
    assert [(s["id"], s["baud"]) for s in json.loads(after.stdout)] == [(8, 1_000_000)]
    # Two servos out of the box: both id 1 at 57600, their replies collide.
    port = fresh_line("two out of the box").port
    run = run_cli("setup", port, "--id", 8, "--protocol", "dynamixel2", "--from-baud", 57_600)
    assert run.returncode == 1
    assert "garbled replies" in run.stderr and "Nothing was written" in run.stderr
    scan = run_cli("scan", port, "--protocol", "dynamixel2", "--baud", 57_600)
    # What was found is said: servos sharing the factory id, and how to set them up.
    assert "several servos answer as id 1" in scan.stdout and "setup" in scan.stdout
    assert "no servo answered" not in scan.stderr and "share one id" in scan.stderr

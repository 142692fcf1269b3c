"""Teach end to end: pose the simulated figure by hand, capture three keys, perform at them."""

import contextlib
import io
import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from driver.input import KeyboardSource, open_source
from driver.kinematics import joint_rotation
from driver.live import Layer, LiveLoop
from driver.profile import load_profile
from driver.session import input_config
from driver.teach import CaptureRefused, DuplicatePosition, TeachSession, run_teach
from spatialkey import KeyframeSet
from tests.e2e.conftest import POSES, figure_profile, hold_script, rig_bus, start_sim

TAUGHT = ("left", "right", "up")


def _pose_by_hand(sim, profile, angles: dict[str, float], joints=None) -> dict[str, int]:
    posed = {}
    for spec in profile.servos:
        if joints and not any(spec.name in profile.joint(j).servos for j in joints):
            continue
        ticks = round(spec.angle_to_ticks(angles.get(spec.name, 0.0)))
        sim.hand_move(spec.id, ticks)
        posed[spec.name] = ticks
    return posed


def test_taught_keys_bring_each_servo_back_to_its_posed_angle(tmp_path):
    profile = figure_profile(tmp_path)
    keys_path = tmp_path / "taught.json"
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        session = TeachSession(profile, bus, keys_path)
        session.begin()
        assert all(sim.peek(s.id, "torque_enable") == 0 for s in profile.servos)
        posed = {}
        for name in TAUGHT:
            cursor, angles = POSES[name]
            posed[name] = _pose_by_hand(sim, profile, angles)
            assert session.capture(cursor, name) == name
            # Saved at once, atomically: the file on disk already has the key.
            assert KeyframeSet.load(keys_path).names == TAUGHT[: len(posed)]
        # Move the figure away by hand, then perform at each taught cursor in turn.
        _pose_by_hand(sim, profile, {"neck_pan": 10.0, "l_elbow": 60.0})
        keys = KeyframeSet.load(keys_path)
        config = input_config(profile)
        for name in TAUGHT:
            with open_source(f"script:{hold_script(tmp_path, POSES[name][0])}", config) as src:
                loop = LiveLoop(profile, bus, [Layer("taught", keys, str(keys_path), src, "s")],
                                rate_hz=100.0, duration_s=0.8)
                result = loop.run()
            assert result.event == "exit", result.message
            present = bus.read_positions()
            for spec in profile.servos:
                # One tick's speed clamp at 100 Hz, in ticks.
                one_tick = spec.max_speed_dps * 0.01 * spec.ticks_per_deg
                assert abs(present[spec.name] - posed[name][spec.name]) <= one_tick, (
                    name, spec.name, present[spec.name], posed[name][spec.name])
                # The command itself is the posed position, to a tick of rounding.
                i = loop.names.index(spec.name)
                assert abs(loop.command_ticks[i] - posed[name][spec.name]) <= 1


def test_teach_edits_refuse_duplicates_and_undo(tmp_path):
    profile = figure_profile(tmp_path)
    keys_path = tmp_path / "taught.json"
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        session = TeachSession(profile, bus, keys_path, joints=["neck", "jaw"])
        session.begin()
        assert sim.peek(1, "torque_enable") == 0 and sim.peek(4, "torque_enable") == 1
        _pose_by_hand(sim, profile, POSES["left"][1], ["neck", "jaw"])
        session.capture([0.5, 0, 0], "a")
        session.capture([-0.5, 0, 0], "b")
        before = keys_path.read_bytes()
        with pytest.raises(DuplicatePosition, match="key 'a' is already at this cursor position"):
            session.capture([0.5, 0, 0])
        assert keys_path.read_bytes() == before
        _pose_by_hand(sim, profile, POSES["right"][1], ["neck", "jaw"])
        assert session.capture([0.5, 0, 0], replace=True) == "a"
        neck_pan = KeyframeSet.load(keys_path).get("a").rotations[0]
        assert not np.allclose(neck_pan, KeyframeSet.load(keys_path).get("b").rotations[0])
        session.rename("b", "back")
        session.move("back", [0, 0.5, 0])
        assert session.delete_nearest([0.4, 0, 0]) == "a"
        assert KeyframeSet.load(keys_path).names == ("back",)
        assert session.undo() == "the deletion of a"
        assert KeyframeSet.load(keys_path).names == ("a", "back")
        assert session.undo() == "the move of back to (+0.000, +0.500, +0.000)"
        assert session.undo() == "the rename of b to back"
        assert KeyframeSet.load(keys_path).names == ("a", "b")
        loaded = KeyframeSet.load(keys_path)
        assert loaded.joints == ("neck", "jaw")
        # The interactive loop: line commands at the cursor of the input.
        out = io.StringIO()
        read_fd, write_fd = os.pipe()  # line commands as a terminal or pipe delivers them
        os.write(write_fd, b"l\nd\nu\nn a first\nzz\nq\n")
        os.close(write_fd)
        with os.fdopen(read_fd) as commands, open_source(
                f"script:{hold_script(tmp_path, [0.45, 0, 0])}", input_config(profile)) as src:
            run_teach(session, src, stdin=commands, out=out)
        text = out.getvalue()
        assert "2 key(s)" in text and "deleted a" in text and "undone: the deletion of a" in text
        assert "renamed a to first" in text and "unknown command 'zz'" in text
        assert "cursor (+0.450, +0.000, +0.000)  nearest key 'a', 0.050 away" in text
        assert KeyframeSet.load(keys_path).names == ("first", "b")
        # The torque policy at the end: on_fault "hold" stiffens the taught joints in place.
        assert session.end("estop") == ("hold", "")
        assert sim.peek(1, "torque_enable") == 1 and sim.peek(3, "torque_enable") == 1
        assert session.end("exit") == ("torque_off", "")
        assert all(sim.peek(s.id, "torque_enable") == 0 for s in profile.servos)



ROOTED = """name = "lift_rig"
[safety]
on_fault = "hold"
on_exit = "torque_off"
stall_timeout_ms = 2000
[buses.body]
protocol = "dynamixel2"
port = "/dev/ttyUSB0"
baudrate = 1000000
[servos.pan]
bus = "body"
id = 1
model = "XL430-W250"
zero = 2048
direction = 1
min_deg = -90.0
max_deg = 90.0
max_speed_dps = 300.0
[servos.lift]
bus = "body"
id = 2
model = "XM430-W350"
zero = 2048
direction = -1
min_deg = -170.0
max_deg = 170.0
max_speed_dps = 240.0
[joints.turn]
axes = "z"
servos = ["pan"]
[root]
axes = "z"
servos = ["lift"]
deg_per_unit = [360.0]
"""


def test_a_capture_then_an_undo_leaves_the_file_byte_for_byte(tmp_path):
    from tests.spatialkey.test_files import _hand_written

    profile = figure_profile(tmp_path)
    keys_path = tmp_path / "keys.json"
    original = _hand_written(keys_path)  # 7-digit quaternions, a matrix, integer cursors
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        session = TeachSession(profile, bus, keys_path)
        session.begin()
        _pose_by_hand(sim, profile, POSES["up"][1], ["neck", "jaw"])
        session.capture([0, 1, 0], "up")
        kept = json.loads(keys_path.read_bytes())["keyframes"]
        assert kept[:2] == json.loads(original)["keyframes"]  # the others as they were
        assert session.undo() == "the capture of up at (+0.000, +1.000, +0.000)"
        assert keys_path.read_bytes() == original
        session.end("exit")


def test_teach_on_a_rooted_rig_captures_the_root_from_its_servos(tmp_path):
    path = tmp_path / "lift.toml"
    path.write_text(ROOTED)
    profile = load_profile(path)
    keys_path = tmp_path / "lift.json"
    pan, lift = profile.servo("pan"), profile.servo("lift")
    posed = {"low": ([-0.5, 0, 0], -30.0, -0.25), "high": ([0.5, 0, 0], 40.0, 0.2)}
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        bus.set_torque(None, True)  # as a perform that held the figure leaves it
        session = TeachSession(profile, bus, keys_path)
        session.begin()
        # The root's servos are back-drivable too: the hand sets the height.
        assert sim.peek(lift.id, "torque_enable") == 0
        for name, (cursor, pan_deg, height) in posed.items():
            sim.hand_move(pan.id, round(pan.angle_to_ticks(pan_deg)))
            sim.hand_move(lift.id, round(lift.angle_to_ticks(height * 360.0)))
            session.capture(cursor, name)
        keys = KeyframeSet.load(keys_path)
        for name, (_, _, height) in posed.items():
            np.testing.assert_allclose(keys.get(name).root, [0, 0, height],
                                       atol=1 / lift.ticks_per_deg / 360.0)
        with open_source(f"script:{hold_script(tmp_path, posed['high'][0])}",
                         input_config(profile)) as src:
            loop = LiveLoop(profile, bus, [Layer("taught", keys, str(keys_path), src, "s")],
                            rate_hz=100.0, duration_s=1.0)
            assert loop.run().event == "exit"
        present = bus.read_positions()
        one_tick = lift.max_speed_dps * 0.01 * lift.ticks_per_deg
        assert abs(present["lift"] - round(lift.angle_to_ticks(0.2 * 360.0))) <= one_tick
        # --joints without "root": the root's servos hold, and keys take the height they hold.
        bus.set_torque(None, False)
        sim.hand_move(lift.id, round(lift.angle_to_ticks(-0.1 * 360.0)))
        turn_only = TeachSession(profile, bus, tmp_path / "turn.json", joints=["turn"])
        turn_only.begin()
        assert sim.peek(lift.id, "torque_enable") == 1 and sim.peek(pan.id, "torque_enable") == 0
        turn_only.capture([0, 0, 0], "held")
        assert turn_only.keys.get("held").root[2] == pytest.approx(-0.1, abs=1e-3)
        assert turn_only.end("estop") == ("hold", "") and sim.peek(pan.id, "torque_enable") == 1


def _until(out: io.StringIO, start: int, text: str, timeout_s: float = 20.0) -> str:
    """The output after `start` once it shows `text` (the teach loop runs in a thread)."""
    deadline = time.monotonic() + timeout_s
    while text not in out.getvalue()[start:]:
        assert time.monotonic() < deadline, f"no {text!r} in {out.getvalue()[start:]!r}"
        time.sleep(0.01)
    return out.getvalue()[start:]


@contextlib.contextmanager
def _terminal():
    """(master fd, slave file): a pseudo-terminal, keys typed by writing to the master."""
    master, slave = os.openpty()
    with os.fdopen(slave, "rb", buffering=0) as terminal:
        try:
            yield master, terminal
        finally:
            os.close(master)


def test_keyboard_teach_does_every_edit_from_keys_through_a_terminal(tmp_path):
    profile = figure_profile(tmp_path)
    keys_path = tmp_path / "kb.json"
    out = io.StringIO()
    settings = input_config(profile).settings_for("keyboard")
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus, \
            _terminal() as (master, terminal), \
            KeyboardSource(settings, time.monotonic, fd=terminal.fileno()) as keyboard:
        session = TeachSession(profile, bus, keys_path, joints=["neck", "jaw"])
        session.begin()
        ended = []
        loop = threading.Thread(target=lambda: ended.append(
            run_teach(session, keyboard, stdin=terminal, out=out)))
        loop.start()
        try:
            def press(data: bytes, expect: str) -> str:
                start = len(out.getvalue())
                os.write(master, data)
                return _until(out, start, expect)

            _until(out, 0, "u                  undo")  # the keyboard's own help
            assert "w                  where" in _until(out, 0, "quit (torque")
            _pose_by_hand(sim, profile, POSES["left"][1], ["neck", "jaw"])
            press(b" ", "captured key1")
            press(b" ", "not done: key 'key1' is already here; capture again")
            _pose_by_hand(sim, profile, POSES["right"][1], ["neck", "jaw"])
            press(b" ", "replaced key1")
            right_jaw = KeyframeSet.load(keys_path).get("key1").rotations[1]
            np.testing.assert_allclose(right_jaw, joint_rotation("x", [30.0]), atol=1e-3)
            press(b"\x1b[C" * 4, "cursor (+0.400, +0.000, +0.000)")
            press(b" ", "captured key2")
            press(b"\x1b[A\x1b[A", "cursor (+0.400, +0.200, +0.000)")
            press(b"m", "moved key2 to (+0.400, +0.200, +0.000)")
            press(b"w", "nearest key 'key2', 0.000 away")  # w: where, as the line command
            # Stored as placed: four 0.1 steps are 0.4, not 0.30000000000000004 + 0.1.
            assert KeyframeSet.load(keys_path).get("key2").cursor.tolist() == [0.4, 0.2, 0.0]
            press(b"r", "rename 'key2' to")
            press(b"tip\n", "renamed key2 to tip")
            assert KeyframeSet.load(keys_path).names == ("key1", "tip")
            press(b"u", "undone: the rename of key2 to tip")
            assert KeyframeSet.load(keys_path).names == ("key1", "key2")
            press(b"l", "2 key(s)")
            press(b"\x1b[3~", "deleted key2")
            press(b"e", "")
            loop.join(timeout=20)
        finally:
            if loop.is_alive():
                os.write(master, b"e")
                loop.join(timeout=20)
        assert ended == ["estop"]
        assert KeyframeSet.load(keys_path).names == ("key1",)
        session.end("exit")


def test_capture_refuses_a_moving_servo_an_unreachable_pose_and_a_cursor_off_the_box(tmp_path):
    profile = figure_profile(tmp_path)
    keys_path = tmp_path / "taught.json"
    neck_pan = profile.servo("neck_pan")
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        def hand_still_moving(_s):
            sim.hand_move(neck_pan.id, round(neck_pan.angle_to_ticks(25.0)))

        moving = TeachSession(profile, bus, keys_path, joints=["neck"], sleep=hand_still_moving)
        moving.begin()
        _pose_by_hand(sim, profile, {"neck_pan": 10.0}, ["neck"])
        with pytest.raises(CaptureRefused, match=r"servo 'neck_pan' is still moving \(1[45]\.\d° in "
                                                 r"50 ms\); hold the pose still"):
            moving.capture([0, 0, 0])
        session = TeachSession(profile, bus, keys_path, joints=["neck"])
        _pose_by_hand(sim, profile, {"neck_tilt": 60.0}, ["neck"])  # max_deg is 45
        with pytest.raises(CaptureRefused, match=r"servo 'neck_tilt' is at 60\.0°, outside its "
                                                 r"limits -40\.\.45° \(.*figure\.toml, servos\."
                                                 r"neck_tilt\)"):
            session.capture([0, 0, 0])
        _pose_by_hand(sim, profile, {"neck_tilt": 10.0}, ["neck"])
        with pytest.raises(CaptureRefused, match=r"cursor \[1\.5, 0\.0, 0\.0\] is outside the "
                                                 r"cursor box"):
            session.capture([1.5, 0, 0])
        assert not keys_path.exists()
        session.capture([0.5, 0, 0], "ok")
        with pytest.raises(CaptureRefused, match="outside the cursor box"):
            session.move("ok", [0, -2, 0])
        assert KeyframeSet.load(keys_path).get("ok").cursor.tolist() == [0.5, 0, 0]


def test_keyboard_q_quits_teach_and_shift_steps_finely(tmp_path):
    profile = figure_profile(tmp_path)
    keys_path = tmp_path / "kb.json"
    out = io.StringIO()
    settings = input_config(profile).settings_for("keyboard")
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus, \
            _terminal() as (master, terminal), \
            KeyboardSource(settings, time.monotonic, fd=terminal.fileno()) as keyboard:
        session = TeachSession(profile, bus, keys_path, joints=["neck", "jaw"])
        session.begin()
        ended = []
        loop = threading.Thread(target=lambda: ended.append(
            run_teach(session, keyboard, stdin=terminal, out=out)))
        loop.start()
        try:
            _until(out, 0, "q                  quit")
            assert "e                  e-stop" in out.getvalue()
            start = len(out.getvalue())
            os.write(master, b"\x1b[C" + b"\x1b[1;2C" * 3)  # right, then Shift-right x3
            _until(out, start, "cursor (+0.130, +0.000, +0.000)")
            os.write(master, b" ")
            _until(out, start, "captured key1")
            os.write(master, b"q")
            loop.join(timeout=20)
        finally:
            if loop.is_alive():
                os.write(master, b"e")
                loop.join(timeout=20)
        assert ended == ["exit"]  # q: a normal exit (on_exit), not the e-stop
        assert KeyframeSet.load(keys_path).get("key1").cursor.tolist() == [0.13, 0.0, 0.0]
        session.end("exit")


def test_with_line_commands_a_moving_cursor_does_not_scroll_the_terminal(tmp_path):
    profile = figure_profile(tmp_path)
    out = io.StringIO()
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        session = TeachSession(profile, bus, tmp_path / "t.json", joints=["neck"])
        session.begin()
        read_fd, write_fd = os.pipe()
        writer = threading.Timer(1.0, lambda: (os.write(write_fd, b"w\nq\n"),
                                               os.close(write_fd)))
        writer.start()
        with os.fdopen(read_fd) as commands, open_source("figure8", input_config(profile)) as src:
            assert run_teach(session, src, stdin=commands, out=out) == "exit"
        writer.join()
        session.end("exit")
    cursor_lines = [line for line in out.getvalue().splitlines() if line.startswith("cursor (")]
    # 1 s of a figure-eight in motion: the first line, then only the one w asked for
    # (it used to be a line every 0.25 s: five).
    assert len(cursor_lines) == 2, out.getvalue()
    assert "w                  where" in out.getvalue()


def test_with_the_keyboard_too_the_cursor_line_comes_when_the_cursor_rests(tmp_path):
    from driver.input import InputState

    class HeldArrow:
        """The keyboard input while → is held for 2 s, then let go; q at 3 s."""

        kind, estop, quit_key = "keyboard", "the e key", True

        def poll(self, now_s):
            return InputState(np.array([0.2 * min(now_s, 2.0), 0.0, 0.0]), 0,
                              ("quit",) if now_s >= 3.0 else ())

    profile = figure_profile(tmp_path)
    out = io.StringIO()
    steps = iter(range(10**6))
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        session = TeachSession(profile, bus, tmp_path / "t.json", joints=["neck"])
        session.begin()
        # The loop's clock, 20 ms a poll: the same lines on a machine however busy.
        assert run_teach(session, HeldArrow(), out=out, clock=lambda: 0.02 * next(steps),
                         poll_hz=1000.0) == "exit"
        session.end("exit")
    cursor_lines = [line for line in out.getvalue().splitlines() if line.startswith("cursor (")]
    # The first line, then the one where the cursor came to rest (it used to be a line
    # every 0.25 s while the arrow was held: eight more).
    assert cursor_lines == ["cursor (+0.000, +0.000, +0.000)", "cursor (+0.400, +0.000, +0.000)"]


def test_teach_writes_no_goal_to_a_limp_servo_so_torque_on_by_goal_update_keeps_it_limp(
        tmp_path):
    # Drive Mode bit 3 (Torque On by Goal Update): a goal written to a servo with torque off
    # turns its torque on. Set on every servo after connect (whatever connect checks): the
    # joints teach makes limp must stay limp, the held ones hold.
    profile = figure_profile(tmp_path)
    limp = {s for j in ("neck", "jaw") for s in profile.joint(j).servos}
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        for spec in profile.servos:
            sim.poke(spec.id, "drive_mode", sim.peek(spec.id, "drive_mode") | 0x08)
        session = TeachSession(profile, bus, tmp_path / "t.json", joints=["neck", "jaw"])
        session.begin()
        torque = {s.name: sim.peek(s.id, "torque_enable") for s in profile.servos}
        assert torque == {s.name: int(s.name not in limp) for s in profile.servos}
        _pose_by_hand(sim, profile, POSES["left"][1], ["neck", "jaw"])  # refused if stiff
        session.capture([0, 0, 0], "a")
        assert all(sim.peek(profile.servo(s).id, "torque_enable") == 0 for s in limp)
        assert session.end("exit") == ("torque_off", "")


@pytest.mark.parametrize("on_exit", ["hold", "torque_off"])
def test_a_servo_gone_silent_in_teach_is_named_and_the_others_get_the_policy(tmp_path, on_exit):
    profile = figure_profile(tmp_path, on_exit=on_exit)
    jaw = profile.servo("jaw")
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        session = TeachSession(profile, bus, tmp_path / "t.json", joints=["neck", "jaw"])
        session.begin()
        sim.inject("absent", servo_id=jaw.id)  # its cable pulled
        action, unreached = session.end("exit")
        torque = {s.id: sim.peek(s.id, "torque_enable") for s in profile.servos}
        sim.clear_faults()
    assert action == on_exit
    assert torque.pop(jaw.id) == 0  # limp since begin: nothing reached it
    if on_exit == "hold":
        assert set(torque.values()) == {1}  # the taught neck too, held where the hand left it
        assert unreached == "torque on did not reach bus 'body' servo 3 (jaw) (may be limp)"
    else:
        assert set(torque.values()) == {0}
        assert unreached == ("torque off did not reach bus 'body' servo 3 (jaw) (torque may "
                             "still be on)")


def test_an_edit_the_disk_refuses_is_refused_and_teach_goes_on(tmp_path, monkeypatch):
    import errno

    import spatialkey.files

    profile = figure_profile(tmp_path)
    keys_path = tmp_path / "taught.json"
    write = spatialkey.files.atomic_write_text
    on_disk = []  # the file as each save finds it

    def full_disk_at_times(path, text, **options):  # the 2nd and 4th save meet a full disk
        on_disk.append(Path(path).read_bytes() if Path(path).exists() else None)
        if len(on_disk) in (2, 4):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        write(path, text, **options)

    monkeypatch.setattr(spatialkey.files, "atomic_write_text", full_disk_at_times)
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        session = TeachSession(profile, bus, keys_path, joints=["neck"])
        session.begin()
        session.capture([0.5, 0, 0], "k0")
        before = keys_path.read_bytes()
        out = io.StringIO()
        read_fd, write_fd = os.pipe()
        os.write(write_fd, b"a k1\na k1\nu\nl\nq\n")
        os.close(write_fd)
        with os.fdopen(read_fd) as commands, open_source(
                f"script:{hold_script(tmp_path, [0, 0, 0])}", input_config(profile)) as src:
            assert run_teach(session, src, stdin=commands, out=out) == "exit"
        session.end("exit")
    text = out.getvalue()
    assert (f"not done: the capture of k1 at (+0.000, +0.000, +0.000) was not saved: "
            f"{keys_path}: No space left on device. Nothing was lost: {keys_path} is as it "
            "was and the session goes on") in text
    assert on_disk[2] == before  # the refused capture left the file byte for byte
    assert "captured k1" in text  # the same capture again, once the disk takes it
    assert ("not done: the undo of the capture of k1 at (+0.000, +0.000, +0.000) was not "
            "saved") in text
    assert "2 key(s)" in text  # the undo refused: the session still has k1, as the file does
    assert KeyframeSet.load(keys_path).names == ("k0", "k1") == session.keys.names
    assert len(on_disk) == 4
    assert session.history[-1][1] == "the capture of k1 at (+0.000, +0.000, +0.000)"

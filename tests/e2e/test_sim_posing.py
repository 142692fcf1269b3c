"""Posing the simulated figure from the commands' own screens, through the simulator's
control channel: teach --sim → keys → perform reproduces the taught ticks, and
calibrate --sim takes its hand moves from the same keys. Teach and calibrate run on a real
terminal (a pty), as children; the performances that check the keys run in this process."""

from __future__ import annotations

import os
import re
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from driver.profile import load_profile
from driver.simcontrol import SimControl
from spatialkey.performance import read_performance, servo_key
from tests.cli_run import run_cli

ROOT = Path(__file__).resolve().parents[2]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(
    p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))


class Terminal:
    """A CLI child on a pseudo-terminal: keys typed by writing to it, its screen read back."""

    def __init__(self, *args):
        self.master, slave = os.openpty()
        self.proc = subprocess.Popen([sys.executable, "-m", "driver.cli", *map(str, args)],
                                     stdin=slave, stdout=slave, stderr=slave, env=ENV,
                                     start_new_session=True)
        os.close(slave)
        self.screen = ""

    def until(self, pattern: str, timeout_s: float = 60.0) -> re.Match:
        start = len(self.screen)
        deadline = time.monotonic() + timeout_s
        while True:
            found = re.search(pattern, self.screen[start:])
            if found:
                return found
            left = deadline - time.monotonic()
            assert left > 0, f"no {pattern!r} on the screen: {self.screen[start:]!r}"
            if select.select([self.master], [], [], min(left, 0.5))[0]:
                try:
                    self.screen += os.read(self.master, 65536).decode(errors="replace")
                except OSError:  # the child closed the terminal
                    assert re.search(pattern, self.screen[start:]), self.screen[start:]

    def type(self, keys: str | bytes, expect: str) -> re.Match:
        os.write(self.master, keys.encode() if isinstance(keys, str) else keys)
        return self.until(expect)

    def close(self, timeout_s: float = 30.0) -> int:
        """Its exit code, reading its screen meanwhile (a full terminal would block it)."""
        deadline = time.monotonic() + timeout_s
        try:
            while self.proc.poll() is None and time.monotonic() < deadline:
                if select.select([self.master], [], [], 0.2)[0]:
                    try:
                        self.screen += os.read(self.master, 65536).decode(errors="replace")
                    except OSError:
                        time.sleep(0.05)
            return self.proc.wait(1.0)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            os.close(self.master)


def _figure(tmp_path) -> Path:
    text = FIGURE.read_text()
    text = re.sub(r"stall_timeout_ms = \d+", "stall_timeout_ms = 2000", text)  # shared machine
    path = tmp_path / "figure.toml"
    path.write_text(text)
    return path


def test_teach_keys_pose_the_simulator_and_perform_reproduces_the_taught_ticks(tmp_path):
    path = _figure(tmp_path)
    profile = load_profile(path)
    keys_path, socket = tmp_path / "keys.json", tmp_path / "sim.sock"
    teach = Terminal("teach", path, keys_path, "--sim", "--input", "keyboard",
                     "--control", socket)
    taught = {}
    try:
        teach.until(r"\[ \] choose the servo")
        with SimControl(socket) as control:
            def present() -> dict[str, int]:
                return {servo_key(s.bus, s.id): control.peek(s.id, "present_position")
                        for s in profile.servos}

            # neck_pan (the first servo) +30 degrees, neck_tilt -10: capture at the centre.
            teach.type(">>>", r"neck_pan: \+30\.0 deg")
            teach.type("]", "moving neck_tilt")
            teach.type("<", r"neck_tilt: -10\.0 deg")
            teach.type(" ", "captured key1")
            taught["key1"] = present()
            # Cursor to +0.4 in x, neck_pan to -30, jaw (third) to +20: a second key.
            teach.type("\x1b[C" * 4, r"cursor \(\+0\.400, \+0\.000, \+0\.000\)")
            teach.type("[", "moving neck_pan")
            teach.type("<" * 6, r"neck_pan: -30\.0 deg")
            teach.type("]]", "moving jaw")
            teach.type(">>", r"jaw: \+20\.0 deg")
            teach.type(" ", "captured key2")
            taught["key2"] = present()
        teach.type("e", "teach: estop")
    finally:
        assert teach.close() == 0, teach.screen
    assert taught["key1"]["body:1"] == 2048 + round(30 * 4096 / 360)
    assert taught["key2"]["body:3"] != taught["key1"]["body:3"]
    for name, cursor in (("key1", "0,0,0"), ("key2", "0.4,0,0")):
        hold = tmp_path / f"{name}.csv"
        hold.write_text(f"t,x,y,z\n0,{cursor}\n")
        take = tmp_path / f"{name}.jsonl"
        run = run_cli("perform", path, keys_path, "--sim", "--input", f"script:{hold}",
                      "--duration", "1.2", "--record", take, "--priority", "normal")
        assert run.returncode == 0, run.stderr
        last = read_performance(take).ticks[-1].goals
        for servo, ticks in taught[name].items():
            assert abs(last[servo] - ticks) <= 1, (name, servo, last[servo], ticks)


def test_calibrate_sim_takes_its_hand_moves_from_its_own_keys(tmp_path):
    path = _figure(tmp_path)
    shutil.copy(path, tmp_path / "before.toml")
    run = Terminal("calibrate", path, "jaw", "--sim", "--yes")
    try:
        run.until("step 1")
        run.type("<<<", r"jaw: -30\.0 deg")
        run.type(">>>>>>", r"jaw: \+30\.0 deg")
        run.type("<<<", r"jaw: \+0\.0 deg")
        run.type(".", r"jaw: \+1\.0 deg")
        run.type("\r", "step 2")
        run.type("\r", "step 3")
        run.type(">>", r"jaw: \+21\.0 deg")
        run.type("\r", "jaw: direction \\+1")
        run.until("wrote ")
    finally:
        assert run.close() == 0, run.screen
    jaw = load_profile(path).servo("jaw")
    before = load_profile(tmp_path / "before.toml").servo("jaw")
    # Rest at +1 degree (11 ticks) of the old zero; seen -30..+30 degrees (-341..+341 ticks)
    # around that zero: from the rest, -352 and +330 ticks = -30.94..+29.00 degrees; 2
    # inside, rounded inwards.
    assert jaw.zero_ticks == before.zero_ticks + 11
    assert (jaw.direction, jaw.min_deg, jaw.max_deg) == (1, -28.9, 27.0)
    others = [s for s in load_profile(path).servos if s.name != "jaw"]
    assert others == [s for s in load_profile(tmp_path / "before.toml").servos
                      if s.name != "jaw"]


# A Protocol 1.0 (AX, MX) and a Feetech SCS figure: a neck and the jaw that is calibrated.
NEW_PROTOCOL_FIGURE = """\
name = "{protocol}_figure"

[safety]
on_fault = "hold"
on_exit = "torque_off"
stall_timeout_ms = 2000

[cursor]
box_min = [-1.0, -1.0, -1.0]
box_max = [1.0, 1.0, 1.0]

[buses.body]
protocol = "{protocol}"
port = "/dev/ttyUSB0"
baudrate = 1000000

[servos.neck]
bus = "body"
id = 1
model = "{neck}"
zero = {neck_zero}
direction = 1
min_deg = -60.0
max_deg = 60.0
max_speed_dps = 200.0

[servos.jaw]
bus = "body"
id = 2
model = "{jaw}"
zero = 512
direction = 1
min_deg = -60.0
max_deg = 60.0
max_speed_dps = 200.0

[joints.neck]
axes = "z"
servos = ["neck"]

[joints.jaw]
axes = "x"
servos = ["jaw"]
"""


@pytest.mark.parametrize("protocol, neck, neck_zero, jaw, shown, turn, rest, limits, direction", [
    # An AX-12A jaw on a bus with an MX-28 (read in turn, as a bus with an AX is): 1024
    # ticks over 300 deg, 3.413 a degree, each key landing on a whole degree: -30 is 410
    # (409.6), +30 614, +1 515 (515.4). Seen 410..614 around the rest 515: -105..+99 ticks,
    # -30.76..+29.00 deg; 2 inside, rounded inwards. Step 3 up: +11 is 550, +21 584.
    ("dynamixel1", "MX-28", 2048, "AX-12A",
     ("-29.9", 410, "+29.9", 614, "+0.0", 512, "+0.9", 515), (">>", "+21.1", 584),
     515, (-28.7, 27.0), 1),
    # An SCS15 jaw (1024 ticks over 200 deg, 5.12 a degree) beside an SCS0009: -30 is 358
    # (358.4), +30 666 (665.6), +1 517 (517.1). Step 3 down, to -9 466 (465.9) and -19
    # 415 (414.7): direction -1, so seen 358..666 around 517 is +31.05..-29.10 deg.
    ("feetech-scs", "SCS0009", 512, "SCS15",
     ("-30.1", 358, "+30.1", 666, "+0.0", 512, "+1.0", 517), ("<<", "-18.9", 415),
     517, (-27.1, 29.0), -1),
])
def test_calibrate_sim_poses_a_1_0_and_an_scs_figure_from_its_own_keys(
        tmp_path, protocol, neck, neck_zero, jaw, shown, turn, rest, limits, direction):
    path = tmp_path / "figure.toml"
    path.write_text(NEW_PROTOCOL_FIGURE.format(protocol=protocol, neck=neck,
                                               neck_zero=neck_zero, jaw=jaw))
    shutil.copy(path, tmp_path / "before.toml")
    low, low_ticks, high, high_ticks, mid, mid_ticks, up1, up1_ticks = shown
    turn_keys, turned, turned_ticks = turn

    def at(angle: str, ticks: int) -> str:
        return rf"jaw: {re.escape(angle)} deg \({ticks} ticks\)"

    run = Terminal("calibrate", path, "jaw", "--sim", "--yes")
    try:
        run.until("step 1")
        run.type("<<<", at(low, low_ticks))
        run.type(">>>>>>", at(high, high_ticks))
        run.type("<<<", at(mid, mid_ticks))
        run.type(".", at(up1, up1_ticks))
        run.type("\r", "step 2")
        run.type("\r", "step 3")
        run.type(turn_keys, at(turned, turned_ticks))
        run.type("\r", rf"jaw: direction {re.escape(f'{direction:+d}')}")
        run.until("wrote ")
    finally:
        assert run.close() == 0, run.screen
    got = load_profile(path).servo("jaw")
    assert got.zero_ticks == rest
    assert (got.direction, got.min_deg, got.max_deg) == (direction, *limits)
    others = [s for s in load_profile(path).servos if s.name != "jaw"]
    assert others == [s for s in load_profile(tmp_path / "before.toml").servos
                      if s.name != "jaw"]

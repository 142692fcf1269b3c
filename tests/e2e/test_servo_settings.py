"""Servos left the way real ones often are (by another tool, a calibration, a wheel
project) are refused by `perform` with torque never on; `configure` makes them match
the profile and `perform` then runs. Through the commands, on the simulator."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import pytest

from driver.cli import main
from driver.profile import load_profile
from tests.cli_run import run_cli
from tests.e2e.conftest import ROOT, start_sim

KEYS = {"dxl_figure.toml": "figure_keys.json", "so101_follower.toml": "so101_keys.json"}
SHIPPED_PORT = {"dxl_figure.toml": "/dev/ttyUSB0", "so101_follower.toml": "/dev/ttyACM0"}


def rig_profile(tmp_path, shipped: str, port: str | None = None):
    """A shipped profile, its port pointed at `port` (a SimulatedBus this test started)."""
    text = (ROOT / "hw_profiles" / shipped).read_text()
    if port is not None:
        text = text.replace(f'port = "{SHIPPED_PORT[shipped]}"', f'port = "{port}"')
    path = tmp_path / shipped
    path.write_text(text)
    return load_profile(path)


def perform(profile, shipped: str) -> list[str]:
    # 0.2 s is 20 ticks at the default 100 Hz: the run after configure has started and ended
    # as asked, which is all the test needs of it.
    return ["perform", str(profile.path), str(ROOT / "spatialkey" / "examples" / KEYS[shipped]),
            "--input", "figure8", "--duration", "0.2", "--status", "off"]


CASES = [
    ("dxl_figure.toml", 4, {"operating_mode": 1, "goal_velocity": 200},
     r"Operating Mode \(register 11\) is 1 \(velocity control\), needs 3 \(position control\)"),
    ("dxl_figure.toml", 6, {"max_position_limit": 2500},
     r"Max Position Limit \(register 48\) is 2500, needs at least 3527 \(the profile's 130 "
     r"deg\)"),
    ("dxl_figure.toml", 7, {"drive_mode": 1},
     r"Drive Mode \(register 10\) is 0x01 \(reverse bit set\), needs the reverse bit clear"),
    ("dxl_figure.toml", 8, {"homing_offset": 300},
     r"Homing Offset \(register 20\) is 300, needs 0 \(the profile's homing_offset\): every "
     r"angle would be \+26.4 deg off"),
    ("so101_follower.toml", 2, {"operating_mode": 1, "goal_speed": 800},
     r"Operating Mode \(register 33\) is 1 \(wheel mode\), needs 0 \(position mode\)"),
    ("so101_follower.toml", 3, {"max_torque_limit": 0},
     r"Max Torque \(register 16\) is 0, needs more than 0"),
]


@pytest.mark.filterwarnings("ignore::driver.bus.ServoConfigWarning")
@pytest.mark.parametrize(("shipped", "servo_id", "pokes", "message"), CASES,
                         ids=[f"{c[0].split('_')[0]}-{next(iter(c[2]))}" for c in CASES])
def test_perform_refuses_with_torque_never_on_then_configure_fixes_it(
        tmp_path, capsys, shipped, servo_id, pokes, message):
    base = rig_profile(tmp_path, shipped)
    with start_sim(base) as sim:
        profile = rig_profile(tmp_path, shipped, port=sim.port)
        servo = next(s for s in profile.servos if s.id == servo_id)
        for field, value in pokes.items():
            sim.poke(servo_id, field, value)
        before = {s.id: sim.peek(s.id, "present_position") for s in profile.servos}

        assert main(perform(profile, shipped)) == 1
        err = capsys.readouterr().err
        assert re.search(rf"^  bus '{servo.bus}' servo {servo_id} \({servo.name}\): {message}",
                         err, re.M), err
        assert f"Fix: run `spatialkey configure {profile.path}`" in err
        time.sleep(0.3)  # a servo that had been switched on in velocity or wheel mode spins
        assert {sim.peek(s.id, "torque_enable") for s in profile.servos} == {0}
        assert {s.id: sim.peek(s.id, "present_position") for s in profile.servos} == before

        assert main(["configure", str(profile.path), "--yes"]) == 0
        out = capsys.readouterr().out
        assert re.search(rf"^bus '{servo.bus}' servo {servo_id} \({servo.name}\): \d+ "
                         "registers? written and read back; torque off$", out, re.M), out

        assert main(perform(profile, shipped)) == 0
        assert "exit: ran its 0.2 s" in capsys.readouterr().err


def test_configure_with_no_terminal_and_no_yes_writes_nothing(tmp_path):
    base = rig_profile(tmp_path, "dxl_figure.toml")
    with start_sim(base, configured=False) as sim:
        profile = rig_profile(tmp_path, "dxl_figure.toml", port=sim.port)
        sim.poke(4, "operating_mode", 1)
        run = run_cli("configure", profile.path, input="")  # stdin a pipe: no terminal
        assert run.returncode == 1
        assert "  Operating Mode (11): 1 -> 3  (goals are ignored" in run.stdout
        assert run.stderr.strip() == ("spatialkey configure: error: nothing written: there is no "
                                      "terminal to ask on; run it again with --yes to write "
                                      "these changes")
        assert sim.peek(4, "operating_mode") == 1
        assert sim.peek(1, "max_position_limit") == 4095


def test_configure_asks_on_the_terminal_and_writes_only_on_yes(tmp_path):
    base = rig_profile(tmp_path, "so101_follower.toml")
    with start_sim(base, configured=False) as sim:
        profile = rig_profile(tmp_path, "so101_follower.toml", port=sim.port)
        sim.poke(5, "homing_offset", -40)
        sim.poke(5, "lock", 1)
        for answer, code in ((b"n\n", 1), (b"y\n", 0)):
            controller, terminal = os.openpty()
            try:
                child = subprocess.Popen(
                    [sys.executable, "-m", "driver.cli", "configure", str(profile.path)],
                    stdin=terminal, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                    env=dict(os.environ, PYTHONPATH=str(ROOT)))
                os.write(controller, answer)
                out, err = child.communicate(timeout=120)
            finally:
                os.close(controller)
                os.close(terminal)
            assert child.returncode == code, err
            assert b"  Homing Offset (31): -40 -> 0" in out
            assert b"write these settings into 6 servos, torque off? [y/N]" in out
        assert b"bus 'arm' servo 5 (wrist_roll): 3 registers written and read back" in out
        assert (sim.peek(5, "homing_offset"), sim.peek(5, "lock")) == (0, 1)

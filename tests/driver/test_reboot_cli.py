"""`spatialkey reboot`: a latched hardware error injected in the simulator is
cleared by the command (Dynamixel), or named with the power-cycle advice (Feetech)."""

from __future__ import annotations

import re
from contextlib import contextmanager
from pathlib import Path

import pytest

from driver.bus import FeedbackFault, RigBus
from driver.cli import main
from driver.errors import ServoFaultError
from driver.profile import load_profile
from sim import SimulatedBus

SHIPPED = Path(__file__).resolve().parents[2] / "hw_profiles"


@contextmanager
def rig_on_sim(tmp_path, rig_file: str):
    """A copy of a shipped profile whose one bus is a simulator pty, and that simulator."""
    profile = load_profile(SHIPPED / rig_file)
    (bus,) = profile.buses
    with SimulatedBus(bus.protocol, {s.id: s.model for s in profile.servos}, bus.baudrate,
                      bus.name) as sim:
        path = tmp_path / rig_file
        path.write_text((SHIPPED / rig_file).read_text().replace(
            f'port = "{bus.port}"', f'port = "{sim.port}"'))
        yield path, sim


def test_reboots_the_servos_that_report_an_error_and_checks_it_cleared(tmp_path, capsys):
    with rig_on_sim(tmp_path, "dxl_figure.toml") as (path, sim):
        sim.inject("hardware_error", servo_id=3, kind="overload")
        # Not an overheat: that one holds through a reboot while the motor is still hot.
        sim.inject("hardware_error", servo_id=6, kind="input_voltage")
        # What the live loop reports names the command, with this profile's path to paste.
        fix = re.escape(f"clear it with `spatialkey reboot {path}` (reboots the servo)")
        with RigBus(load_profile(path)) as rig:
            with pytest.raises(FeedbackFault, match=fix):
                rig.read_feedback()
            with pytest.raises(ServoFaultError, match=fix):
                rig.set_torque(["jaw"], on=True)
        assert main(["reboot", str(path)]) == 0
        out = capsys.readouterr().out
        assert "bus 'body' servo 3 (jaw): rebooted, no hardware error" in out
        assert "bus 'body' servo 6 (l_elbow): rebooted, no hardware error" in out
        assert "neck_pan" not in out  # healthy servos are left alone
        assert [sim.peek(i, "hardware_error_status") for i in (3, 6)] == [0, 0]
        with RigBus(load_profile(path)) as rig:
            rig.set_torque(["jaw"], on=True)  # refused before the reboot
            assert sim.peek(3, "torque_enable") == 1


def test_named_joints_are_rebooted_and_a_healthy_rig_has_nothing_to_do(tmp_path, capsys):
    with rig_on_sim(tmp_path, "dxl_figure.toml") as (path, sim):
        assert main(["reboot", str(path)]) == 0
        assert "nothing to reboot" in capsys.readouterr().out
        sim.inject("hardware_error", servo_id=2, kind="input_voltage")
        assert main(["reboot", str(path), "neck"]) == 0  # a joint: both its servos
        out = capsys.readouterr().out
        assert "servo 1 (neck_pan): rebooted" in out and "servo 2 (neck_tilt): rebooted" in out
        assert sim.peek(2, "hardware_error_status") == 0
        assert main(["reboot", str(path), "tail"]) == 1
        assert "no servo or joint named 'tail'" in capsys.readouterr().err


def test_feetech_has_no_reboot_so_the_command_asks_for_a_power_cycle(tmp_path, capsys):
    with rig_on_sim(tmp_path, "so101_follower.toml") as (path, sim):
        sim.inject("hardware_error", servo_id=2, kind="overload")
        assert main(["reboot", str(path)]) == 1
        err = capsys.readouterr().err
        assert ("bus 'arm' servo 2 (shoulder_lift): hardware error overload; Feetech STS servos "
                "have no REBOOT instruction: remove the cause, then power-cycle the servo") in err
        assert sim.peek(2, "status") != 0
        sim.inject("brownout", servo_id=2)
        assert main(["reboot", str(path)]) == 0


def test_a_silent_servo_is_named_and_fails_the_command(tmp_path, capsys):
    with rig_on_sim(tmp_path, "dxl_figure.toml") as (path, sim):
        sim.inject("hardware_error", servo_id=1, kind="overload")
        sim.inject("absent", servo_id=9)
        assert main(["reboot", str(path)]) == 1  # connect fails: servo 9 does not answer
        assert "servo(s) 9 (r_elbow) do not answer" in capsys.readouterr().err


def test_sim_runs_against_a_fresh_simulator(capsys):
    assert main(["reboot", str(SHIPPED / "dxl_figure.toml"), "--sim"]) == 0
    assert "nothing to reboot" in capsys.readouterr().out

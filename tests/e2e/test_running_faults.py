"""What the running loop reads back and acts on, end to end on the simulator: torque lost
(a brown-out), a blocked horn, a servo forced outside its limits, a servo answering late.
Each ends the run naming the servo, under the profile's `on_fault` policy. The module's
tests share one simulator process, each taking it fresh (`fresh_sim`)."""

import os
import signal
import subprocess
import sys
import time

import pytest

from driver.cli.perform import summary
from spatialkey.performance import read_performance
from tests.e2e.conftest import ROOT, STALL_MS, BusyHost, figure_profile, fresh_sim, keyset
from tests.e2e.test_safety import _run


def _profile(tmp_path, safety: str = "", **kwargs):
    """The figure with `safety` lines added to its [safety] table."""
    profile = figure_profile(tmp_path, **kwargs)
    text = profile.path.read_text()
    text = text.replace("[cursor]", f"{safety}\n[cursor]", 1)
    profile.path.write_text(text)
    from driver.profile import load_profile

    return load_profile(profile.path)


def _torque(sim, profile) -> dict[int, int]:
    return {s.id: sim.peek(s.id, "torque_enable") for s in profile.servos}


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_a_brownout_of_one_servo_stops_the_run_naming_it(shared_sim, tmp_path, on_fault):
    profile = figure_profile(tmp_path, on_fault=on_fault)
    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path,
                            during=lambda s: s.inject("brownout", servo_id=6))
        assert result.event == "torque_lost" and result.action == on_fault, result.message
        assert result.message.startswith(
            "torque is off on bus 'body' servo 6 (l_elbow), though this run left it on: its "
            "RAM is back to its defaults, so it was reset: a brown-out")
        assert perf.stop["stop"] == "torque_lost" and len(perf.ticks) > 5
        torque = _torque(sim, profile)
        assert torque.pop(6) == 0  # the reset servo is limp whatever the policy
        assert set(torque.values()) == ({1} if on_fault == "hold" else {0})


def test_a_brownout_of_the_whole_bus_names_every_servo(shared_sim, tmp_path):
    profile = figure_profile(tmp_path, on_fault="torque_off")
    with fresh_sim(shared_sim, profile) as sim:
        result, _ = _run(profile, sim, tmp_path, during=lambda s: s.inject("brownout"))
        assert result.event == "torque_lost", result.message
        for s in profile.servos:
            assert f"bus 'body' servo {s.id} ({s.name})" in result.message
        assert set(_torque(sim, profile).values()) == {0}


def test_perform_exits_non_zero_on_a_brownout(shared_sim, tmp_path):
    keys_path = tmp_path / "keys.json"
    record = tmp_path / "run.jsonl"
    profile = figure_profile(tmp_path)
    keyset(profile).save(keys_path)
    with fresh_sim(shared_sim, profile) as sim:
        profile_path = figure_profile(tmp_path, port=sim.port).path
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        child = subprocess.Popen(
            [sys.executable, "-m", "driver.cli", "perform", str(profile_path), str(keys_path),
             "--input", "figure8", "--duration", "60", "--record", str(record),
             "--status", "plain"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        try:
            deadline = time.monotonic() + 60
            while not record.exists() or len(record.read_text().splitlines()) < 30:
                assert child.poll() is None, child.communicate()
                assert time.monotonic() < deadline, "the performance never got going"
                time.sleep(0.05)
            sim.inject("brownout", servo_id=2)
            out, err = child.communicate(timeout=30)
        finally:
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
                child.wait(timeout=30)
        assert child.returncode == 1, (out, err)
        assert "torque_lost: torque is off on bus 'body' servo 2 (neck_tilt)" in out
        assert read_performance(record).stop["stop"] == "torque_lost"


def test_a_blocked_horn_is_a_tracking_fault_before_its_overload_shutdown(shared_sim, tmp_path):
    # The simulated XL430 latches overload after 1 s at full push; the tracking check
    # must name the servo sooner than that.
    profile = _profile(tmp_path, "tracking_error_deg = 3.0\ntracking_timeout_ms = 300",
                       on_fault="torque_off")
    blocked_at = []

    def block(s):
        blocked_at.append(time.monotonic())
        s.inject("blocked", servo_id=1)

    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path, during=block, after_s=1.0)
        stopped = time.monotonic()
        assert result.event == "tracking", result.message
        assert result.message.startswith(
            "bus 'body' servo 1 (neck_pan) has stayed more than 3 deg from its goal for ")
        assert "tracking_timeout_ms 300" in result.message
        assert sim.peek(1, "hardware_error_status") == 0  # the overload never latched
        assert perf.stop["stop"] == "tracking" and result.action == "torque_off"
        assert stopped - blocked_at[0] < 10.0
        assert set(_torque(sim, profile).values()) == {0}


def test_a_servo_forced_outside_its_limits_is_an_out_of_limits_fault(shared_sim, tmp_path):
    profile = figure_profile(tmp_path)

    def force(s):
        # Held by a hand (an obstacle) while its reading jumps 180 deg: as if forced round.
        s.inject("blocked", servo_id=4)
        s.poke(4, "homing_offset", 2048)

    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path, during=force)
        assert result.event == "out_of_limits" and result.action == "hold", result.message
        assert result.message.startswith("bus 'body' servo 4 (l_shoulder_pitch) is at tick ")
        assert "more than the profile's limit_margin_deg 5" in result.message
        assert perf.stop["stop"] == "out_of_limits"


def test_a_servo_answering_late_is_named_and_the_host_is_not_blamed(shared_sim, tmp_path):
    # Servo 1's replies come 0.1 s late, past the product's reply timeout (on a pty, 25 ms),
    # and the replies of the servos read after it (its sync read chain, their retries) come
    # later still, behind its own: the read names the servo that held them up.
    profile = figure_profile(tmp_path, on_fault="torque_off")
    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path, slack_ms=None,
                            during=lambda s: s.inject("delay_reply", servo_id=1, delay_s=0.1))
        assert result.event == "servo_late", result.message
        assert result.message.startswith("bus 'body' servo 1: servo(s) 1 (neck_pan) answered "
                                         "late: their replies came after the reply timeout")
        assert "(neck_tilt) answered late" not in result.message
        assert "machine load" not in result.message
        assert perf.stop["stop"] == "servo_late"


# Replies 0.4 s late: past the tests' reply timeout (0.25 s: `SLACK_MS`), so not just slow.
@pytest.mark.parametrize("fault, params", [("absent", {}), ("delay_reply", {"delay_s": 0.4})])
def test_a_servo_that_stops_answering_is_stopped_within_the_stall_timeout(shared_sim, tmp_path,
                                                                          fault, params):
    # Whatever the reads' retries and the misses in a row add up to, the figure is stopped
    # (held: nothing to send) within stall_timeout_ms of its first missed read, which comes
    # within one read interval (feedback_every 10 at 100 Hz: 0.1 s) of the fault.
    profile = figure_profile(tmp_path, stall_timeout_ms=STALL_MS)
    faulted_s = []

    def fault_it(s):
        faulted_s.append(time.monotonic())
        s.inject(fault, servo_id=1, **params)

    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path, during=fault_it, after_s=1.0)
        stopped_s = time.monotonic()
        assert result.event in ("fault", "servo_late"), result.message
        assert faulted_s and perf.stop["stop"] == result.event and result.action == "hold"
        # Before, each read's retries took up to 1.5 s here, and three were allowed.
        assert stopped_s - faulted_s[0] < (STALL_MS + 100 + 300) / 1000, result.message
        assert f"over the profile's stall_timeout_ms {STALL_MS}" in result.message
        assert set(_torque(sim, profile).values()) == {1}


def test_a_late_host_is_still_a_stall_that_says_check_machine_load(shared_sim, tmp_path):
    profile = figure_profile(tmp_path, stall_timeout_ms=STALL_MS)
    with fresh_sim(shared_sim, profile) as sim:
        result, _ = _run(profile, sim, tmp_path, source=BusyHost(profile, at_poll=30))
        assert result.event == "stall", result.message
        assert result.message.endswith("check machine load")


def _wheel_mode(s):
    # Switched to velocity (wheel) mode behind the run's back: it ignores its goals and spins.
    s.poke(4, "operating_mode", 1)
    s.poke(4, "goal_velocity", 200)


def _blocked(s):
    s.inject("blocked", servo_id=4)


@pytest.mark.parametrize(("fault", "event", "safety"), [
    (_wheel_mode, "out_of_limits", ""),
    (_blocked, "tracking", "tracking_error_deg = 3.0\ntracking_timeout_ms = 300"),
])
def test_a_runaway_servo_goes_limp_under_hold_while_the_rest_hold(shared_sim, tmp_path, fault,
                                                                   event, safety):
    # Under `hold` the servo the stop is about kept torque on: a wheel-mode servo went on
    # spinning past its limits after the stop. Now it alone is switched off, and read back.
    profile = _profile(tmp_path, safety, on_fault="hold")
    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path, during=fault, after_s=0.5)
        assert result.event == event and result.action == "hold", result.message
        assert perf.stop["stop"] == event and perf.stop["message"] == result.message
        assert result.offending == ("l_shoulder_pitch",)
        assert result.torque_off_read == ("l_shoulder_pitch",)
        assert result.message.endswith("; bus 'body' servo 4 (l_shoulder_pitch) switched off "
                                       "whatever the torque policy, read back off")
        torque = _torque(sim, profile)
        assert torque.pop(4) == 0 and set(torque.values()) == {1}
        sim.clear_faults()
        stopped = sim.peek(4, "present_position")
        time.sleep(0.5)
        assert abs(sim.peek(4, "present_position") - stopped) < 50  # coasting, not spinning
    assert "; torque hold on the others. " in summary(result)


def test_a_profile_may_switch_the_whole_figure_off_for_one_event(shared_sim, tmp_path):
    profile = _profile(tmp_path, '[safety.on_event]\nout_of_limits = "torque_off"',
                       on_fault="hold")
    assert profile.safety.action_for("out_of_limits") == "torque_off"
    assert profile.safety.action_for("stall") == "hold"
    with fresh_sim(shared_sim, profile) as sim:
        result, _ = _run(profile, sim, tmp_path, during=_wheel_mode, after_s=0.5)
        assert result.event == "out_of_limits" and result.action == "torque_off"
        assert result.torque_off_read == profile.servo_arrays.names
        assert set(_torque(sim, profile).values()) == {0}


def test_torque_off_confirmed_by_read_back_despite_late_write_replies(shared_sim, tmp_path):
    # The servo's replies come 0.3 s late, after the reply timeout: its torque off write
    # is not confirmed, but the servo did switch off; the read-back waits long enough to
    # hear it say so, and the stop says what was read, not "did not reach".
    profile = figure_profile(tmp_path, on_fault="torque_off")
    with fresh_sim(shared_sim, profile) as sim:
        result, _ = _run(profile, sim, tmp_path,
                         during=lambda s: s.inject("delay_reply", servo_id=1, delay_s=0.3))
        assert result.event == "servo_late" and result.action == "torque_off", result.message
        assert result.torque_off_failed == ()
        assert "did not reach" not in result.message and "may still be on" not in result.message
        assert "; torque off, read back off on every servo. " in summary(result)
        assert set(_torque(sim, profile).values()) == {0}

"""Safety end to end: each stop ends the run cleanly under the profile's policy, and the
recording made so far stays readable."""

import errno
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from driver.input import open_source
from driver.live import Layer, LiveLoop, torque_text
from driver.session import input_config, recording_header
from spatialkey.performance import PerformanceWriter, read_performance
from tests.e2e.conftest import (
    ROOT,
    STALL_MS,
    BusyHost,
    figure_profile,
    keyset,
    rig_bus,
    start_sim,
)


def _run(profile, sim, tmp_path, *, during=None, after_s=0.3, clock=time.monotonic,
         duration_s=10.0, source=None):
    """Perform (figure8 unless another `source` is given) with a recording; `during(sim)`
    runs `after_s` into the run."""
    keys_path = tmp_path / "keys.json"
    keys = keyset(profile)
    keys.save(keys_path)
    record = tmp_path / "run.jsonl"
    with rig_bus(profile, sim) as bus, \
            (source or open_source("figure8", input_config(profile), clock)) as src:
        layers = [Layer("keys", keys, str(keys_path), src, src.kind)]
        loop = LiveLoop(profile, bus, layers, rate_hz=100.0, duration_s=duration_s,
                        recorder=PerformanceWriter(record, recording_header(profile, layers,
                                                                            100.0)),
                        clock=clock)
        timer = threading.Timer(after_s, during, (sim,)) if during else None
        if timer:
            timer.start()
        try:
            result = loop.run()
        finally:
            if timer:
                timer.cancel()
    return result, read_performance(record)


def _torque(sim, profile) -> set[int]:
    return {sim.peek(s.id, "torque_enable") for s in profile.servos}


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_servo_hardware_error_stops_under_on_fault(tmp_path, on_fault):
    profile = figure_profile(tmp_path, on_fault=on_fault)
    with start_sim(profile) as sim:
        result, perf = _run(profile, sim, tmp_path,
                            during=lambda s: s.inject("hardware_error", servo_id=6,
                                                      kind="overload"))
        assert result.event == "fault" and result.action == on_fault
        assert "servo 6 (l_elbow): overload, torque read off" in result.message
        assert perf.stop["stop"] == "fault" and len(perf.ticks) > 5
        torque = {s.id: sim.peek(s.id, "torque_enable") for s in profile.servos}
        assert torque[6] == 0  # the servo cut its own torque
        others = {v for i, v in torque.items() if i != 6}
        assert others == ({1} if on_fault == "hold" else {0})


def test_an_input_voltage_error_says_torque_is_still_on_and_the_stop_switches_it_off(tmp_path):
    # The default Shutdown mask (overload, overheating) does not cut torque for an input
    # voltage error: the message says what the read found, not "the servo cut its torque";
    # the stop then switches that servo off (read back), the rest hold.
    profile = figure_profile(tmp_path, on_fault="hold")
    with start_sim(profile) as sim:
        result, _ = _run(profile, sim, tmp_path,
                         during=lambda s: s.inject("hardware_error", servo_id=6,
                                                   kind="input_voltage"))
        assert result.event == "fault" and result.action == "hold", result.message
        assert ("servo 6 (l_elbow): input_voltage, torque read still on (its shutdown mask "
                "does not cut torque for this error)") in result.message
        assert "cut its torque" not in result.message
        assert result.message.endswith("; bus 'body' servo 6 (l_elbow) switched off whatever "
                                       "the torque policy, read back off")
        torque = {s.id: sim.peek(s.id, "torque_enable") for s in profile.servos}
        assert torque.pop(6) == 0 and set(torque.values()) == {1}


def test_loop_stall_stops_under_on_fault(tmp_path):
    profile = figure_profile(tmp_path, on_fault="torque_off", stall_timeout_ms=STALL_MS)
    with start_sim(profile) as sim:
        result, perf = _run(profile, sim, tmp_path, source=BusyHost(profile))
        assert result.event == "stall" and result.action == "torque_off"
        assert f"over the profile's stall_timeout_ms {STALL_MS}" in result.message
        assert perf.stop["stop"] == "stall" and perf.ticks
        assert _torque(sim, profile) == {0}


def test_vanished_port_ends_the_run_and_keeps_the_recording(tmp_path):
    profile = figure_profile(tmp_path, on_fault="torque_off")
    with start_sim(profile) as sim:
        result, perf = _run(profile, sim, tmp_path, during=lambda s: s.inject("vanish_port"))
        assert result.event == "fault"
        assert "port" in result.message and sim.port in result.message
        assert result.action == "torque_off"  # tried; a vanished bus cannot be told
        assert perf.stop["stop"] == "fault" and len(perf.ticks) > 5


def test_estop_button_stops_under_on_fault(tmp_path):
    profile = figure_profile(tmp_path, on_fault="torque_off",
                             extra='\n[input.buttons]\nbutton3 = "estop"\n')
    script = tmp_path / "press.csv"
    script.write_text("t,x,y,z,buttons\n0,0,0,0,0\n0.3,0.5,0,0,0\n0.31,0.5,0,0,4\n1,0,0,0,0\n")
    with start_sim(profile) as sim:
        source = open_source(f"script:{script}", input_config(profile))
        result, perf = _run(profile, sim, tmp_path, source=source)
        assert result.event == "estop" and result.action == "torque_off"
        assert "e-stop pressed on script" in result.message
        # The first tick to see the press stops before writing: no tick with it went out.
        assert perf.stop["stop"] == "estop" and perf.stop["t"] >= 0.3
        assert perf.ticks and all(tk.buttons == (0,) for tk in perf.ticks)
        assert _torque(sim, profile) == {0}


def test_vanished_input_device_ends_the_run(tmp_path):
    from driver.bench.input import SPACEMOUSE_WIRELESS
    from driver.input.devices import DeviceInfo, FakeBackend, FakeDevice

    profile = figure_profile(tmp_path)
    device = FakeDevice(DeviceInfo(b"test", 0x256F, 0xC62E), SPACEMOUSE_WIRELESS, time.monotonic)
    source = open_source("joystick:256f:c62e", input_config(profile), time.monotonic,
                         backend=FakeBackend([device]))
    with start_sim(profile) as sim:
        result, perf = _run(profile, sim, tmp_path, source=source,
                            during=lambda _: setattr(device, "unplugged", True))
        assert result.event == "fault" and result.action == "hold"
        assert "stopped answering (unplugged)" in result.message
        assert perf.stop["stop"] == "fault" and perf.ticks
        assert _torque(sim, profile) == {1}


def test_duration_ends_under_on_exit(tmp_path):
    profile = figure_profile(tmp_path, on_exit="torque_off")
    with start_sim(profile) as sim:
        result, perf = _run(profile, sim, tmp_path, duration_s=0.5)
        assert result.event == "exit" and result.action == "torque_off"
        assert perf.stop["stop"] == "exit" and _torque(sim, profile) == {0}


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_ctrl_c_stops_the_command_cleanly(tmp_path, on_fault):
    profile = figure_profile(tmp_path, on_fault=on_fault)
    keys_path = tmp_path / "keys.json"
    keyset(profile).save(keys_path)
    record = tmp_path / "run.jsonl"
    with start_sim(profile) as sim:
        profile_path = figure_profile(tmp_path, on_fault=on_fault, port=sim.port).path
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        child = subprocess.Popen(
            [sys.executable, "-m", "driver.cli", "perform", str(profile_path), str(keys_path),
             "--input", "figure8", "--record", str(record), "--status", "plain"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        try:
            deadline = time.monotonic() + 60
            while (not record.exists() or len(record.read_text().splitlines()) < 30):
                assert child.poll() is None, child.communicate()
                assert time.monotonic() < deadline, "the performance never got going"
                time.sleep(0.05)
            child.send_signal(signal.SIGINT)
            out, err = child.communicate(timeout=30)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        assert child.returncode == 130, err
        assert f"interrupt: interrupted (Ctrl-C); {torque_text(on_fault, read_back=True)}." in out
        perf = read_performance(record)
        assert perf.stop["stop"] == "interrupt" and len(perf.ticks) >= 29
        assert _torque(sim, profile) == ({1} if on_fault == "hold" else {0})


def test_a_recording_that_fails_still_stops_the_figure_safely(tmp_path):
    # The recording goes to a pipe whose reader leaves after 20 lines: a real EPIPE.
    profile = figure_profile(tmp_path, on_fault="torque_off")
    keys = keyset(profile)
    keys.save(tmp_path / "keys.json")
    fifo = tmp_path / "run.jsonl"
    os.mkfifo(fifo)
    got = []

    def reader():
        with open(fifo) as f:
            got.extend(f.readline() for _ in range(20))

    thread = threading.Thread(target=reader)
    thread.start()
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus, \
            open_source("figure8", input_config(profile)) as src:
        layers = [Layer("keys", keys, str(tmp_path / "keys.json"), src, "figure8")]
        writer = PerformanceWriter(fifo, recording_header(profile, layers, 100.0))
        loop = LiveLoop(profile, bus, layers, duration_s=10.0, recorder=writer)
        with pytest.raises(BrokenPipeError):
            loop.run()
        thread.join()
        assert len(got) == 20 and loop.ticks >= 19
        assert _torque(sim, profile) == {0}


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_a_servo_unplugged_mid_run_ends_the_run_naming_it(tmp_path, on_fault):
    profile = figure_profile(tmp_path, on_fault=on_fault)
    with start_sim(profile) as sim:
        result, perf = _run(profile, sim, tmp_path,
                            during=lambda s: s.inject("absent", servo_id=3))
        assert result.event == "fault" and result.action == on_fault
        assert "bus 'body' servo 3: servo(s) 3 (jaw) gave no valid reply" in result.message
        assert perf.stop["stop"] == "fault" and perf.stop["message"] == result.message
        # Read ticks (every 10th, the profile's feedback_every): the first ones had
        # feedback; the two missed ones before the stop had none, but their goals went out.
        reads = [tk.present for tk in perf.ticks[::10]]
        assert reads[0] is not None and reads[-2:] == [None, None]
        torque = {s.id: sim.peek(s.id, "torque_enable") for s in profile.servos}
        if on_fault == "hold":
            assert result.torque_off_failed == () and set(torque.values()) == {1}
        else:
            # The unplugged servo cannot be told; every other one is, and the stop says so.
            assert result.torque_off_failed == ("jaw",)
            assert ("torque off went to bus 'body' servo 3 (jaw), but no reply to the "
                    "read-back (torque may still be on)" in result.message)
            assert torque.pop(3) == 1 and set(torque.values()) == {0}


def test_a_recording_that_fills_the_disk_still_stops_the_figure_and_says_why(tmp_path):
    profile = figure_profile(tmp_path, on_fault="torque_off")
    keys = keyset(profile)
    keys.save(tmp_path / "keys.json")
    record = tmp_path / "run.jsonl"

    class FullDisk(PerformanceWriter):
        """A recorder whose 20th tick line finds the disk full (the stop line still fits)."""

        ticks = 0

        def write_tick(self, *args, **kwargs):
            self.ticks += 1
            if self.ticks == 20:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(record))
            super().write_tick(*args, **kwargs)

    with start_sim(profile) as sim, rig_bus(profile, sim) as bus, \
            open_source("figure8", input_config(profile)) as src:
        layers = [Layer("keys", keys, str(tmp_path / "keys.json"), src, "figure8")]
        loop = LiveLoop(profile, bus, layers, duration_s=10.0,
                        recorder=FullDisk(record, recording_header(profile, layers, 100.0)))
        with pytest.raises(OSError, match="No space left on device"):
            loop.run()
        assert _torque(sim, profile) == {0}
    perf = read_performance(record)
    assert len(perf.ticks) == 19 and perf.stop["stop"] == "fault"
    assert perf.stop["message"].startswith("OSError: [Errno 28] No space left on device")


def test_a_servo_silent_for_a_moment_does_not_end_the_run(tmp_path):
    profile = figure_profile(tmp_path)

    def blip(s):
        s.inject("absent", servo_id=3)
        time.sleep(0.03)
        s.clear_faults(3)

    with start_sim(profile) as sim:
        result, perf = _run(profile, sim, tmp_path, during=blip, duration_s=1.0)
        assert result.event == "exit", result.message
        assert perf.ticks[-1].t > 0.9

"""Safety end to end: each stop ends the run cleanly under the profile's policy, and the
recording made so far stays readable."""

import contextlib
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
from driver.recorders import Recorder
from driver.session import input_config, recording_header
from spatialkey.performance import (
    PerformanceWriter,
    RecordingWriteError,
    TruncatedRecordingWarning,
    read_performance,
)
from tests.e2e.conftest import (
    ROOT,
    SLACK_MS,
    STALL_MS,
    BusyHost,
    figure_profile,
    fresh_sim,
    keyset,
    rig_bus,
)


def _run(profile, sim, tmp_path, *, during=None, after_s=0.3, clock=time.monotonic,
         duration_s=10.0, source=None, slack_ms=SLACK_MS):
    """Perform (figure8 unless another `source` is given) with a recording; `during(sim)`
    runs `after_s` into the run; `slack_ms` as `rig_bus`'s."""
    keys_path = tmp_path / "keys.json"
    keys = keyset(profile)
    keys.save(keys_path)
    record = tmp_path / "run.jsonl"
    with rig_bus(profile, sim, slack_ms) as bus, \
            (source or open_source("figure8", input_config(profile), clock)) as src:
        layers = [Layer("keys", keys, str(keys_path), src, src.kind)]
        loop = LiveLoop(profile, bus, layers, rate_hz=100.0, duration_s=duration_s,
                        observers=[Recorder(PerformanceWriter(
                            record, recording_header(profile, layers, 100.0)))],
                        clock=clock)
        timer = threading.Timer(after_s, during, (sim,)) if during else None
        if timer:
            timer.start()
        try:
            result = loop.run()
        finally:
            if timer:
                timer.cancel()
                if timer.is_alive():  # an injection under way ends before the bus stops
                    timer.join(30)
    return result, read_performance(record)


def _torque(sim, profile) -> set[int]:
    return {sim.peek(s.id, "torque_enable") for s in profile.servos}


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_servo_hardware_error_stops_under_on_fault(shared_sim, tmp_path, on_fault):
    profile = figure_profile(tmp_path, on_fault=on_fault)
    with fresh_sim(shared_sim, profile) as sim:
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


def test_an_input_voltage_error_says_torque_is_still_on_and_the_stop_switches_it_off(
        shared_sim, tmp_path):
    # The default Shutdown mask (overload, overheating) does not cut torque for an input
    # voltage error: the message says what the read found, not "the servo cut its torque";
    # the stop then switches that servo off (read back), the rest hold.
    profile = figure_profile(tmp_path, on_fault="hold")
    with fresh_sim(shared_sim, profile) as sim:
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


def test_loop_stall_stops_under_on_fault(shared_sim, tmp_path):
    profile = figure_profile(tmp_path, on_fault="torque_off", stall_timeout_ms=STALL_MS)
    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path, source=BusyHost(profile))
        assert result.event == "stall" and result.action == "torque_off"
        assert f"over the profile's stall_timeout_ms {STALL_MS}" in result.message
        assert perf.stop["stop"] == "stall" and perf.ticks
        assert _torque(sim, profile) == {0}


def test_vanished_port_ends_the_run_and_keeps_the_recording(shared_sim, tmp_path):
    profile = figure_profile(tmp_path, on_fault="torque_off")
    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path, during=lambda s: s.inject("vanish_port"))
        assert result.event == "fault"
        assert "port" in result.message and sim.port in result.message
        assert result.action == "torque_off"  # tried; a vanished bus cannot be told
        assert perf.stop["stop"] == "fault" and len(perf.ticks) > 5


def test_estop_button_stops_under_on_fault(shared_sim, tmp_path):
    profile = figure_profile(tmp_path, on_fault="torque_off",
                             extra='\n[input.buttons]\nbutton3 = "estop"\n')
    script = tmp_path / "press.csv"
    script.write_text("t,x,y,z,buttons\n0,0,0,0,0\n0.3,0.5,0,0,0\n0.31,0.5,0,0,4\n1,0,0,0,0\n")
    with fresh_sim(shared_sim, profile) as sim:
        source = open_source(f"script:{script}", input_config(profile))
        result, perf = _run(profile, sim, tmp_path, source=source)
        assert result.event == "estop" and result.action == "torque_off"
        assert "e-stop pressed on script" in result.message
        # The first tick to see the press stops before writing: no tick with it went out.
        assert perf.stop["stop"] == "estop" and perf.stop["t"] >= 0.3
        assert perf.ticks and all(tk.buttons == (0,) for tk in perf.ticks)
        assert _torque(sim, profile) == {0}


def test_vanished_input_device_ends_the_run(shared_sim, tmp_path):
    from driver.bench.input import SPACEMOUSE_WIRELESS
    from driver.input.devices import DeviceInfo, FakeBackend, FakeDevice

    profile = figure_profile(tmp_path)
    device = FakeDevice(DeviceInfo(b"test", 0x256F, 0xC62E), SPACEMOUSE_WIRELESS, time.monotonic)
    source = open_source("joystick:256f:c62e", input_config(profile), time.monotonic,
                         backend=FakeBackend([device]))
    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path, source=source,
                            during=lambda _: setattr(device, "unplugged", True))
        assert result.event == "fault" and result.action == "hold"
        assert "stopped answering (unplugged)" in result.message
        assert perf.stop["stop"] == "fault" and perf.ticks
        assert _torque(sim, profile) == {1}


def test_duration_ends_under_on_exit(shared_sim, tmp_path):
    profile = figure_profile(tmp_path, on_exit="torque_off")
    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path, duration_s=0.5)
        assert result.event == "exit" and result.action == "torque_off"
        assert perf.stop["stop"] == "exit" and _torque(sim, profile) == {0}


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_ctrl_c_stops_the_command_cleanly(shared_sim, tmp_path, on_fault):
    profile = figure_profile(tmp_path, on_fault=on_fault)
    keys_path = tmp_path / "keys.json"
    keyset(profile).save(keys_path)
    record = tmp_path / "run.jsonl"
    with fresh_sim(shared_sim, profile) as sim:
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


def test_a_recording_that_fails_still_stops_the_figure_safely(shared_sim, tmp_path):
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
    with fresh_sim(shared_sim, profile) as sim, rig_bus(profile, sim) as bus, \
            open_source("figure8", input_config(profile)) as src:
        layers = [Layer("keys", keys, str(tmp_path / "keys.json"), src, "figure8")]
        writer = PerformanceWriter(fifo, recording_header(profile, layers, 100.0))
        loop = LiveLoop(profile, bus, layers, duration_s=10.0, observers=[Recorder(writer)])
        with pytest.raises(RecordingWriteError) as info:
            loop.run()
        thread.join()
        assert info.value.errno == errno.EPIPE
        assert str(info.value).startswith(f"{fifo}: cannot write the recording (Broken pipe): "
                                          "it holds ")
        assert str(info.value).endswith("; record to a file on a disk that works before the "
                                        "next run")
        assert len(got) == 20 and loop.ticks >= 19
        assert _torque(sim, profile) == {0}


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_a_servo_unplugged_mid_run_ends_the_run_naming_it(shared_sim, tmp_path, on_fault):
    profile = figure_profile(tmp_path, on_fault=on_fault)
    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path,
                            during=lambda s: s.inject("absent", servo_id=3))
        assert result.event == "fault" and result.action == on_fault
        assert "bus 'body' servo 3: servo(s) 3 (jaw) gave no valid reply" in result.message
        assert perf.stop["stop"] == "fault" and perf.stop["message"] == result.message
        # Read ticks (every 10th, the profile's feedback_every): the first ones had
        # feedback; the missed one before the stop had none, but its goals went out (the
        # stop came at the next read: over the stall timeout after the first missed one).
        reads = [tk.present for tk in perf.ticks[::10]]
        assert reads[0] is not None and reads[-1] is None
        torque = {s.id: sim.peek(s.id, "torque_enable") for s in profile.servos}
        if on_fault == "hold":
            assert result.torque_off_failed == () and set(torque.values()) == {1}
        else:
            # The unplugged servo cannot be told; every other one is, and the stop says so.
            assert result.torque_off_failed == ("jaw",)
            assert ("torque off went to bus 'body' servo 3 (jaw), but no reply to the "
                    "read-back (torque may still be on)" in result.message)
            assert torque.pop(3) == 1 and set(torque.values()) == {0}


def test_a_recording_that_fills_the_disk_still_stops_the_figure_and_says_why(shared_sim, tmp_path):
    profile = figure_profile(tmp_path, on_fault="torque_off")
    keys = keyset(profile)
    keys.save(tmp_path / "keys.json")
    record = tmp_path / "run.jsonl"

    class FillsTheDisk(PerformanceWriter):
        """A recorder whose file is on a disk that fills up at its 20th tick: from then on
        its descriptor is /dev/full's, where every write fails with ENOSPC (the kernel's)."""

        ticks = 0

        def write_tick(self, *args, **kwargs):
            self.ticks += 1
            if self.ticks == 20:
                full = os.open("/dev/full", os.O_WRONLY)
                os.dup2(full, self._file.fileno())
                os.close(full)
            super().write_tick(*args, **kwargs)

    with fresh_sim(shared_sim, profile) as sim, rig_bus(profile, sim) as bus, \
            open_source("figure8", input_config(profile)) as src:
        layers = [Layer("keys", keys, str(tmp_path / "keys.json"), src, "figure8")]
        loop = LiveLoop(profile, bus, layers, duration_s=10.0,
                        observers=[Recorder(FillsTheDisk(
                            record, recording_header(profile, layers, 100.0)))])
        with pytest.raises(OSError) as info:
            loop.run()
        assert _torque(sim, profile) == {0}
    perf = read_performance(record)
    assert len(perf.ticks) == 19 and perf.stop is None  # the stop line did not fit either
    error = info.value
    assert error.errno == errno.ENOSPC
    assert str(error) == (f"{record}: cannot write the recording (No space left on device): "
                          f"it holds 19 tick(s), up to t = {perf.ticks[-1].t:.2f} s, and reads "
                          "as it is; free space on its disk (or record to another one) before "
                          "the next run")
    assert error.__notes__[0].startswith("the run stopped at ")
    assert error.__notes__[0].endswith(" s: torque off")


def test_perform_on_a_full_disk_names_the_recording_and_what_it_holds(tmp_path):
    # A file-size limit makes the kernel fail the recording's writes part way through the
    # run (EFBIG, as ENOSPC would): one line says which file, what it holds, and what the
    # figure was left as.
    import resource

    record = tmp_path / "take.jsonl"
    limit = 20_000  # bytes: the header and some 60 ticks of the 9-servo figure

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    done = subprocess.run(
        [sys.executable, "-m", "driver.cli", "perform", str(ROOT / "hw_profiles" /
                                                           "dxl_figure.toml"),
         str(ROOT / "spatialkey" / "examples" / "figure_keys.json"), "--sim", "--input",
         "figure8", "--duration", "5", "--record", str(record), "--status", "off"],
        capture_output=True, text=True, timeout=120, preexec_fn=limited,
        env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert done.returncode == 1, done.stderr
    with pytest.warns(TruncatedRecordingWarning, match="the last line is cut off"):
        perf = read_performance(record)  # the line the limit cut; the ticks before it whole
    assert len(perf.ticks) > 0 and record.stat().st_size <= limit
    error = [line for line in done.stderr.splitlines() if " error: " in line]
    assert error == [f"spatialkey perform: error: {record}: cannot write the recording (File "
                     f"too large): it holds {len(perf.ticks)} tick(s), up to t = "
                     f"{perf.ticks[-1].t:.2f} s, and reads as it is; free space on its disk (or "
                     "record to another one) before the next run; the run stopped at "
                     + error[0].rsplit("the run stopped at ", 1)[1]], done.stderr
    # The shipped figure's on_fault is hold.
    assert error[0].endswith(" s: torque hold") and "Traceback" not in done.stderr


def test_a_servo_silent_for_a_moment_does_not_end_the_run(shared_sim, tmp_path):
    profile = figure_profile(tmp_path)

    def blip(s):
        s.inject("absent", servo_id=3)
        time.sleep(0.03)
        s.clear_faults(3)

    with fresh_sim(shared_sim, profile) as sim:
        result, perf = _run(profile, sim, tmp_path, during=blip, duration_s=1.0)
        assert result.event == "exit", result.message
        assert perf.ticks[-1].t > 0.9


def test_a_storm_of_signals_after_ctrl_c_still_exits_130_without_a_traceback(shared_sim, tmp_path):
    # Ctrl-C, then SIGINT and SIGTERM every millisecond until the process is gone: the
    # ones after the stop region ended (the policy applied, the summary printed, the
    # interpreter exiting) used to find the default handlers again and kill it (-2).
    profile = figure_profile(tmp_path, on_fault="torque_off")
    keys_path = tmp_path / "keys.json"
    keyset(profile).save(keys_path)
    record = tmp_path / "run.jsonl"
    with fresh_sim(shared_sim, profile) as sim:
        profile_path = figure_profile(tmp_path, on_fault="torque_off", port=sim.port).path
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        child = subprocess.Popen(
            [sys.executable, "-m", "driver.cli", "perform", str(profile_path), str(keys_path),
             "--input", "figure8", "--record", str(record), "--status", "off"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        try:
            deadline = time.monotonic() + 60
            while not record.exists() or len(record.read_text().splitlines()) < 30:
                assert child.poll() is None, child.communicate()
                assert time.monotonic() < deadline, "the performance never got going"
                time.sleep(0.05)
            child.send_signal(signal.SIGINT)
            storm_until = time.monotonic() + 30
            while child.poll() is None and time.monotonic() < storm_until:
                with contextlib.suppress(ProcessLookupError):
                    child.send_signal(signal.SIGINT)
                    child.send_signal(signal.SIGTERM)
                time.sleep(0.001)
            _, err = child.communicate(timeout=30)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        assert child.returncode == 130, (child.returncode, err)
        assert "Traceback" not in err and "Exception ignored" not in err, err
        assert read_performance(record).stop["stop"] == "interrupt"
        assert _torque(sim, profile) == {0}

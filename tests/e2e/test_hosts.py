"""Figures on several hosts, as processes on this one machine over loopback Zenoh: a
performer's host drives a figure on the simulator, a third process e-stops it, and a
performer's host killed leaves the figure under its policy. Every process has explicit
tcp/127.0.0.1 endpoints and multicast scouting off (tests.driver.zenoh.loopback)."""

from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np
import pytest

from spatialkey.performance import read_performance
from tests.driver.zenoh.loopback import config_file, free_port
from tests.e2e.conftest import FIGURE, ROOT
from tests.e2e.test_osc import ticks_so_far, until

pytestmark = pytest.mark.slow

KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"
TARGET = [0.6, 0.3, -0.2]


def spawn(*args):
    return subprocess.Popen([sys.executable, "-m", "driver.cli", *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def hold(tmp_path, cursor, seconds: float = 600.0) -> str:
    """A script that goes to `cursor` in 0.5 s and stays there."""
    path = tmp_path / "hold.csv"
    path.write_text("t,x,y,z\n0,0,0,0\n0.5,{},{},{}\n{},{},{},{}\n".format(
        *cursor, seconds, *cursor))
    return str(path)


def stage_manager(config: str, key: str = "spatialkey/estop") -> subprocess.CompletedProcess:
    """A third process, plain Zenoh (none of spatialkey's code), that puts one e-stop once
    a subscriber to it is known (its links up)."""
    code = ("import sys, time, zenoh\n"
            "s = zenoh.open(zenoh.Config.from_file(sys.argv[1]))\n"
            "p = s.declare_publisher(sys.argv[2])\n"
            "end = time.monotonic() + 30\n"
            "while not p.matching_status.matching and time.monotonic() < end:\n"
            "    time.sleep(0.02)\n"
            "p.put('{\"from\": \"stage manager\"}')\n"
            "time.sleep(0.5)\n"
            "s.close()\n")
    return subprocess.run([sys.executable, "-c", code, config, key], capture_output=True,
                          text=True, timeout=60)


def finish(*processes):
    for p in processes:
        if p.poll() is None:
            p.kill()
        p.communicate()


def at_target(record):
    ticks = ticks_so_far(record)
    return ticks and np.allclose(ticks[-1]["cursor"], TARGET, atol=1e-6) and ticks


def moved_since_start(record) -> set[str]:
    """The servos whose goals differ from the recording's first tick's now."""
    ticks = ticks_so_far(record)
    return {k for k, v in ticks[-1]["goals"].items() if v != ticks[0]["goals"][k]}


def test_a_remote_input_drives_the_figure_and_a_third_process_estops_it(tmp_path):
    hub = free_port()
    record = tmp_path / "take.jsonl"
    figure = spawn("perform", FIGURE, KEYS, "--sim", "--input", "zenoh", "--record", record,
                   "--status", "off", "--zenoh", config_file(tmp_path, "figure", hub))
    performer = spawn("input", "publish", f"script:{hold(tmp_path, TARGET)}", "--figure",
                      "dxl_figure", "--zenoh", config_file(tmp_path, "performer", None, (hub,)))
    try:
        # The figure follows the remote cursor (a performer up first finds it there at
        # once: its goals then follow within the speed limit).
        until(lambda: at_target(record) and len(moved_since_start(record)) > 3,
                      lambda: None, process=figure)
        assert len(moved_since_start(record)) > 3
        stopped = stage_manager(config_file(tmp_path, "manager", None, (hub,)))
        assert stopped.returncode == 0, stopped.stderr
        _, err = figure.communicate(timeout=60)
    finally:
        finish(figure, performer)
    assert figure.returncode == 1, err
    assert "Traceback" not in err
    perf = read_performance(record)
    assert perf.stop["stop"] == "estop"
    assert "e-stop pressed on Zenoh spatialkey/estop" in perf.stop["message"]
    assert perf.header.layers[0].input == "zenoh"


def test_killing_the_input_host_leaves_the_figure_under_its_policy(tmp_path):
    hub = free_port()
    record = tmp_path / "take.jsonl"
    figure = spawn("perform", FIGURE, KEYS, "--sim", "--input", "zenoh", "--record", record,
                   "--status", "off", "--zenoh", config_file(tmp_path, "figure", hub))
    performer = spawn("input", "publish", f"script:{hold(tmp_path, TARGET)}", "--figure",
                      "dxl_figure", "--zenoh", config_file(tmp_path, "performer", None, (hub,)))
    try:
        until(lambda: at_target(record), lambda: None, process=figure)
        performer.send_signal(signal.SIGKILL)  # the host gone, no goodbye
        performer.wait(timeout=30)
        # 1.6 s on (100 Hz): past its stale_after_s (0.5 s), then the 100 ticks held below.
        kept = len(ticks_so_far(record))
        until(lambda: len(ticks_so_far(record)) > kept + 160, lambda: None, process=figure)
        figure.send_signal(signal.SIGTERM)  # the show's end: the policy for a stop
        _, err = figure.communicate(timeout=60)
    finally:
        finish(figure, performer)
    assert "Traceback" not in err
    assert "the input host" in err and "went away" in err
    perf = read_performance(record)
    assert perf.stop["stop"] == "interrupt" and figure.returncode == 143, err
    after = perf.cursor_path()[-100:]
    np.testing.assert_allclose(after, np.tile(TARGET, (100, 1)), atol=1e-6)  # held


"""One process at a time on a bus, end to end: every command that opens a port is refused,
before it writes a byte, while another process holds it, and says which process; a second
`perform` or a `teach` beside a running `perform` is refused and leaves it alone; the port
is free again after each ending.

The commands run as a user runs them, in subprocesses, against the module's simulator
(`shared_sim`), fresh for each test, so its wire counters show what reached the servos."""

from __future__ import annotations

import os
import signal
import subprocess

import pytest

from driver.bus import portlock
from tests.e2e.conftest import figure_profile, fresh_sim, keyset
from tests.e2e.test_endings import Command, _lines, _recording, _torque

REFUSED = "is in use by process {pid} ("


@pytest.fixture
def figure(tmp_path):
    keys_path = tmp_path / "keys.json"
    keyset(figure_profile(tmp_path)).save(keys_path)
    return keys_path


def _commands(path, keys, port, tmp_path, take):
    return {
        "perform": ["perform", path, keys, "--input", "figure8", "--duration", "5"],
        "teach": ["teach", path, tmp_path / "taught.json", "--input", "figure8"],
        "play": ["play", path, keys, take],
        "configure": ["configure", path, "--yes"],
        "reboot": ["reboot", path],
        "calibrate": ["calibrate", path, "--yes"],
        "scan": ["scan", port],
        "setup": ["setup", port, "--id", "3"],
    }


@pytest.mark.parametrize("command", ["perform", "teach", "play", "configure", "reboot",
                                     "calibrate", "scan", "setup"])
def test_every_command_is_refused_before_a_byte_while_another_process_holds_the_port(
        shared_sim, tmp_path, figure, command):
    profile = figure_profile(tmp_path)
    take = None
    if command == "play":
        with fresh_sim(shared_sim, profile) as sim:
            take = _recording(tmp_path, profile, figure, 0.2, sim=sim)
    with fresh_sim(shared_sim, profile) as sim:  # (every counter zero again)
        path = figure_profile(tmp_path, port=sim.port).path
        args = _commands(path, figure, sim.port, tmp_path, take)[command]
        with portlock.hold(sim.port):
            cmd = Command(*args)
            code = cmd.finish()
        assert sim.stats()["bytes_in"] == 0  # not one byte on the wire
    assert code == 1, cmd.stdout + cmd.stderr
    assert REFUSED.format(pid=os.getpid()) in cmd.stderr, cmd.stderr
    assert f"port {sim.port} " in cmd.stderr and "Nothing was sent" in cmd.stderr
    assert "Traceback" not in cmd.stderr


def test_a_second_perform_or_a_teach_beside_a_perform_is_refused_and_leaves_it_alone(
        shared_sim, tmp_path, figure):
    record = tmp_path / "run.jsonl"
    profile = figure_profile(tmp_path)
    with fresh_sim(shared_sim, profile) as sim:
        path = figure_profile(tmp_path, port=sim.port).path
        first = Command("perform", path, figure, "--input", "figure8", "--record", record,
                        "--status", "plain")
        try:
            first.wait_for(lambda: _lines(record) > 30, "ticks in the recording")
            second = Command("perform", path, figure, "--input", "figure8", "--status", "plain")
            teach = Command("teach", path, tmp_path / "taught.json", "--input", "figure8",
                            stdin=subprocess.PIPE)
            assert second.finish() == 1 and teach.finish() == 1
            teach.proc.stdin.close()
            # teach would have made every joint limp under the running perform.
            assert set(_torque(sim, profile).values()) == {1}
            ticks = _lines(record)
            first.wait_for(lambda: _lines(record) > ticks + 30, "the first going on")
            first.proc.send_signal(signal.SIGTERM)
            assert first.finish() == 128 + signal.SIGTERM, first.stderr
        finally:
            first.kill()
        for refused in (second, teach):
            assert REFUSED.format(pid=first.proc.pid) in refused.stderr, refused.stderr
            assert "driver.cli perform" in refused.stderr  # the holder's command line
            assert "Traceback" not in refused.stderr
        assert "cursor (" not in teach.stdout
        # Ended by a signal, it let go of the port; a run that ends by itself does too.
        again = Command("perform", path, figure, "--input", "figure8", "--duration", "0.3",
                        "--status", "off")
        assert again.finish() == 0, again.stderr
        portlock.acquire(sim.port).release()

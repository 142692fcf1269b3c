"""The live screens as a performer sees them, on a terminal (a pty) or in a log: the keys
each shows, q, the keys that belong to teach, takes, the closing line, play's progress,
and the startup's phases. The commands run as a user runs them, against the module's
simulator (fresh per test): on a pty as children, and where only what a log (no terminal)
shows is tested, in this process (`run_cli`, its standard input empty as a child's
/dev/null)."""

from __future__ import annotations

import os
import re

from spatialkey.performance import read_performance
from tests.cli_run import run_cli
from tests.e2e.conftest import figure_profile, fresh_sim
from tests.e2e.test_endings import Command, _drain, _torque, _under_terminal, figure  # noqa: F401

ANSI = re.compile(rb"\x1b\[[0-9;?]*[A-Za-z]")


class Screen:
    """What a command under a pty has shown so far, escapes stripped."""

    def __init__(self, cmd: Command, master: int):
        import fcntl
        import struct
        import termios

        self.cmd, self.master, self.raw = cmd, master, b""
        # A wide window, so a long temporary path is not cut off at the panel's edge.
        fcntl.ioctl(master, termios.TIOCSWINSZ, struct.pack("HHHH", 50, 300, 0, 0))

    def text(self) -> str:
        self.raw += _drain(self.master)
        return ANSI.sub(b"", self.raw).decode(errors="replace")

    def wait(self, what: str, timeout_s: float = 120.0) -> None:
        start = len(self.text())
        self.cmd.wait_for(lambda: what in self.text()[start:] or what in self.text(), what,
                          timeout_s)

    def press(self, keys: bytes, expect: str) -> None:
        mark = len(self.text())
        os.write(self.master, keys)
        self.cmd.wait_for(lambda: expect in self.text()[mark:], expect, 30.0)


def test_perform_on_a_terminal_shows_its_keys_says_what_idle_keys_are_and_quits_on_q(
        tmp_path, figure, shared_sim):  # noqa: F811
    profile = figure_profile(tmp_path, on_fault="hold")
    with fresh_sim(shared_sim, profile) as sim:
        path = figure_profile(tmp_path, on_fault="hold", port=sim.port).path
        cmd, master = _under_terminal("perform", path, figure, "--input", "keyboard")
        screen = Screen(cmd, master)
        try:
            screen.wait("runs until you stop it: q or Ctrl-C")
            text = screen.text()
            assert "keys: arrows x/y, PgUp/PgDn z (Shift: fine, Ctrl/Alt: coarse)" in text
            assert "e-stop: the e key" in text
            assert "nearest keys: share of the pose (distance)" in text
            assert "err = the goal when present was read − present" in text
            screen.press(b" ", "space/Enter capture keys in spatialkey teach, not here")
            screen.press(b"\x1b[3~", "Delete deletes keys in spatialkey teach, not here")
            screen.press(b"r", "r records takes only with --takes OUT: nothing recorded")
            screen.press(b"q", "interrupt: q pressed; torque hold.")
            code = cmd.finish()
        finally:
            cmd.kill()
        assert code == 0, cmd.stderr  # q is the performer's own way out
        assert set(_torque(sim, profile).values()) == {1}  # on_fault hold, as for Ctrl-C
    text = screen.text()
    assert text.count("q pressed") == 1  # one closing line, not the panel's note as well
    assert re.search(r"\d+ ticks in \d+\.\d s at \d+ Hz \(tick p50 \d+\.\d\d ms", text), text
    for phase in ("loading the profile and keys", "preparing the tick math",
                  f"connecting to bus 'body' ({sim.port}, 1000000 baud, 9 servos)"):
        assert f"spatialkey perform: {phase} ..." in text


def test_a_take_says_it_was_saved_with_its_length(tmp_path, figure,  # noqa: F811
                                                  shared_sim):
    profile = figure_profile(tmp_path, on_fault="hold")
    stem = tmp_path / "mytake"
    with fresh_sim(shared_sim, profile) as sim:
        path = figure_profile(tmp_path, on_fault="hold", port=sim.port).path
        cmd, master = _under_terminal("perform", path, figure, "--input", "keyboard",
                                      "--takes", stem)
        screen = Screen(cmd, master)
        try:
            screen.wait("r start/stop a take")
            screen.press(b"r", f"take 1 recording to {stem}-1.jsonl")
            screen.press(b"\x1b[C\x1b[C", "(+0.200,")
            screen.press(b"r", f"take 1 saved to {stem}-1.jsonl (")
            screen.press(b"q", "q pressed")
            assert cmd.finish() == 0, cmd.stderr
        finally:
            cmd.kill()
    take = read_performance(f"{stem}-1.jsonl")
    saved = re.search(r"take 1 saved to \S+ \((\d+\.\d) s, (\d+) ticks\)", screen.text())
    assert saved, screen.text()
    assert int(saved.group(2)) == len(take.ticks)
    assert abs(float(saved.group(1)) - take.stop["t"]) <= 0.05 + 0.01


def test_q_quits_a_performance_whose_input_is_not_the_keyboard(tmp_path, figure,  # noqa: F811
                                                               shared_sim):
    profile = figure_profile(tmp_path, on_fault="torque_off")
    with fresh_sim(shared_sim, profile) as sim:
        path = figure_profile(tmp_path, on_fault="torque_off", port=sim.port).path
        cmd, master = _under_terminal("perform", path, figure, "--input", "figure8")
        screen = Screen(cmd, master)
        try:
            screen.wait("runs until you stop it: q or Ctrl-C")
            screen.press(b"q", "interrupt: q pressed; torque off, read back off on every servo.")
            code = cmd.finish()
        finally:
            cmd.kill()
        assert code == 0, cmd.stderr
        assert set(_torque(sim, profile).values()) == {0}  # on_fault torque_off, as Ctrl-C


def test_a_log_gets_the_keys_once_and_a_duration_says_when_it_stops(tmp_path, figure,  # noqa: F811
                                                                    shared_sim):
    profile = figure_profile(tmp_path)
    with fresh_sim(shared_sim, profile) as sim:
        path = figure_profile(tmp_path, port=sim.port).path
        with open(os.devnull) as nothing:
            cmd = run_cli("perform", path, figure, "--input", "figure8", "--duration", "1.5",
                          "--status", "plain", stdin=nothing)
        assert cmd.returncode == 0, cmd.stderr
    lines = cmd.stdout.splitlines()
    legend = [line for line in lines if "stops after 1.5 s" in line]
    assert legend == ["stops after 1.5 s (Ctrl-C sooner)"]  # no tty: no q; a script's no e-stop
    assert lines[-1].startswith("exit: ran its 1.5 s; torque off, read back off on every servo.")
    assert len([line for line in lines if line.startswith("exit:")]) == 1


def test_play_shows_its_progress_and_total(tmp_path, figure,  # noqa: F811
                                           shared_sim):
    profile = figure_profile(tmp_path)
    take = tmp_path / "take.jsonl"
    with fresh_sim(shared_sim, profile) as sim:
        path = figure_profile(tmp_path, port=sim.port).path
        # The take is recorded in this process (what is tested is play's screen).
        rec = run_cli("perform", path, figure, "--input", "figure8", "--duration", "1.2",
                      "--record", take, "--status", "off")
        assert rec.returncode == 0, rec.stderr
        total = read_performance(take).times_s[-1]
        with open(os.devnull) as nothing:
            cmd = run_cli("play", path, figure, take, "--status", "plain", stdin=nothing)
        assert cmd.returncode == 0, cmd.stderr
    progress = re.findall(r"played (\d+\.\d) of (\d+\.\d) s \((\d+)%\)", cmd.stdout)
    assert len(progress) >= 2, cmd.stdout
    assert {t for _, t, _ in progress} == {f"{total:.1f}"}
    assert [float(p) for p, _, _ in progress] == sorted(float(p) for p, _, _ in progress)
    assert "stops at the end of its input" in cmd.stdout
    assert "spatialkey play: connecting to bus 'body'" in cmd.stdout


def test_q_stops_devices_watch(tmp_path):
    cmd, master = _under_terminal("devices", "--watch", "figure8", "--rate-hz", "20")
    screen = Screen(cmd, master)
    try:
        screen.wait("(no e-stop on this input); q or Ctrl-C stops")  # no buttons to press
        screen.press(b"", "cursor ")
        os.write(master, b"q")
        assert cmd.finish() == 0, cmd.stderr
    finally:
        cmd.kill()


def test_q_stops_the_demo_with_its_legend(tmp_path):
    cmd, master = _under_terminal("demo", "--out", tmp_path / "out", "--duration", "30")
    screen = Screen(cmd, master)
    try:
        screen.wait("stops after 30 s (q or Ctrl-C sooner)")
        screen.press(b"q", "interrupt: q pressed; torque")
        assert cmd.finish() == 0, cmd.stderr  # stopped by the performer: no playback, no plots
    finally:
        cmd.kill()
    assert not (tmp_path / "out" / "tracking_error.png").exists()

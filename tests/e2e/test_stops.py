"""Every command stops the way the README's Safety section says: q, Ctrl-C, SIGTERM and
SIGHUP end `bench` and `view` too, with 0 (q) or 128 + the signal, one line and no
traceback, and nothing they started left running; a Ctrl-C in the first moments of any
command, while it imports, ends the same way.

Each command runs in its own process, as a user runs it; every wait is for something the
process says or does (a loaded 2-core machine may take a minute to import and compile)."""

from __future__ import annotations

import os
import pty
import signal
import time
from pathlib import Path

import pytest

from driver.bench._children import descendants, running
from tests.driver.test_realtime import _can_realtime
from tests.e2e.conftest import ROOT
from tests.e2e.test_endings import EXIT_S, GONE_S, NAMES, READY_S, SIGNALS, Command

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")

FIGURE = [ROOT / "hw_profiles" / "dxl_figure.toml",
          ROOT / "spatialkey" / "examples" / "figure_keys.json"]
VIEW = ["view", *FIGURE, "--sim", "--input", "figure8", "--view", "0"]
BENCH = ["bench", "--only", "loop", "--quick"]  # the live loop, on simulators it starts


def _in_real_time(pid: int) -> bool:
    """`pid`'s main thread is under a real-time policy: the live loop is running (it asks
    for SCHED_FIFO while it runs, and gives it back after)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[38] != "0"
    except (OSError, IndexError):
        return False


def _bench_in_its_loop(cmd: Command) -> bool:
    if _can_realtime():
        return _in_real_time(cmd.proc.pid)
    # No real-time here: its first bus is open (connect warns of the simulator's wide
    # limits), and its first run follows at once.
    return "hold their own" in cmd.stderr


def _gone(pids: set[int]) -> set[int]:
    """Those of `pids` still running once `GONE_S` has passed for them to go."""
    deadline = time.monotonic() + GONE_S
    while any(map(running, pids)) and time.monotonic() < deadline:
        time.sleep(0.02)
    return set(filter(running, pids))


def _cleanup(cmd: Command, pids: set[int]) -> None:
    if cmd.proc.poll() is None:
        cmd.proc.kill()
        cmd.proc.wait()
    for pid in filter(running, pids | descendants(cmd.proc.pid)):
        os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_bench_stops_at_once_in_its_live_loop_and_ends_every_child(signum):
    cmd = Command(*BENCH)
    children: set[int] = set()
    try:
        cmd.wait_for(lambda: _bench_in_its_loop(cmd), "the bench's live loop running")
        children = descendants(cmd.proc.pid)
        assert children  # the simulator it measures against
        cmd.proc.send_signal(signum)
        code = cmd.finish(EXIT_S)
        left = _gone(children | descendants(cmd.proc.pid))
    finally:
        _cleanup(cmd, children)
    assert code == 128 + signum, cmd.stdout + cmd.stderr
    assert not left, f"bench left {sorted(left)} running"
    assert "Traceback" not in cmd.stderr
    # It stopped in the section (the loop absorbing the signal let it run on to its end).
    assert "section(s): " not in cmd.stdout.splitlines()[-1], cmd.stdout
    (line,) = [s for s in cmd.err if "stopped" in s]
    assert line.strip() == (f"spatialkey bench: stopped ({NAMES[signum]}) after 0 section(s): "
                            "none finished")


def _on_a_terminal(args) -> tuple[Command, int]:
    """`args` with a pseudo-terminal as its standard input (q reads it); its master end."""
    master, slave = pty.openpty()
    try:
        return Command(*args, stdin=slave), master
    finally:
        os.close(slave)


def test_q_on_its_terminal_stops_bench_with_exit_0_and_ends_every_child():
    cmd, master = _on_a_terminal(BENCH)
    children: set[int] = set()
    try:
        cmd.wait_for(lambda: _bench_in_its_loop(cmd), "the bench's live loop running")
        children = descendants(cmd.proc.pid)
        os.write(master, b"q")
        code = cmd.finish(EXIT_S)
        left = _gone(children | descendants(cmd.proc.pid))
    finally:
        _cleanup(cmd, children)
        os.close(master)
    assert code == 0, cmd.stdout + cmd.stderr
    assert not left, f"bench left {sorted(left)} running"
    assert "spatialkey bench: stopped (q) after 0 section(s): none finished" in cmd.stderr
    assert "Traceback" not in cmd.stderr


@pytest.mark.parametrize("how", [*SIGNALS, "q"],
                         ids=lambda s: s if s == "q" else signal.Signals(s).name)
def test_view_stops_on_q_and_each_signal_with_its_exit_status(how):
    cmd, master = _on_a_terminal(VIEW) if how == "q" else (Command(*VIEW), None)
    children: set[int] = set()
    try:
        # Said as its loop starts: from here the stop is the live loop's.
        cmd.wait_for(lambda: "loop at" in cmd.stdout, "view's loop line")
        children = descendants(cmd.proc.pid)
        assert children  # the simulator and the stage
        if master is not None:
            os.write(master, b"q")
        else:
            cmd.proc.send_signal(how)
        code = cmd.finish(EXIT_S)
        left = _gone(children | descendants(cmd.proc.pid))
    finally:
        _cleanup(cmd, children)
        if master is not None:
            os.close(master)
    assert code == (0 if how == "q" else 128 + how), cmd.stdout + cmd.stderr
    assert not left, f"view left {sorted(left)} running"
    assert "Traceback" not in cmd.stderr
    said = "q pressed" if how == "q" else f"interrupted ({NAMES[how]})"
    assert f"interrupt: {said}; torque hold." in cmd.stderr, cmd.stderr


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM],
                         ids=lambda s: signal.Signals(s).name)
def test_a_stop_signal_while_plays_stage_stays_up_is_its_exit_status(tmp_path, signum):
    import subprocess

    from tests.e2e.conftest import figure_profile, keyset
    from tests.e2e.test_record_play import _perform

    profile = figure_profile(tmp_path, stall_timeout_ms=5000)
    take = tmp_path / "take.jsonl"
    # A short take (played in real time before the stage stays up): 20 ticks.
    _perform(profile, tmp_path, [("keys", keyset(profile), "figure8")], take, duration_s=0.2)
    # Standard input an open pipe: after the take, the stage stays up until told to quit.
    cmd = Command("play", profile.path, tmp_path / "keys.json", take, "--sim", "--status",
                  "off", "--view", "0", stdin=subprocess.PIPE)
    children: set[int] = set()
    try:
        cmd.wait_for(lambda: "the stage stays up" in cmd.stdout, "the stays-up line")
        children = descendants(cmd.proc.pid)
        cmd.proc.send_signal(signum)
        code = cmd.finish(EXIT_S)
        left = _gone(children | descendants(cmd.proc.pid))
    finally:
        _cleanup(cmd, children)
        cmd.proc.stdin.close()
    assert code == 128 + signum, cmd.stdout + cmd.stderr
    assert not left and "Traceback" not in cmd.stderr


def _importing(pid: int) -> bool:
    """`pid` has the simulator's CRC extension (anycrc) loaded: past the interpreter's own
    start (before any code of ours runs, which no program can guard), in the command's
    imports (`sim serve` reads a profile without numpy now) or just after them."""
    try:
        return "anycrc" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.parametrize("after_s", [0.0, 0.1, 0.2])
@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_a_stop_while_a_command_starts_is_one_line_and_its_exit_status(signum, after_s):
    # `sim serve` runs until stopped, and starts bus servers of its own once it has
    # imported: the signal lands in its imports or just after.
    cmd = Command("sim", "serve", FIGURE[0])
    try:
        deadline = time.monotonic() + READY_S
        while not _importing(cmd.proc.pid):
            assert cmd.proc.poll() is None, cmd.stderr
            assert time.monotonic() < deadline, "sim serve never reached its imports"
            time.sleep(0.002)
        time.sleep(after_s)
        children = descendants(cmd.proc.pid)
        cmd.proc.send_signal(signum)
        code = cmd.finish(READY_S)
        left = _gone(children | descendants(cmd.proc.pid))
    finally:
        _cleanup(cmd, set())
    assert "Traceback" not in cmd.stderr and "KeyboardInterrupt" not in cmd.stderr, cmd.stderr
    assert code == 128 + signum, cmd.stderr
    assert cmd.stderr.strip().splitlines()[-1] == f"spatialkey: interrupted ({NAMES[signum]})"
    assert not left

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
from tests.e2e.test_endings import EXIT_S, GONE_S, NAMES, SIGNALS, Command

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

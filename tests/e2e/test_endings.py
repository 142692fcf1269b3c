"""Every ending, end to end: Ctrl-C, SIGTERM, SIGHUP and a closed terminal stop `perform`,
`teach`, `play` and `sim serve` the way Ctrl-C does (the torque policy, the recording's
stop line, the summary, exit status 128 + the signal); a simulator started by `--sim`
never outlives its parent, not even one killed by SIGKILL; and a start that fails part
way leaves every servo as the policy says.

The commands run as a user runs them, in subprocesses, against a simulator the test
starts itself (so it can read each servo's Torque Enable after the process is gone).
Every wait is for something the process says or writes, with margins for a loaded
2-core machine (a cold first run compiles for up to a minute)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from driver.bench._children import descendants, running
from driver.input import open_source
from driver.live import Layer, LiveLoop, torque_text
from driver.recorders import Recorder
from driver.session import input_config, recording_header
from spatialkey.performance import PerformanceWriter, read_performance
from tests.e2e.conftest import (
    ROOT,
    SLACK_MS,
    SimClock,
    figure_profile,
    keyset,
    rig_bus,
    start_sim,
)

READY_S = 120.0  # a cold interpreter and a first JIT compile on a loaded machine
EXIT_S = 30.0
GONE_S = 10.0
SIGNALS = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP]
NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM",
         signal.SIGHUP: "SIGHUP: the terminal closed"}


class Command:
    """A spatialkey subprocess whose stdout and stderr are collected as they come."""

    def __init__(self, *args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                 stderr=subprocess.PIPE, **popen):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        # A terminal's size is its own: COLUMNS and LINES inherited (pytest-xdist's workers
        # are given 80 x 24) would override the pty's for rich.
        env.pop("COLUMNS", None)
        env.pop("LINES", None)
        self.proc = subprocess.Popen([sys.executable, "-m", "driver.cli", *map(str, args)],
                                     stdin=stdin, stdout=stdout, stderr=stderr, env=env,
                                     **popen)
        self.out: list[str] = []
        self.err: list[str] = []
        self._readers = [threading.Thread(target=self._drain, args=(stream, lines), daemon=True)
                         for stream, lines in ((self.proc.stdout, self.out),
                                               (self.proc.stderr, self.err)) if stream]
        for reader in self._readers:
            reader.start()

    @staticmethod
    def _drain(stream, lines: list[str]) -> None:
        for raw in iter(stream.readline, b""):
            lines.append(raw.decode(errors="replace"))

    @property
    def stdout(self) -> str:
        return "".join(self.out)

    @property
    def stderr(self) -> str:
        return "".join(self.err)

    def wait_for(self, ready, what: str, timeout_s: float = READY_S) -> None:
        deadline = time.monotonic() + timeout_s
        while not ready():
            assert self.proc.poll() is None, (f"exited ({self.proc.returncode}) before {what}: "
                                              f"{self.stdout[-2000:]} {self.stderr[-2000:]}")
            assert time.monotonic() < deadline, f"no {what} within {timeout_s:g} s"
            time.sleep(0.02)

    def finish(self, timeout_s: float = EXIT_S) -> int:
        code = self.proc.wait(timeout_s)
        for reader in self._readers:
            reader.join(timeout_s)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _torque(sim, profile) -> dict[int, int]:
    return {s.id: sim.peek(s.id, "torque_enable") for s in profile.servos}


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines()) if path.exists() else 0


def _stop_and_time(cmd: Command, signum: int, sim, last_id: int, torque_off: bool):
    """Send `signum`; (seconds to the last servo's torque off or None, seconds to exit).
    The policy goes out servo by servo in id order, so the last id going off means all did."""
    sent = time.monotonic()
    cmd.proc.send_signal(signum)
    off_s = None
    while cmd.proc.poll() is None and time.monotonic() - sent < EXIT_S:
        if torque_off and off_s is None and sim.peek(last_id, "torque_enable") == 0:
            off_s = time.monotonic() - sent
        time.sleep(0.002)
    cmd.finish()
    exit_s = time.monotonic() - sent
    return off_s, exit_s


def _expected(on_fault: str) -> set[int]:
    return {1} if on_fault == "hold" else {0}


@pytest.fixture
def figure(tmp_path):
    """A keys file for the shipped figure (the same keys whatever its safety policy)."""
    keys_path = tmp_path / "keys.json"
    keyset(figure_profile(tmp_path)).save(keys_path)
    return keys_path


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_each_signal_ends_perform_by_the_policy(tmp_path, figure, signum, on_fault):
    record = tmp_path / "run.jsonl"
    profile = figure_profile(tmp_path, on_fault=on_fault)
    last_id = max(s.id for s in profile.servos)
    with start_sim(profile) as sim:
        path = figure_profile(tmp_path, on_fault=on_fault, port=sim.port).path
        cmd = Command("perform", path, figure, "--input", "figure8", "--record", record,
                      "--status", "plain")
        try:
            cmd.wait_for(lambda: _lines(record) > 30, "ticks in the recording")
            assert set(_torque(sim, profile).values()) == {1}
            off_s, exit_s = _stop_and_time(cmd, signum, sim, last_id, on_fault == "torque_off")
        finally:
            cmd.kill()
        assert cmd.proc.returncode == 128 + signum, cmd.stderr
        assert set(_torque(sim, profile).values()) == _expected(on_fault)
    stop = f"interrupted ({NAMES[signum]})"
    assert f"interrupt: {stop}; {torque_text(on_fault, read_back=True)}." in cmd.stdout, \
        cmd.stdout[-2000:]
    perf = read_performance(record)
    assert perf.stop["stop"] == "interrupt" and perf.stop["message"] == stop
    assert len(perf.ticks) >= 30 and not perf.truncated
    assert "Traceback" not in cmd.stderr
    print(f"\nperform {signal.Signals(signum).name} on_fault={on_fault}: exit after "
          f"{exit_s * 1e3:.0f} ms" + (f", last servo torque off after {off_s * 1e3:.0f} ms"
                                      if off_s is not None else ""))


@pytest.mark.parametrize(("signum", "on_fault"), [(signal.SIGINT, "torque_off"),
                                                  (signal.SIGTERM, "hold"),
                                                  (signal.SIGHUP, "torque_off")],
                         ids=["SIGINT", "SIGTERM", "SIGHUP"])
def test_each_signal_ends_teach_by_the_policy(tmp_path, signum, on_fault):
    profile = figure_profile(tmp_path, on_fault=on_fault)
    keys = tmp_path / "taught.json"
    with start_sim(profile) as sim:
        path = figure_profile(tmp_path, on_fault=on_fault, port=sim.port).path
        # stdin a pipe held open: teach reads line commands from it (its end would be "q").
        cmd = Command("teach", path, keys, "--input", "figure8", stdin=subprocess.PIPE)
        try:
            cmd.wait_for(lambda: "cursor (" in cmd.stdout, "teach's first cursor line")
            assert set(_torque(sim, profile).values()) == {0}  # every joint taught: limp
            cmd.proc.send_signal(signum)
            code = cmd.finish()
        finally:
            cmd.kill()
            cmd.proc.stdin.close()
        assert code == 128 + signum, cmd.stderr
        assert set(_torque(sim, profile).values()) == _expected(on_fault)
    assert f"teach: interrupt ({NAMES[signum]}); {torque_text(on_fault)}" in cmd.stdout
    assert "no keys yet" in cmd.stdout  # the listing, after the ending
    assert "Traceback" not in cmd.stderr


def test_teach_quit_with_a_servo_gone_silent_holds_the_others_and_names_it(tmp_path):
    # on_exit "hold", the jaw's cable pulled while it is being taught: q still holds every
    # servo that answers, prints the summary and the keys, and names the jaw.
    profile = figure_profile(tmp_path, on_exit="hold")
    with start_sim(profile) as sim:
        path = figure_profile(tmp_path, on_exit="hold", port=sim.port).path
        cmd = Command("teach", path, tmp_path / "taught.json", "--joints", "neck,jaw",
                      "--input", "figure8", stdin=subprocess.PIPE)
        try:
            cmd.wait_for(lambda: "cursor (" in cmd.stdout, "teach's first cursor line")
            sim.inject("absent", servo_id=3)
            cmd.proc.stdin.write(b"q\n")
            cmd.proc.stdin.flush()
            code = cmd.finish()
        finally:
            cmd.kill()
            cmd.proc.stdin.close()
        torque = _torque(sim, profile)
        sim.clear_faults()
    assert code == 0, cmd.stderr
    assert torque.pop(3) == 0 and set(torque.values()) == {1}
    assert ("teach: exit; torque hold; torque on did not reach bus 'body' servo 3 (jaw) "
            "(may be limp)") in cmd.stdout
    assert "no keys yet" in cmd.stdout
    assert "error" not in cmd.stderr and "Traceback" not in cmd.stderr


def _recording(tmp_path, profile, keys_path, seconds: float, sim=None) -> Path:
    """A figure-eight performance of `seconds`, recorded in loop time (fast), on `sim` (a
    running simulator of the profile's bus, left running) or else one of its own."""
    record = tmp_path / "take.jsonl"
    clock = SimClock(100.0)
    from spatialkey import KeyframeSet

    keys = KeyframeSet.load(keys_path)
    with (contextlib.nullcontext(sim) if sim else start_sim(profile)) as sim, \
            rig_bus(profile, sim) as bus, \
            open_source("figure8", input_config(profile), clock) as src:
        layers = [Layer("keys", keys, str(keys_path), src, "figure8")]
        LiveLoop(profile, bus, layers, duration_s=seconds, feedback_every=10, clock=clock,
                 sleep=clock.sleep,
                 observers=[Recorder(PerformanceWriter(
                     record, recording_header(profile, layers, 100.0)))]).run()
    return record


@pytest.mark.parametrize(("signum", "on_fault"), [(signal.SIGTERM, "torque_off"),
                                                  (signal.SIGHUP, "hold")],
                         ids=["SIGTERM", "SIGHUP"])
def test_a_signal_ends_play_by_the_policy(tmp_path, figure, signum, on_fault):
    profile = figure_profile(tmp_path, on_fault=on_fault)
    take = _recording(tmp_path, profile, figure, 2.0)
    with start_sim(profile) as sim:
        path = figure_profile(tmp_path, on_fault=on_fault, port=sim.port).path
        cmd = Command("play", path, figure, take, "--speed", "0.1", "--status", "plain")
        try:
            cmd.wait_for(lambda: "(target " in cmd.stdout, "play's first status line")
            assert set(_torque(sim, profile).values()) == {1}
            cmd.proc.send_signal(signum)
            code = cmd.finish()
        finally:
            cmd.kill()
        assert code == 128 + signum, cmd.stderr
        assert set(_torque(sim, profile).values()) == _expected(on_fault)
    assert (f"interrupt: interrupted ({NAMES[signum]}); "
            f"{torque_text(on_fault, read_back=True)}.") in cmd.stdout


def test_sigterm_ends_the_demo_after_its_first_run_and_stops_its_simulator(tmp_path):
    cmd = Command("demo", "--out", tmp_path / "out", cwd=tmp_path)
    sims: set[int] = set()
    try:
        cmd.wait_for(lambda: "(target 100 Hz)" in cmd.stdout, "the demo's first status line")
        sims = descendants(cmd.proc.pid)
        cmd.proc.send_signal(signal.SIGTERM)
        code = cmd.finish()
    finally:
        cmd.kill()
    assert code == 128 + signal.SIGTERM, cmd.stderr
    # The shipped figure's on_fault is hold; no playback and no plots after the stop.
    assert "interrupt: interrupted (SIGTERM); torque hold." in cmd.stdout
    assert "playback:" not in cmd.stdout and "Traceback" not in cmd.stderr
    deadline = time.monotonic() + GONE_S
    while _alive(sims) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sims and not _alive(sims)


def _alive(pids: set[int]) -> set[int]:
    """Those of `pids` still running (a zombie is gone: it only waits to be reaped, and
    this container's init may never reap it)."""
    return {p for p in pids if running(p)}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM],
                         ids=["SIGKILL", "SIGTERM"])
def test_a_simulator_started_by_sim_never_outlives_perform(tmp_path, figure, signum):
    path = figure_profile(tmp_path).path
    cmd = Command("perform", path, figure, "--sim", "--input", "figure8", "--status", "plain")
    sims: set[int] = set()
    try:
        cmd.wait_for(lambda: "(target " in cmd.stdout, "perform's first status line")
        sims = descendants(cmd.proc.pid)
        assert len(sims) >= 2, sims  # `sim serve` and its bus server (the figure's one bus)
        cmd.proc.send_signal(signum)  # SIGKILL: no handler, no cleanup, no goodbye
        sent = time.monotonic()
        code = cmd.finish()
        while _alive(sims) and time.monotonic() - sent < GONE_S:
            time.sleep(0.01)
        gone_s = time.monotonic() - sent
    finally:
        cmd.kill()
        for pid in _alive(sims):
            os.kill(pid, signal.SIGKILL)
    assert not _alive(sims), f"simulator processes {sorted(_alive(sims))} outlived perform"
    assert code == (-signal.SIGKILL if signum == signal.SIGKILL else 128 + signum)
    print(f"\nsimulator gone {gone_s * 1e3:.0f} ms after perform's {signal.Signals(signum).name}")


@pytest.mark.parametrize("signum", [*SIGNALS, signal.SIGKILL],
                         ids=lambda s: signal.Signals(s).name)
def test_sim_serve_ends_by_each_signal_with_its_bus_servers(tmp_path, signum):
    # SIGKILL: its bus servers see their control pipe close, and stop.
    cmd = Command("sim", "serve", figure_profile(tmp_path).path)
    try:
        cmd.wait_for(lambda: "body /dev/" in cmd.stdout, "the port line")
        servers = descendants(cmd.proc.pid)
        assert servers
        cmd.proc.send_signal(signum)
        code = cmd.finish()
    finally:
        cmd.kill()
    assert code == (-signum if signum == signal.SIGKILL else 128 + signum), cmd.stderr
    assert "Traceback" not in cmd.stderr
    deadline = time.monotonic() + GONE_S
    while _alive(servers) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not _alive(servers)


def _under_terminal(*args):
    """Start a command with a new pseudo-terminal as its controlling terminal (stdin and
    stdout; stderr to a pipe, to see what went wrong). Returns (Command, master fd)."""
    import fcntl
    import termios

    master, slave = os.openpty()

    def take_terminal():  # in the child, after setsid: the pty becomes its terminal
        fcntl.ioctl(0, termios.TIOCSCTTY, 0)

    cmd = Command(*args, stdin=slave, stdout=slave, start_new_session=True,
                  preexec_fn=take_terminal)
    os.close(slave)
    return cmd, master


def _drain(master: int) -> bytes:
    """What the terminal shows, read so the command never blocks on a full terminal."""
    import select

    got = b""
    while select.select([master], [], [], 0)[0]:
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if not chunk:
            break
        got += chunk
    return got


@pytest.mark.parametrize(("source", "on_fault"), [("figure8", "hold"),
                                                  ("figure8", "torque_off"),
                                                  ("keyboard", "torque_off")])
def test_closing_the_terminal_ends_perform_by_the_policy(tmp_path, figure, source, on_fault):
    record = tmp_path / "run.jsonl"
    profile = figure_profile(tmp_path, on_fault=on_fault)
    with start_sim(profile) as sim:
        path = figure_profile(tmp_path, on_fault=on_fault, port=sim.port).path
        # --status auto: on a terminal, the rich panel, drawing until the terminal goes;
        # the keyboard input reads that terminal too, in cbreak mode.
        cmd, master = _under_terminal("perform", path, figure, "--input", source,
                                      "--record", record)
        shown = b""
        try:
            def running():
                nonlocal shown
                shown += _drain(master)
                return _lines(record) > 30
            cmd.wait_for(running, "ticks in the recording")
            os.close(master)  # the window closes: the kernel hangs the terminal up
            code = cmd.finish()
        finally:
            cmd.kill()
        assert code == 128 + signal.SIGHUP, cmd.stderr
        assert set(_torque(sim, profile).values()) == _expected(on_fault)
    perf = read_performance(record)
    assert perf.stop["stop"] == "interrupt"
    assert perf.stop["message"] == "interrupted (SIGHUP: the terminal closed)"
    assert b"servo" in shown  # the panel was on the terminal while it was there
    assert cmd.stderr == "", cmd.stderr  # nothing failed on the way out


def test_closing_the_terminal_ends_teach_by_the_policy(tmp_path):
    profile = figure_profile(tmp_path, on_fault="hold")
    with start_sim(profile) as sim:
        path = figure_profile(tmp_path, on_fault="hold", port=sim.port).path
        cmd, master = _under_terminal("teach", path, tmp_path / "taught.json",
                                      "--input", "figure8")
        shown = b""
        try:
            def teaching():
                nonlocal shown
                shown += _drain(master)
                return b"cursor (" in shown
            cmd.wait_for(teaching, "teach's first cursor line")
            os.close(master)
            code = cmd.finish()
        finally:
            cmd.kill()
        assert code == 128 + signal.SIGHUP, cmd.stderr
        assert set(_torque(sim, profile).values()) == {1}  # hold: every servo stiff
    assert cmd.stderr == "", cmd.stderr


# --- a start that fails part way ------------------------------------------------------------

def _run_in_process(profile, sim, tmp_path, before_run, slack_ms=SLACK_MS):
    """A perform run on `sim` whose start meets `before_run(sim)` (done after the bus
    connected, so the start itself meets it), `slack_ms` as `rig_bus`'s; (result,
    recording)."""
    keys_path = tmp_path / "keys.json"
    keys = keyset(profile)
    keys.save(keys_path)
    record = tmp_path / "start.jsonl"
    with rig_bus(profile, sim, slack_ms) as bus, \
            open_source("figure8", input_config(profile)) as src:
        layers = [Layer("keys", keys, str(keys_path), src, "figure8")]
        loop = LiveLoop(profile, bus, layers, duration_s=5.0,
                        observers=[Recorder(PerformanceWriter(
                            record, recording_header(profile, layers, 100.0)))])
        before_run(sim)
        result = loop.run()
    return result, read_performance(record)


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_a_start_refused_by_one_servo_leaves_every_servo_per_the_policy(tmp_path, on_fault):
    # The jaw's torque write is refused (its overload is latched) while the start switches
    # the servos on one by one: the start fails part way.
    profile = figure_profile(tmp_path, on_fault=on_fault)
    with start_sim(profile) as sim:
        result, perf = _run_in_process(
            profile, sim, tmp_path,
            lambda s: s.inject("hardware_error", servo_id=3, kind="overload"))
        torque = _torque(sim, profile)
    assert result.event == "fault" and result.ticks == 0
    assert "servo 3: refused torque on: hardware error overload is latched" in result.message
    assert result.action == on_fault and perf.stop["stop"] == "fault"
    assert torque.pop(3) == 0  # the servo's own protection: it keeps its torque off
    assert set(torque.values()) == _expected(on_fault)  # the other 19, all alike
    # The servo with the latched error is switched off whatever the policy, and read back.
    assert result.offending == ("jaw",) and "jaw" in result.torque_off_read
    assert result.torque_off_failed == ()
    if on_fault == "hold":
        assert ("bus 'body' servo 3 (jaw) switched off whatever the torque policy, read back "
                "off") in result.message


#: Reply timeout margin where three servos never answer: each of their tries waits it out
#: twice (the reply timeout, then the line's quiet time), three tries a request, for the
#: start's read, the torque off and its read-back. Still four times the product's own on a
#: pty; a servo that does answer has its two retries besides, if the machine holds one
#: reply back longer.
UNPLUGGED_SLACK_MS = 100.0


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_a_start_that_never_switched_torque_on_says_so(tmp_path, on_fault, monkeypatch):
    # Three servos unplugged after connect: the start's first read fails, before any
    # torque write. Nothing is held; torque off (if the policy says so) cannot reach the
    # three, and the message says this run never switched them on.
    # The read-back of torque waits out each silent servo's slack with its retries: the
    # unplugged slack here, not the stop's usual 500 ms (5 s of this test's 9).
    monkeypatch.setattr("driver.bus.base.READBACK_SLACK_MS", UNPLUGGED_SLACK_MS)
    profile = figure_profile(tmp_path, on_fault=on_fault)

    def unplug(sim):
        for servo_id in (5, 6, 7):
            sim.inject("absent", servo_id=servo_id)

    with start_sim(profile) as sim:
        result, perf = _run_in_process(profile, sim, tmp_path, unplug, slack_ms=UNPLUGGED_SLACK_MS)
        sim.clear_faults()
        torque = _torque(sim, profile)
    assert result.event == "fault" and result.ticks == 0
    assert set(torque.values()) == {0}
    assert perf.stop["stop"] == "fault"
    if on_fault == "hold":
        assert result.action == "none" and "torque may" not in result.message
    else:
        assert result.action == "torque_off"
        unplugged = {s.name for s in profile.servos if s.id in (5, 6, 7)}
        assert set(result.torque_off_failed) == unplugged
        assert "(this run never switched them on)" in result.message
        assert "torque may still be on" not in result.message


def test_the_summary_says_when_torque_never_went_on():
    from driver.cli.perform import summary
    from driver.live import RunResult, Timing

    result = RunResult("fault", "bus 'body' servo 5: no reply", "none", 0, 0.0,
                       Timing(0.0, 0.0, 0.0, 0.0), None)
    assert "; torque never switched on." in summary(result)


def test_a_stop_asked_for_before_torque_on_keeps_torque_off(tmp_path):
    # The flag a stop signal sets, already set when the start comes to switch torque on
    # (a signal during its first read): the start skips torque on and the run stops.
    profile = figure_profile(tmp_path, on_fault="hold")
    with start_sim(profile) as sim:
        keys_path = tmp_path / "keys.json"
        keys = keyset(profile)
        keys.save(keys_path)
        with rig_bus(profile, sim) as bus, open_source("figure8", input_config(profile)) as src:
            loop = LiveLoop(profile, bus, [Layer("keys", keys, str(keys_path), src, "figure8")],
                            duration_s=5.0)
            loop.interrupted.set()
            result = loop.run()
        torque = _torque(sim, profile)
    assert result.event == "interrupt" and result.action == "none" and result.ticks == 0
    assert set(torque.values()) == {0}

"""The exported player, built for Linux with g++ from the package's own C++ sources, run
against the simulator over its pty: the goals on the wire against `play`'s, the tick
timing, the limits on every tick, STOP, a servo fault, every protocol, and a show.

The build is made once per session; the simulators once per module (every protocol's
bus served by one process), taken fresh by each run. The wire is read from the player's
trace (every write to the port, as the Linux shim logs it), parsed by the simulator's own
codecs; the simulator's registers and packet counters confirm what it received.
"""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from driver.cli import main
from driver.export.sketch import CORE, PLAYER_DIR
from driver.play import recorded_cursors, servo_ticks
from driver.profile import load_profile
from sim.protocols import PROTOCOLS as SIM_PROTOCOLS
from spatialkey import KeyframeSet
from spatialkey.performance import (
    PerformanceWriter,
    RecordedLayer,
    file_sha256,
    new_header,
    servo_key,
)
from tests.e2e.conftest import FIGURE, _figure_sim, figure_profile, fresh_sim, keyset, start_sim
from tests.sim.helpers import served_together

SYNC_WRITE = 0x83
RATE_HZ = 100.0


@pytest.fixture(scope="session")
def player_linux(tmp_path_factory) -> Path:
    """The player core and the Linux shim, built once per session."""
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("g++ is not installed: the Linux build of the player cannot be tested")
    out = tmp_path_factory.mktemp("player") / "player_linux"
    linux = PLAYER_DIR / "linux"
    subprocess.run([gxx, "-O2", "-std=c++17", "-Wall", "-Wextra", "-Werror", f"-I{linux}",
                    f"-I{PLAYER_DIR}", str(linux / "main.cpp"), str(linux / "arduino_shim.cpp"),
                    str(PLAYER_DIR / "sk_player.cpp"), "-o", str(out)], check=True)
    return out


def write_take(path: Path, profile, keys_path: Path, kset, duration_s: float, cursor) -> Path:
    """A recording at RATE_HZ whose cursor follows `cursor(t)`."""
    header = new_header(profile=profile.name, rate_hz=RATE_HZ,
                        servos=[servo_key(s.bus, s.id) for s in profile.servos],
                        layers=[RecordedLayer("keys", str(keys_path), file_sha256(keys_path),
                                              kset.joints, "script")])
    goals = {servo_key(s.bus, s.id): s.zero_ticks for s in profile.servos}
    with PerformanceWriter(path, header) as w:
        for k in range(round(duration_s * RATE_HZ) + 1):
            w.write_tick(k / RATE_HZ, [cursor(k / RATE_HZ)], [0], goals)
    return path


def wave(a: float, b: float, c: float):
    return lambda t: [0.8 * np.sin(a * t), 0.6 * np.sin(b * t), 0.5 * np.cos(c * t) - 0.2]


def plays_ticks(profile, keys_path: Path, take: Path) -> np.ndarray:
    """What `play PROFILE KEYS TAKE` sends each tick at RATE_HZ (the oracle)."""
    sets = [KeyframeSet.load(keys_path)]
    _, ticks, _ = servo_ticks(profile, sets, recorded_cursors([str(take)], 1), 1.0,
                              [str(keys_path)], rate_hz=RATE_HZ)
    return ticks


class Run:
    """One run of the player against a simulator: its trace, parsed."""

    def __init__(self, profile, trace: Path, code: int, stderr: str):
        self.profile, self.code, self.stderr = profile, code, stderr
        protocol = profile.buses[0].protocol
        parser = SIM_PROTOCOLS[protocol].codec().parser()
        self.writes: list[tuple[float, object]] = []  # (t_s, Request)
        self.events: list[tuple[int, str]] = []  # (tick, text)
        for line in trace.read_text().splitlines():
            kind, t_us, rest = line.split(" ", 2)
            if kind == "W":
                for req in parser.feed(bytes.fromhex(rest), int(t_us) / 1e6):
                    assert req.checksum_ok, f"a bad checksum on the wire: {rest}"
                    self.writes.append((int(t_us) / 1e6, req))
            else:
                m = re.match(r"tick (\d+): (.*)", rest)
                if m:
                    self.events.append((int(m.group(1)), m.group(2)))
        from driver.protocols import get_protocol

        table = get_protocol(protocol).table
        self.framing2 = protocol == "dynamixel2"
        self.goal_address = table["goal_position"].address
        self.torque_address = table["torque_enable"].address
        self.big = table.big_endian
        self.ids = [s.id for s in profile.servos]

    def sync_writes(self, address: int) -> list[tuple[float, dict[int, int]]]:
        out = []
        for t, req in self.writes:
            if req.instruction != SYNC_WRITE:
                continue
            p = req.params
            at, size, body = ((p[0] | p[1] << 8, p[2] | p[3] << 8, p[4:]) if self.framing2
                              else (p[0], p[1], p[2:]))
            if at != address:
                continue
            blocks = {body[k]: int.from_bytes(body[k + 1:k + 1 + size],
                                              "big" if self.big else "little")
                      for k in range(0, len(body), size + 1)}
            out.append((t, blocks))
        return out

    def goals(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_s (K,), goals (K, N)) of every tick; [0] is goal := present before torque on."""
        writes = self.sync_writes(self.goal_address)
        return (np.array([t for t, _ in writes]),
                np.array([[g[i] for i in self.ids] for _, g in writes]))

    def tick_of(self, text: str, nth: int = 0) -> int:
        return [k for k, e in self.events if e.startswith(text)][nth]


def run_player(player: Path, profile, show_bin: Path, tmp_path: Path, during=None,
               timeout_s: float = 60.0, before=None, sims=None) -> Run:
    """Run the player on a fresh simulator of `profile` (its protocol's of `sims`, the
    fixture's, taken fresh; without `sims`, one started for the run); `before(sim)` acts
    before it starts, `during(proc, sim, trace)` while it plays. The simulator's state
    after the run is `Run.after`."""
    trace = tmp_path / "trace.txt"
    with (start_sim(profile) if sims is None
          else fresh_sim(sims[profile.buses[0].protocol], profile)) as sim:
        if before is not None:
            before(sim)
        proc = subprocess.Popen([str(player), sim.port, str(show_bin), str(trace)],
                                stderr=subprocess.PIPE, text=True)
        try:
            if during is not None:
                during(proc, sim, trace)
            _, stderr = proc.communicate(timeout=timeout_s)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        run = Run(profile, trace, proc.returncode, stderr)
        run.after = {s.id: {f: sim.peek(s.id, f) for f in ("torque_enable", "goal_position")}
                     for s in profile.servos}
        run.stats = sim.stats()
    return run


@pytest.fixture(scope="module")
def sims(tmp_path_factory) -> dict:
    """The shipped figure's bus and `protocol_figure`'s of every protocol of MODELS, each a
    simulator (not set up: `run_player` takes them fresh), served by one process for the
    module; by protocol."""
    folder = tmp_path_factory.mktemp("protocols")
    profiles = [load_profile(FIGURE)] + [protocol_figure(folder, p) for p in MODELS]
    with served_together({p.buses[0].protocol: _figure_sim(p) for p in profiles}) as buses:
        yield buses  # running before each test began: `no_leaks` does not count them


def wait_for(trace: Path, text: str, timeout_s: float = 30.0, times: int = 1) -> None:
    """Until the player's trace has said `text` (`times` times)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if trace.exists() and trace.read_text().count(text) >= times:
            return
        time.sleep(0.02)
    raise AssertionError(f"the player never said {text!r}")


def export_take(profile_path: Path, keys: Path, take: Path, out: Path, *extra: str) -> Path:
    assert main(["export", str(profile_path), str(keys), str(take), "-o", str(out),
                 *extra]) == 0
    return out / "show.bin"


@pytest.fixture
def figure(tmp_path):
    profile = figure_profile(tmp_path)
    kset = keyset(profile)
    keys = tmp_path / "keys.json"
    kset.save(keys)
    return profile, kset, keys


def check_limits(profile, goals: np.ndarray) -> None:
    """Every goal inside the servo's limits, each step within its speed clamp per tick."""
    for i, s in enumerate(profile.servos):
        low, high = s.tick_limits
        assert goals[:, i].min() >= low and goals[:, i].max() <= high, s.name
        most = s.max_speed_dps * s.ticks_per_deg / RATE_HZ + 1
        assert np.abs(np.diff(goals[:, i])).max() <= most, s.name


def test_the_players_goals_are_plays_within_a_tick_on_time_and_limited(player_linux, figure,
                                                                       tmp_path, capsys, sims):
    profile, kset, keys = figure
    # 2 s: 200 ticks to time, and the 1 s of sampling below well inside it.
    take = write_take(tmp_path / "take.jsonl", profile, keys, kset, 2.0, wave(2.0, 3.0, 1.0))
    show = export_take(profile.path, keys, take, tmp_path / "sketch")
    assert "bytes per servo-second" in capsys.readouterr().out
    for name in CORE:  # the sketch's core is the one built and run here
        assert (show.parent / name).read_bytes() == (PLAYER_DIR / name).read_bytes()
    # The figure was left in another pose: the player starts from it (bumpless).
    moved = {s.id: (s.tick_limits[0] + s.tick_limits[1]) // 2 for s in profile.servos}
    seen: list[int] = []  # the simulator's goal register of servo 1, sampled as it plays

    def sample(proc, sim, trace):
        wait_for(trace, "cue starts")
        for _ in range(10):
            seen.append(sim.peek(1, "goal_position"))
            time.sleep(0.1)

    run = run_player(player_linux, profile, show, tmp_path, sample,
                     before=lambda sim: [sim.move(i, v) for i, v in moved.items()], sims=sims)
    assert run.code == 0, run.stderr
    assert "the show is over" in run.stderr
    t, goals = run.goals()
    assert np.abs(goals[0] - [moved[s.id] for s in profile.servos]).max() <= 2
    expected = plays_ticks(profile, keys, take)
    start = 1 + run.tick_of("cue starts")
    got = goals[start:start + len(expected)]
    assert got.shape == expected.shape
    assert np.abs(got - expected).max() <= 1
    # The start ramp from the present pose, and the take: limits and speed on every tick.
    check_limits(profile, goals[1:])
    # Every tick on its time: a period after the one before. (Without real-time scheduling
    # a busy host wakes the player late now and then: the median is held to it then.)
    off = np.abs(np.diff(t[1:]) - 1 / RATE_HZ) * 1000
    share = 50 if "no real-time scheduling" in run.stderr else 95
    assert np.percentile(off, share) < 1.0, f"off (ms): {np.percentile(off, [50, 95, 100])}"
    # Never much sooner than a period after the tick before (a late tick never catches up).
    assert np.diff(t[1:]).min() > 0.85 / RATE_HZ
    # The simulator got it all: no bad packet, the last goal, torque off at the end (on_exit).
    assert run.stats["checksum_errors"] == 0 and run.stats["garbage_bytes"] == 0
    assert [run.after[s.id]["goal_position"] for s in profile.servos] == list(goals[-1])
    assert set(seen) <= set(goals[:, 0]) and len(set(seen)) > 3  # it took the goals as sent
    assert all(v["torque_enable"] == 0 for v in run.after.values())


@pytest.mark.parametrize("on_exit", ["torque_off", "hold"])
def test_stop_applies_the_stop_policy(player_linux, tmp_path, on_exit, sims):
    profile = figure_profile(tmp_path, on_exit=on_exit)
    kset = keyset(profile)
    keys = tmp_path / "keys.json"
    kset.save(keys)
    take = write_take(tmp_path / "take.jsonl", profile, keys, kset, 2.0, wave(1.0, 2.0, 1.5))
    show = export_take(profile.path, keys, take, tmp_path / "sketch", "--loop", "0")

    def stop(proc, sim, trace):
        wait_for(trace, "cue starts")
        time.sleep(0.3)
        proc.send_signal(signal.SIGUSR2)

    run = run_player(player_linux, profile, show, tmp_path, stop, sims=sims)
    assert run.code == 0, run.stderr
    assert "STOP" in run.stderr
    torque = {v["torque_enable"] for v in run.after.values()}
    assert torque == ({0} if on_exit == "torque_off" else {1})
    # After STOP no goal goes out: the last one on the wire is where the servos were told.
    _, goals = run.goals()
    assert [run.after[s.id]["goal_position"] for s in profile.servos] == list(goals[-1])


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_a_servo_fault_is_handled_as_the_profile_says(player_linux, tmp_path, on_fault, sims):
    profile = figure_profile(tmp_path, on_fault=on_fault)
    kset = keyset(profile)
    keys = tmp_path / "keys.json"
    kset.save(keys)
    take = write_take(tmp_path / "take.jsonl", profile, keys, kset, 2.0, wave(1.0, 2.0, 1.5))
    show = export_take(profile.path, keys, take, tmp_path / "sketch", "--loop", "0")

    def overheat(proc, sim, trace):
        wait_for(trace, "cue starts")
        sim.inject("overheating", 3)

    run = run_player(player_linux, profile, show, tmp_path, overheat, sims=sims)
    assert run.code == 2, run.stderr
    assert "servo id 3 reported a hardware error (fault)" in run.stderr
    # The player switched the faulty servo off itself (a SYNC WRITE of its torque alone).
    torques = run.sync_writes(run.torque_address)
    assert {3: 0} in [blocks for _, blocks in torques]
    assert run.after[3]["torque_enable"] == 0
    others = {v["torque_enable"] for i, v in run.after.items() if i != 3}
    assert others == ({1} if on_fault == "hold" else {0})


#: A model per protocol, and its zero (the middle of its range).
MODELS = {"dynamixel1": ("MX-28", 2048), "feetech-sts": ("STS3215", 2048),
          "feetech-scs": ("SCS0009", 512)}


def protocol_figure(tmp_path: Path, protocol: str):
    """The shipped figure on one bus of `protocol`: every servo of its model, each within
    the model's speed."""
    from driver.protocols import MODELS as ALL_MODELS

    model, zero = MODELS[protocol]
    text = figure_profile(tmp_path).path.read_text()
    text = text.replace('protocol = "dynamixel2"', f'protocol = "{protocol}"')
    text = re.sub(r'model = "[^"]+"', f'model = "{model}"', text)
    text = re.sub(r"zero = \d+", f"zero = {zero}", text)
    most = ALL_MODELS[model].no_load_speed_dps
    text = re.sub(r"max_speed_dps = ([\d.]+)",
                  lambda m: f"max_speed_dps = {min(float(m.group(1)), most):g}", text)
    path = tmp_path / f"{protocol}.toml"
    path.write_text(text)
    return load_profile(path)


@pytest.mark.parametrize("protocol", list(MODELS))
def test_every_protocol_plays_plays_goals(player_linux, tmp_path, protocol, sims):
    profile = protocol_figure(tmp_path, protocol)
    kset = keyset(profile)
    keys = tmp_path / "keys.json"
    kset.save(keys)
    take = write_take(tmp_path / "take.jsonl", profile, keys, kset, 1.0, wave(2.0, 3.0, 1.0))
    show = export_take(profile.path, keys, take, tmp_path / "sketch")
    run = run_player(player_linux, profile, show, tmp_path, sims=sims)
    assert run.code == 0, run.stderr
    _, goals = run.goals()
    expected = plays_ticks(profile, keys, take)
    start = 1 + run.tick_of("cue starts")
    assert np.abs(goals[start:start + len(expected)] - expected).max() <= 1
    check_limits(profile, goals[1:])
    assert run.stats["checksum_errors"] == 0 and run.stats["garbage_bytes"] == 0
    # Its feedback reads were answered (a silent servo would have been a fault).
    assert run.stats["packets_out"] >= len(goals) - 2
    assert [run.after[s.id]["goal_position"] for s in profile.servos] == list(goals[-1])
    assert all(v["torque_enable"] == 0 for v in run.after.values())


def test_the_ram_estimate_covers_the_built_players_state(player_linux):
    from driver.export import state_bytes

    out = subprocess.run([str(player_linux), "--state-bytes"], capture_output=True, text=True,
                         check=True).stdout
    # The build keeps state for 32 servos (its default SK_MAX_SERVOS); a sketch for its show's.
    assert state_bytes(32) >= int(out) > state_bytes(32) - 16


SHOW = """name = "window"
rate_hz = 100

[[figure]]
name = "head"
profile = "figure.toml"
keys = ["keys.json"]

[idle]
takes = ["idle.jsonl"]

[[cue]]
name = "hello"
takes = ["hello.jsonl"]

[[cue]]
name = "wave"
takes = ["wave.jsonl"]
wait = 0.5
loop = 2

[[cue]]
name = "bye"
takes = ["bye.jsonl"]
loop = true
"""


def segments(run: Run) -> list[tuple[str, int, int, int]]:
    """(kind, index, first tick, end tick) of every take played: from its "starts" event
    (the tick its first pose goes out) to the next event that changes what plays."""
    out = []
    changes = [(k, e) for k, e in run.events if not e.startswith("GO ignored")]
    for j, (k, e) in enumerate(changes):
        m = re.match(r"(cue|idle) starts (\d+)", e)
        if m:
            end = next((k2 for k2, _ in changes[j + 1:] if k2 > k), None)
            out.append((m.group(1), int(m.group(2)), k, end))
    return out


def test_a_three_cue_show_with_an_idle_loop_plays_plays_goals(player_linux, figure,
                                                              tmp_path, capsys, sims):
    profile, kset, keys = figure
    takes = {"idle": (1.0, wave(0.5, 0.7, 0.3)), "hello": (1.0, wave(2.0, 3.0, 1.0)),
             "wave": (0.6, wave(3.0, 1.0, 2.0)), "bye": (0.6, wave(1.0, 2.5, 1.5))}
    for name, (seconds, cursor) in takes.items():
        write_take(tmp_path / f"{name}.jsonl", profile, keys, kset, seconds, cursor)
    (tmp_path / "show.toml").write_text(SHOW)
    assert main(["export", str(profile.path), str(tmp_path / "show.toml"), "-o",
                 str(tmp_path / "window"), "--target", "esp32"]) == 0
    said = capsys.readouterr().out
    assert "3 cue(s), 4 take(s) with an idle loop" in said
    assert f"next: open {tmp_path / 'window' / 'window.ino'} in the Arduino IDE" in said
    ino = (tmp_path / "window" / "window.ino").read_text()
    assert "esp32" in ino and "SK_SHOW_DATA" in ino
    assert "#define SK_BUS Serial2" in (tmp_path / "window" / "sk_board.h").read_text()

    def operate(proc, sim, trace):
        wait_for(trace, "idle starts")
        time.sleep(0.3)
        proc.send_signal(signal.SIGUSR1)  # GO: hello; wave follows by itself, 0.5 s after
        wait_for(trace, "cue ends 1")
        time.sleep(0.3)
        proc.send_signal(signal.SIGUSR1)  # GO: bye, looping until ...
        wait_for(trace, "cue starts 2", times=2)  # its second play
        proc.send_signal(signal.SIGUSR1)  # ... this GO, which ends the show

    run = run_player(player_linux, profile, tmp_path / "window" / "show.bin", tmp_path, operate,
                     sims=sims)
    assert run.code == 0, run.stderr
    assert "the show is over" in run.stderr
    _, goals = run.goals()
    expected = [plays_ticks(profile, keys, tmp_path / f"{n}.jsonl")
                for n in ("hello", "wave", "bye", "idle")]
    played = segments(run)
    kinds = [(kind, i) for kind, i, _, _ in played]
    # Idle first, hello, idle while the 0.5 s pass, wave twice, idle until GO, bye looped.
    assert kinds[:3] == [("idle", 3), ("cue", 0), ("idle", 3)]
    assert kinds.count(("cue", 1)) == 2 and kinds.count(("cue", 2)) >= 2
    whole = 0
    for kind, i, first, end in played:
        take = expected[i]
        sent = goals[1 + first:1 + min(end, first + len(take))]
        assert np.abs(sent - take[:len(sent)]).max() <= 1, (kind, i, first)
        whole += kind == "cue" and len(sent) == len(take)
    assert whole >= 4  # hello, wave twice, bye at least once: played through, tick for tick
    check_limits(profile, goals[1:])
    # The wait: wave starts 0.5 s (+ its ramp) after hello ends.
    ended = run.tick_of("cue ends 0")
    assert run.tick_of("cue called 1") - ended == 51
    assert all(v["torque_enable"] == 0 for v in run.after.values())  # on_exit: torque_off


def test_what_the_player_cannot_run_is_refused_with_the_reason(figure, tmp_path, capsys):
    profile, kset, keys = figure
    write_take(tmp_path / "hello.jsonl", profile, keys, kset, 120.0, wave(2.0, 3.0, 1.0))
    # A take made on another profile: said as play says it (and exported).
    other_take = tmp_path / "other.jsonl"
    other_take.write_text((tmp_path / "hello.jsonl").read_text().replace(
        '"profile":"dxl_figure"', '"profile":"another_figure"', 1))
    assert main(["export", str(profile.path), str(keys), str(other_take), "-o",
                 str(tmp_path / "other")]) == 0
    assert "warning: " in capsys.readouterr().err
    # Too long for the Mega's 32 KB: refused, nothing written.
    out = tmp_path / "mega"
    assert main(["export", str(profile.path), str(keys), str(tmp_path / "hello.jsonl"), "-o",
                 str(out), "--target", "arduino"]) != 0
    err = capsys.readouterr().err
    assert "the arduino cannot play it" in err and "Nothing was written" in err
    assert not out.exists()
    # At 57 600 bps a tick's packets for 9 servos outlast the 10 ms tick.
    slow = tmp_path / "slow.toml"
    slow.write_text(profile.path.read_text().replace("baudrate = 1000000", "baudrate = 57600"))
    assert main(["export", str(slow), str(keys), str(tmp_path / "hello.jsonl"), "-o",
                 str(tmp_path / "slow")]) != 0
    assert "more than 80 % of the 10 ms tick" in capsys.readouterr().err
    # A cue with a sound: the player has no sound output.
    (tmp_path / "show.toml").write_text(SHOW.split("[idle]")[0] + '[[cue]]\nname = "hello"\n'
                                        'takes = ["hello.jsonl"]\nsound = "hello.wav"\n')
    (tmp_path / "hello.wav").write_bytes(b"")
    assert main(["export", str(profile.path), str(tmp_path / "show.toml"), "-o",
                 str(tmp_path / "s")]) != 0
    err = capsys.readouterr().err
    assert "cue 1 'hello', key 'sound': the player has no sound output" in err
    # A profile that is not one of the show's figures.
    other = tmp_path / "other.toml"
    other.write_text(profile.path.read_text())
    assert main(["export", str(other), str(tmp_path / "show.toml"), "-o",
                 str(tmp_path / "s")]) != 0
    assert "no figure of the show has the profile" in capsys.readouterr().err


def test_the_arduino_build_is_checked_where_a_toolchain_is_installed(figure, tmp_path):
    cli, pio = shutil.which("arduino-cli"), shutil.which("pio")
    if cli is None and pio is None:
        pytest.skip("neither arduino-cli nor PlatformIO is installed: the sketch's Arduino "
                    "build is not checked here (nothing is downloaded at test time)")
    profile, kset, keys = figure
    take = write_take(tmp_path / "take.jsonl", profile, keys, kset, 1.0, wave(2.0, 3.0, 1.0))
    sketch = export_take(profile.path, keys, take, tmp_path / "sketch").parent
    if cli is not None:
        cores = subprocess.run([cli, "core", "list"], capture_output=True, text=True).stdout
        if "esp32:esp32" not in cores:
            pytest.skip("arduino-cli has no esp32 core installed; not downloaded at test time")
        subprocess.run([cli, "compile", "--fqbn", "esp32:esp32:esp32", str(sketch)], check=True)
    else:
        pytest.skip("PlatformIO would download the esp32 platform; not at test time")


#: Enough of <Arduino.h> for the sketch's own glue (the .ino, the board file, the data) to
#: compile on Linux: the shim, a log port, and each target's bus UART.
ARDUINO_H = """#pragma once
#include "arduino_shim.h"
struct LogPort { void begin(unsigned long) {} void println(const char*) {} };
struct PicoUart : HardwareSerial {
  PicoUart() : HardwareSerial("") {}
  void setTX(int) {}
  void setRX(int) {}
};
extern LogPort Serial;
extern HardwareSerial Serial2;
extern PicoUart Serial1;
"""


@pytest.mark.parametrize("target", ["esp32", "rp2040", "arduino"])
def test_each_targets_sketch_compiles_against_the_arduino_api(player_linux, figure, tmp_path,
                                                             target):
    profile, kset, keys = figure
    take = write_take(tmp_path / "take.jsonl", profile, keys, kset, 0.5, wave(2.0, 3.0, 1.0))
    sketch = export_take(profile.path, keys, take, tmp_path / "sketch", "--target",
                         target).parent
    (tmp_path / "api").mkdir()
    (tmp_path / "api" / "Arduino.h").write_text(ARDUINO_H)
    ino = sketch / "sketch.ino"
    assert f"#define SK_MAX_SERVOS {len(profile.servos)}" in (sketch / "sk_board.h").read_text()
    subprocess.run([shutil.which("g++"), "-std=c++11", "-fsyntax-only", "-Wall", "-Werror",
                    "-DARDUINO=10819", f"-I{tmp_path / 'api'}", f"-I{PLAYER_DIR / 'linux'}",
                    f"-I{sketch}", "-x", "c++", str(ino)], check=True)

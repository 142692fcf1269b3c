"""Every consumer of a protocol against every registered one (`driver.protocols.PROTOCOLS`),
through the real CLI on the simulator: scan, setup, profile new, configure, calibrate,
reboot, perform, the stage, teach, play and the bench. A protocol added to the registry is
tested here with no edit, so it cannot be half-added.

Each protocol's figure is the one `profile new` writes from a scan of two of its servos (its
first two models): a joint about z per servo, and three keys. The commands run in this
process (`driver.cli.main`). The protocol's simulated buses share one process for the module
(`SimulatedBus.start_together`), each test's servos fresh on them (`reset`); a command on the
figure finds its servos as `--sim` serves them (`driver.cli.sim.set_up`). Calibrate, whose
keys move the servos through the simulator's control channel, runs `--sim`: its own child.
"""

from __future__ import annotations

import io
import json
import multiprocessing
import os
import re
import shutil
import threading
import time
import urllib.request

import numpy as np
import pytest

from driver.cli.sim import profile_bus_configs, set_up
from driver.kinematics import joint_rotation
from driver.profile import load_profile
from driver.protocols import PROTOCOLS
from sim import SimulatedBus
from spatialkey import KeyframeSet
from spatialkey.performance import read_performance
from tests.bench_headlines import quick_run
from tests.cli_run import run_cli, text_in
from tests.e2e.conftest import hold_script, keyset
from tests.e2e.test_stage import _free_port
from tests.sim.helpers import fresh_in, served_together

# Servo angles (degrees) at cursor positions; the skeleton names its servos servo_ID.
POSES = {
    "rest": ([0.0, 0.0, 0.0], {}),
    "left": ([-0.8, 0.0, 0.0], {"servo_1": -20.0, "servo_2": 10.0}),
    "right": ([0.8, 0.0, 0.0], {"servo_1": 25.0, "servo_2": -15.0}),
}
# Rates for `setup` to move a factory servo to: ones every vendor SDK drives.
SETUP_BAUDS = (1_000_000, 500_000, 115_200, 57_600)


def cli(*args, stdin=None, out: io.StringIO | None = None) -> tuple[int, str]:
    """`spatialkey ARGS` in this process: (exit status, what it printed on stdout and stderr,
    interleaved; into `out` as it goes, if given)."""
    out = io.StringIO() if out is None else out
    return run_cli(*args, stdin=stdin, stdout=out, stderr=out).returncode, out.getvalue()


def lines_in(*lines: str):
    """A standard input that holds these lines, then ends (as a script's pipe)."""
    return text_in("".join(f"{line}\n" for line in lines))


@pytest.fixture(scope="module", params=list(PROTOCOLS))
def protocol(request):
    return PROTOCOLS[request.param]


@pytest.fixture(scope="module")
def models(protocol) -> tuple[str, str]:
    """The models of servos 1 and 2: the protocol's first two (its only one twice)."""
    names = [m.name for m in protocol.models]
    return names[0], (names[1:] or names)[0]


@pytest.fixture(scope="module")
def lines(protocol, models):
    """The protocol's simulated buses, one process for the module: "figure" (servos 1 and 2
    of `models`), "scan" (3 and 7) and "factory" (one servo as it comes out of the box)."""
    with served_together({
        "figure": SimulatedBus(protocol.name, dict(enumerate(models, 1)), name="figure"),
        "scan": SimulatedBus(protocol.name, {3: models[0], 7: models[1]}, name="scan"),
        "factory": SimulatedBus(protocol.name, [(1, protocol.models[0].name)], name="factory",
                                factory=True)}) as buses:
        yield buses


def on_port(path, port: str, to):
    """A copy of profile `path` at `to`, its bus on `port`."""
    to.write_text(re.sub(r'port = "[^"]*"', f'port = "{port}"', path.read_text()))
    return to


def served(lines: dict, path, to):
    """Profile `path`'s figure on the "figure" bus as `--sim` serves it (`sim serve PROFILE`):
    its servos fresh, then set up as `configure` leaves them and at rest in their zero pose;
    the profile copied to `to` with that bus's port."""
    bus = fresh_in(lines, "figure")
    (_, protocol, servos, baudrate, start_ticks, registers), = profile_bus_configs(path)
    assert (protocol, servos, baudrate) == (
        bus.protocol, [(i, m) for i, m, _ in bus.servos], bus.baudrate)
    set_up(bus, start_ticks, registers)
    return on_port(path, bus.port, to)


@pytest.fixture(scope="module")
def figure(protocol, lines, tmp_path_factory):
    """(profile path, keys path): `profile new` from a scan of servos 1 and 2, with the stall
    timeout the e2e tests use on a shared machine, and keys posed through its kinematics."""
    folder = tmp_path_factory.mktemp(protocol.name)
    path = folder / "figure.toml"
    bus = fresh_in(lines, "figure")
    code, out = cli("profile", "new", bus.port, path, "--protocol", protocol.name,
                    "--baud", bus.baudrate)
    assert code == 0, out
    path.write_text(re.sub(r"stall_timeout_ms = \d+", "stall_timeout_ms = 2000",
                           path.read_text()))
    keys = folder / "keys.json"
    keyset(load_profile(path), poses=POSES).save(keys)
    return path, keys


def test_profile_new_writes_the_servos_found(protocol, models, figure):
    profile = load_profile(figure[0])
    assert [(b.protocol, b.baudrate) for b in profile.buses] == [(protocol.name, 1_000_000)]
    assert [(s.name, s.id, s.model) for s in profile.servos] == [
        ("servo_1", 1, models[0]), ("servo_2", 2, models[1])]


def test_scan_finds_each_servo_with_its_model(protocol, models, lines):
    bus = fresh_in(lines, "scan")
    code, out = cli("scan", bus.port, "--protocol", protocol.name, "--baud", bus.baudrate,
                    "--json")
    assert code == 0, out
    assert [(s["protocol"], s["id"], s["model"]) for s in json.loads(out)] == [
        (protocol.name, 3, models[0]), (protocol.name, 7, models[1])]


def test_setup_gives_a_factory_servo_its_id_and_rate(protocol, lines):
    model = protocol.models[0]
    bus = fresh_in(lines, "factory")
    factory = bus.baudrate
    new_baud = next(b for b in SETUP_BAUDS if b != factory and b in model.baudrates)
    code, out = cli("setup", bus.port, "--id", 5, "--baud", new_baud, "--protocol",
                    protocol.name, "--from-baud", factory)
    assert code == 0, out
    assert f"id 1 -> 5, {factory} -> {new_baud} baud" in out
    assert [(s["id"], s["baudrate"]) for s in bus.state()] == [(5, new_baud)]


def test_configure_writes_what_the_profile_needs(protocol, lines, figure, tmp_path):
    # Servos as they come (their own limits the model's whole range), not the configured
    # figure `--sim` serves: configure has something to write on every protocol.
    path, _ = figure
    profile = load_profile(path)
    bus = fresh_in(lines, "figure")  # the profile's servos
    here = on_port(path, bus.port, tmp_path / "figure.toml")
    code, out = cli("configure", here, "--yes")
    assert code == 0, out
    low, high = protocol.limit_registers
    for s in profile.servos:
        assert re.search(rf"servo {s.id} \({s.name}\): \d+ registers? written and read "
                         "back", out), out
        assert (bus.peek(s.id, low), bus.peek(s.id, high)) == s.tick_limits
    code, out = cli("configure", here, "--yes")
    assert code == 0 and "nothing to write" in out, out


def test_calibrate_takes_zero_limits_and_direction_from_the_hand_moves(figure, tmp_path):
    path = tmp_path / "figure.toml"
    shutil.copy(figure[0], path)
    before = {s.name: s for s in load_profile(path).servos}
    # servo_1 to -30, +30 and rest at +1 degree, then up 20; servo_2 the same to a rest
    # at -1 degree, then down 20: mounted the other way.
    with lines_in("<<<", ">>>>>>", "<<<", ".", "]", "<<<", ">>>>>>", "<<<", ",", "",  # step 1
                  "",  # step 2: the rest pose
                  ">>", "", "<<", "") as stdin:  # step 3, one servo after the other
        code, out = cli("calibrate", path, "--sim", "--yes", stdin=stdin)
    assert code == 0, out
    after = {s.name: s for s in load_profile(path).servos}
    for name, rest_deg, direction in (("servo_1", 1.0, 1), ("servo_2", -1.0, -1)):
        old, new = before[name], after[name]
        seen = [round(old.angle_to_ticks(a)) for a in (-30.0, 30.0)]
        assert (new.zero_ticks, new.direction) == (round(old.angle_to_ticks(rest_deg)),
                                                    direction), out
        low, high = sorted(direction * (t - new.zero_ticks) / old.ticks_per_deg for t in seen)
        assert new.min_deg == pytest.approx(low + 2, abs=0.1)  # 2 inside, rounded inwards
        assert new.max_deg == pytest.approx(high - 2, abs=0.1)


def test_reboot_reads_every_servo_and_reboots_where_the_protocol_can(protocol, lines, figure,
                                                                     tmp_path):
    path = served(lines, figure[0], tmp_path / "figure.toml")
    code, out = cli("reboot", path, "servo_1", "servo_2")
    assert code == 0, out
    said = ("rebooted, no hardware error (torque is off)" if protocol.reboot else
            f"no hardware error ({protocol.label} servos cannot be rebooted over the bus)")
    for s in load_profile(path).servos:
        assert f"servo {s.id} ({s.name}): {said}" in out


@pytest.fixture(scope="module")
def take(lines, figure):
    """`perform --input figure8 --record --view=PORT` on the served figure, and the stage's
    page fetched once the run ended (the stage stays up until the command's process ends:
    here it is stopped then): (exit status, output, recording, page status, page text)."""
    path = served(lines, figure[0], figure[0].parent / "performed.toml")
    keys = figure[1]
    record = path.parent / "take.jsonl"
    stages = set(multiprocessing.active_children())
    code, out = cli("perform", path, keys, "--input", "figure8", "--duration", "0.6",
                    "--record", record, "--status", "plain", "--priority", "normal",
                    f"--view={_free_port()}")
    try:
        found = re.search(r"^view: (http://127\.0\.0\.1:\d+/?)$", out, re.M)
        status, page = None, ""
        if found:
            with urllib.request.urlopen(found.group(1), timeout=30) as reply:
                status, page = reply.status, reply.read(4000).decode(errors="replace")
    finally:
        for stage in set(multiprocessing.active_children()) - stages:
            stage.terminate()
            stage.join(10)
    return code, out, record, status, page


def test_perform_drives_the_servos_and_records_the_ticks(take):
    code, out, record, _, _ = take
    assert code == 0, out
    assert "exit: ran its 0.6 s" in out
    perf = read_performance(record)
    assert perf.stop["stop"] == "exit" and len(perf.ticks) > 10
    assert any(tk.present for tk in perf.ticks)  # the servos answered
    goals = perf.goal_ticks()
    assert np.ptp(goals, axis=0).min() > 5  # each servo's goal moved


def test_the_stage_starts_and_serves_its_page(take):
    code, out, _, status, page = take
    assert code == 0, out
    assert "the stage did not start" not in out
    assert status == 200 and "<html" in page.lower(), out


def test_teach_captures_the_pose_given_by_hand(lines, figure, tmp_path):
    path = served(lines, figure[0], tmp_path / "figure.toml")
    profile = load_profile(path)
    bus, keys = lines["figure"], tmp_path / "taught.json"
    posed = {"servo_1": 20.0, "servo_2": -15.0}
    read_fd, write_fd = os.pipe()
    out, failed, ended = io.StringIO(), [], threading.Event()

    def by_hand() -> None:
        # Once teach waits for commands: each horn turned by hand, then `a` captures.
        try:
            deadline = time.monotonic() + 60
            while "commands (then Enter)" not in out.getvalue():
                if ended.is_set():
                    return  # teach stopped before it started: its output says why
                assert time.monotonic() < deadline, "teach did not start"
                time.sleep(0.05)
            for s in profile.servos:
                bus.move(s.id, round(s.angle_to_ticks(posed[s.name])))
            os.write(write_fd, b"a taught\nq\n")
        except BaseException as exc:  # said by the test, below
            failed.append(exc)
        finally:
            os.close(write_fd)

    hand = threading.Thread(target=by_hand, daemon=True)
    hand.start()
    with os.fdopen(read_fd) as stdin:
        code, text = cli("teach", path, keys, "--input",
                         f"script:{hold_script(tmp_path, [0.3, 0.2, 0.0])}", stdin=stdin, out=out)
    ended.set()
    hand.join(10)
    assert not failed, failed
    assert code == 0, text
    assert "captured taught at (+0.300, +0.200, +0.000)" in text
    key = KeyframeSet.load(keys).get("taught")
    for joint, rotation in zip(KeyframeSet.load(keys).joints, key.rotations, strict=True):
        (servo,) = profile.joint(joint).servos
        np.testing.assert_allclose(rotation, joint_rotation("z", [posed[servo]]), atol=1e-2)


def test_play_drives_the_recording_through_the_keys(take, lines, figure, tmp_path):
    path, keys = served(lines, figure[0], tmp_path / "figure.toml"), figure[1]
    _, _, record, _, _ = take
    code, out = cli("play", path, keys, record, "--status", "plain", "--priority", "normal")
    assert code == 0, out
    ran_s, ticks = re.search(r"exit: ran its ([\d.]+) s; .*?(\d+) ticks in", out).groups()
    taken = read_performance(record).ticks
    # The whole take: play runs from its first tick to its last.
    assert float(ran_s) >= round(taken[-1].t - taken[0].t, 2) - 0.01
    # At the take's rate, ticks a busy machine made late aside (52 of 58 at load 7.6).
    assert int(ticks) >= len(taken) // 2


@pytest.fixture(scope="module")
def bench_figures() -> dict:
    return quick_run("protocols")  # `spatialkey bench --only protocols --quick --json`


def test_the_bench_reads_feedback_on_the_protocol(protocol, bench_figures):
    from driver.bench import protocols

    labels = [label for label in protocols.labels(bench_figures)
              if label.startswith(f"{protocol.name} ")]
    assert labels and bench_figures["verdict"] != "failed", bench_figures
    for label in labels:
        assert bench_figures[f"{label}: bytes"] > 0 and bench_figures[f"{label}: read_ms"] > 0


"""Every consumer of a protocol against every registered one (`driver.protocols.PROTOCOLS`),
through the real CLI on the simulator: scan, setup, profile new, configure, calibrate,
reboot, perform, the stage, teach, play and the bench. A protocol added to the registry is
tested here with no edit, so it cannot be half-added.

Each protocol's figure is the one `profile new` writes from a scan of two of its servos (its
first two models): a joint about z per servo, and three keys. The commands run in this
process (`driver.cli.main`), each `--sim` one against its own simulator child.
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

from driver.kinematics import joint_rotation
from driver.profile import load_profile
from driver.protocols import PROTOCOLS
from driver.simcontrol import SimControl
from sim import SimulatedBus
from spatialkey import KeyframeSet
from spatialkey.performance import read_performance
from tests.bench_headlines import quick_run
from tests.cli_run import run_cli, text_in
from tests.e2e.conftest import hold_script, keyset
from tests.e2e.test_stage import _free_port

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
def figure(protocol, models, tmp_path_factory):
    """(profile path, keys path): `profile new` from a scan of servos 1 and 2, with the stall
    timeout the e2e tests use on a shared machine, and keys posed through its kinematics."""
    folder = tmp_path_factory.mktemp(protocol.name)
    path = folder / "figure.toml"
    with SimulatedBus(protocol.name, dict(enumerate(models, 1))) as line:
        code, out = cli("profile", "new", line.port, path, "--protocol", protocol.name,
                        "--baud", line.baudrate)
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


def test_scan_finds_each_servo_with_its_model(protocol, models):
    with SimulatedBus(protocol.name, {3: models[0], 7: models[1]}) as line:
        code, out = cli("scan", line.port, "--protocol", protocol.name, "--baud",
                        line.baudrate, "--json")
    assert code == 0, out
    assert [(s["protocol"], s["id"], s["model"]) for s in json.loads(out)] == [
        (protocol.name, 3, models[0]), (protocol.name, 7, models[1])]


def test_setup_gives_a_factory_servo_its_id_and_rate(protocol, models):
    model = protocol.models[0]
    with SimulatedBus(protocol.name, [(1, model.name)], factory=True) as line:
        factory = line.baudrate
        new_baud = next(b for b in SETUP_BAUDS if b != factory and b in model.baudrates)
        code, out = cli("setup", line.port, "--id", 5, "--baud", new_baud, "--protocol",
                        protocol.name, "--from-baud", factory)
        assert code == 0, out
        assert f"id 1 -> 5, {factory} -> {new_baud} baud" in out
        assert [(s["id"], s["baudrate"]) for s in line.state()] == [(5, new_baud)]


def test_configure_writes_what_the_profile_needs(protocol, figure, tmp_path):
    # Servos as they come (their own limits the model's whole range), not the configured
    # figure `--sim` serves: configure has something to write on every protocol.
    path, _ = figure
    profile = load_profile(path)
    with SimulatedBus(protocol.name, {s.id: s.model for s in profile.servos}) as line:
        here = tmp_path / "figure.toml"
        here.write_text(re.sub(r'port = "[^"]*"', f'port = "{line.port}"', path.read_text()))
        code, out = cli("configure", here, "--yes")
        assert code == 0, out
        low, high = protocol.limit_registers
        for s in profile.servos:
            assert re.search(rf"servo {s.id} \({s.name}\): \d+ registers? written and read "
                             "back", out), out
            assert (line.peek(s.id, low), line.peek(s.id, high)) == s.tick_limits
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


def test_reboot_reads_every_servo_and_reboots_where_the_protocol_can(protocol, figure):
    path, _ = figure
    code, out = cli("reboot", path, "servo_1", "servo_2", "--sim")
    assert code == 0, out
    said = ("rebooted, no hardware error (torque is off)" if protocol.reboot else
            f"no hardware error ({protocol.label} servos cannot be rebooted over the bus)")
    for s in load_profile(path).servos:
        assert f"servo {s.id} ({s.name}): {said}" in out


@pytest.fixture(scope="module")
def take(figure):
    """`perform --sim --input figure8 --record --view=PORT`, and the stage's page fetched
    once the run ended (the stage stays up until the command's process ends: here it is
    stopped then): (exit status, output, recording, page status, page text)."""
    path, keys = figure
    record = path.parent / "take.jsonl"
    stages = set(multiprocessing.active_children())
    code, out = cli("perform", path, keys, "--sim", "--input", "figure8", "--duration", "0.6",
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


def test_teach_captures_the_pose_given_by_hand(figure, tmp_path):
    path, _ = figure
    profile = load_profile(path)
    keys, socket = tmp_path / "taught.json", tmp_path / "sim.sock"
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
            with SimControl(socket) as control:
                for s in profile.servos:
                    control.move(s.id, round(s.angle_to_ticks(posed[s.name])))
            os.write(write_fd, b"a taught\nq\n")
        except BaseException as exc:  # said by the test, below
            failed.append(exc)
        finally:
            os.close(write_fd)

    hand = threading.Thread(target=by_hand, daemon=True)
    hand.start()
    with os.fdopen(read_fd) as stdin:
        code, text = cli("teach", path, keys, "--sim", "--control", socket, "--input",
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


def test_play_drives_the_recording_through_the_keys(take, figure):
    path, keys = figure
    _, _, record, _, _ = take
    code, out = cli("play", path, keys, record, "--sim", "--status", "plain", "--priority",
                    "normal")
    assert code == 0, out
    ticks = int(re.search(r"exit: ran its [\d.]+ s; .*?(\d+) ticks in", out).group(1))
    assert ticks >= len(read_performance(record).ticks) - 5  # the whole take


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


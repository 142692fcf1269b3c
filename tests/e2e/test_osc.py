"""`perform --input osc` on the simulator, driven from this process by an outside OSC
client (python-osc's `SimpleUDPClient`, not the project's code) over loopback UDP."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pythonosc.udp_client import SimpleUDPClient

from driver.cli import main
from spatialkey.performance import read_performance, servo_key
from tests.cli_run import Scripted
from tests.driver.input.test_osc import free_port, fuzz_datagrams
from tests.e2e.conftest import FIGURE, POSES, ROOT, keyset

pytestmark = pytest.mark.slow


def layer_files(tmp_path, profile):
    """body.json (every joint but the jaw) and jaw.json: two layers, two names."""
    joints = [j.name for j in profile.joints]
    paths = []
    for name, covered in (("body", [j for j in joints if j != "jaw"]), ("jaw", ["jaw"])):
        path = tmp_path / f"{name}.json"
        keyset(profile, covered).save(path)
        paths.append(str(path))
    return paths


def ticks_so_far(record) -> list[dict]:
    """The tick lines of a recording being written (a line cut short is left out)."""
    if not record.exists():
        return []
    out = []
    for line in record.read_text().splitlines()[1:]:
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            break
        if "goals" in row:
            out.append(row)
    return out


def until(what, send, timeout_s: float = 90.0, process=None):
    """Send (`send()`) every 50 ms until `what()` is true; its last value."""
    end = time.monotonic() + timeout_s
    while True:
        got = what()
        if got:
            return got
        if isinstance(process, Scripted):
            assert process.code is None, f"it ended: {process.finish()}"
        else:
            assert process is None or process.poll() is None, process.communicate()
        assert time.monotonic() < end, "timed out"
        send()
        time.sleep(0.05)


def perform(tmp_path, keys, port, *extra):
    return subprocess.Popen(
        [sys.executable, "-m", "driver.cli", "perform", str(FIGURE), *keys, "--sim",
         *extra, "--record", str(tmp_path / "take.jsonl"), "--status", "off"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_an_outside_client_moves_the_figure_a_layer_and_stops_it(tmp_path):
    from driver.profile import load_profile

    profile = load_profile(FIGURE)
    keys = layer_files(tmp_path, profile)
    port = free_port()
    record = tmp_path / "take.jsonl"
    # In this process: nothing here is about the process (its output and status are
    # Scripted's as a child's would be).
    with Scripted("perform", FIGURE, *keys, "--sim", "--input", f"osc:{port}", "--input",
                  f"osc:{port}", "--record", record, "--status", "off") as run:
        client = SimpleUDPClient("127.0.0.1", port)
        body, jaw = [0.6, 0.3, -0.2], [0.75, 0.0, 0.1]  # jaw: by its "right" key, 30°

        def at(layer, cursor):
            ticks = ticks_so_far(record)
            return ticks and np.allclose(ticks[-1]["layer_cursors"][layer], cursor) and ticks

        ticks = until(lambda: at(0, body),
                      lambda: client.send_message("/spatialkey/cursor", body), process=run)
        first = ticks[0]
        ticks = until(lambda: at(1, jaw),
                      lambda: client.send_message("/spatialkey/jaw/cursor", jaw), process=run)
        assert np.allclose(ticks[-1]["layer_cursors"][0], body)  # the body stayed put
        moved = {k for k, v in ticks[-1]["goals"].items() if v != first["goals"][k]}
        jaw_key = servo_key("body", profile.servo(profile.joint("jaw").servos[0]).id)
        assert jaw_key in moved and len(moved) > 3  # the figure moved, the jaw with it
        client.send_message("/spatialkey/estop", [])
        code = run.finish()
    err = run.seen
    assert code == 1, err
    perf = read_performance(record)
    assert perf.stop["stop"] == "estop"
    assert f"e-stop pressed on OSC on udp 127.0.0.1:{port}" in perf.stop["message"]
    assert "Traceback" not in err
    assert [la.input for la in perf.header.layers] == [f"osc:{port}"] * 2
    # What OSC did is a take like any other: play re-renders it through edited keys.
    poses = dict(POSES)
    poses["right"] = (poses["right"][0], {**poses["right"][1], "jaw": 0.0})
    edited = tmp_path / "jaw_edited.json"
    keyset(profile, ["jaw"], poses=poses).save(edited)
    tracks = {}
    for name, jaw_keys in (("same", keys[1]), ("edited", str(edited))):
        csv_path = tmp_path / f"{name}.csv"
        assert main(["play", str(FIGURE), keys[0], jaw_keys, str(record),
                     "--export", str(csv_path)]) == 0
        tracks[name] = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    assert len(tracks["same"]) == len(perf.ticks)
    jaw_col = 1 + [s.name for s in profile.servos].index("jaw")
    others = [c for c in range(tracks["same"].shape[1]) if c != jaw_col]
    np.testing.assert_allclose(tracks["same"][:, others], tracks["edited"][:, others])
    assert np.max(np.abs(tracks["same"][:, jaw_col] - tracks["edited"][:, jaw_col])) > 1.0


def test_teach_captures_a_key_from_an_osc_pad(tmp_path):
    import threading

    from spatialkey import KeyframeSet

    keys = tmp_path / "taught.json"
    port = free_port()
    client = SimpleUDPClient("127.0.0.1", port)
    reached = threading.Event()

    def pad():  # the cursor, again and again, until teach shows it
        while not reached.wait(0.05):
            client.send_message("/spatialkey/cursor", [0.25, -0.5, 0.75])

    with Scripted("teach", FIGURE, keys, "--sim", "--joints", "neck,jaw", "--input",
                  f"osc:{port}") as run:
        sender = threading.Thread(target=pad, daemon=True)
        sender.start()
        try:
            run.until("(+0.250, -0.500, +0.750)")
        finally:
            reached.set()
            sender.join(timeout=5)
        client.send_message("/spatialkey/action/set_key", 1.0)  # the pad's press
        run.until("captured ")
        run.send("q")
        code = run.finish()
    lines = run.seen.splitlines()
    assert code == 0, run.seen
    captured = next(line for line in lines if line.startswith("captured"))
    assert captured.strip().endswith("at (+0.250, -0.500, +0.750)")
    taught = KeyframeSet.load(keys)
    assert len(taught.keys) == 1
    assert taught.keys[0].cursor.tolist() == [0.25, -0.5, 0.75]


def test_ten_thousand_malformed_datagrams_move_no_servo_past_its_limits(tmp_path):
    from driver.profile import load_profile

    profile = load_profile(FIGURE)
    keys = [str(ROOT / "spatialkey" / "examples" / "figure_keys.json")]
    port = free_port()
    record = tmp_path / "take.jsonl"
    fuzz = list(fuzz_datagrams(10_000))  # made before the run: its seconds are the sends'
    # The run outlasts the ~2 s the sends take, with room for a busy machine.
    run = perform(tmp_path, keys, port, "--input", f"osc:{port}", "--duration", "5",
                  "--rate", "200")
    try:
        until(lambda: len(ticks_so_far(record)) > 5, lambda: None, process=run)
        started = time.monotonic()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
            for i, data in enumerate(fuzz):
                out.sendto(data, ("127.0.0.1", port))
                if i % 50 == 49:  # 5000 a second: no kernel buffer overflows; paced by
                    # the clock, so sleeps a busy machine stretches do not add up
                    time.sleep(max(0.0, started + (i + 1) / 5000 - time.monotonic()))
        assert time.monotonic() - started < 4.5, "the fuzz outlasted the run"
        out, err = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    assert run.returncode == 0, err
    assert "Traceback" not in err
    assert "dropped a datagram that is no OSC message or bundle" in err  # reported once
    assert err.count("that is no OSC message or bundle") == 1  # once; the close counts them
    perf = read_performance(record)
    assert perf.stop["stop"] == "exit"
    limits = {servo_key(s.bus, s.id): s.tick_limits for s in profile.servos}
    goals = perf.goal_ticks()
    for i, key in enumerate(perf.header.servos):
        lo, hi = limits[key]
        assert lo <= goals[:, i].min() and goals[:, i].max() <= hi, key
    cursors = perf.cursor_path()
    assert np.all(np.isfinite(cursors)) and np.all(np.abs(cursors) <= 1.0)
    assert np.ptp(cursors, axis=0).max() > 0.1  # the fuzz's valid messages moved it

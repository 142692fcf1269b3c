"""`perform --osc-out`, `play --osc-out` and `show --osc-out` on the simulator: a show
controller (python-osc's client and server, not the project's code) drives the figure over
OSC, records a take with the record action, stops it with the e-stop, runs a cue list from
GO, and hears the figure come back."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from pythonosc.udp_client import SimpleUDPClient

from driver.profile import load_profile
from spatialkey.performance import read_performance
from tests.cli_run import Scripted, run_cli
from tests.driver.input.test_osc import free_port
from tests.driver.test_osc_out import osc_receiver
from tests.e2e.conftest import FIGURE, ROOT
from tests.e2e.test_show import show_file, until
from tests.e2e.test_show import takes as show_takes  # noqa: F401 (a fixture)

pytestmark = pytest.mark.slow
KEYS = str(ROOT / "spatialkey" / "examples" / "figure_keys.json")


def wait_for(got: list, found, timeout_s: float = 60.0):
    """Until `found(address, args)` holds for something the server got; that message."""
    end = time.monotonic() + timeout_s
    while True:
        for _, address, args in list(got):
            if found(address, args):
                return address, args
        if time.monotonic() > end:
            raise TimeoutError(f"not received in {timeout_s} s")
        time.sleep(0.02)


def received(got: list, address: str) -> list[tuple]:
    return [args for _, a, args in sorted(got, key=lambda g: g[0]) if a == address]


def until_every_frame(got: list, timeout_s: float = 10.0) -> None:
    """Until the server's threads (one a datagram) have handled the last frame of every
    servo: each servo's count the same (else, after `timeout_s`, as they are)."""
    names = [f"/spatialkey/joint/{spec.name}" for spec in load_profile(FIGURE).servos]
    end = time.monotonic() + timeout_s
    while len({sum(a == name for _, a, _ in list(got)) for name in names}) > 1:
        if time.monotonic() > end:
            return  # check_joints says which
        time.sleep(0.02)


def check_joints(got: list, duration_s: float, rate_hz: float) -> None:
    """Every servo's angle came, inside its limits, at no more than `rate_hz` frames a
    second over the run."""
    profile = load_profile(FIGURE)
    counts = set()
    for spec in profile.servos:
        angles = np.array(received(got, f"/spatialkey/joint/{spec.name}"))[:, 0]
        assert np.all(angles >= spec.min_deg - 1e-3) and np.all(angles <= spec.max_deg + 1e-3)
        counts.add(len(angles))
    assert len(counts) == 1  # each frame has every servo
    frames = counts.pop()
    # One a period from the first tick, and the last at the stop (play: a tick past its
    # recording's end, maybe).
    assert 5 <= frames <= duration_s * rate_hz + 3, (frames, duration_s)


def test_a_show_controller_drives_records_stops_and_hears_the_figure(tmp_path):
    port, record, takes = free_port(), tmp_path / "run.jsonl", tmp_path / "take"
    client = SimpleUDPClient("127.0.0.1", port)
    failed: list[BaseException] = []
    with osc_receiver() as (out_port, got):
        def controller():
            try:
                wait_for(got, lambda a, args: a == "/spatialkey/state" and args == ("running",))
                wait_for(got, lambda a, args: a == "/spatialkey/cursor")  # frames coming
                client.send_message("/spatialkey/cursor", [0.6, 0.3, -0.2])
                wait_for(got, lambda a, args: a == "/spatialkey/cursor"
                         and np.allclose(args, [0.6, 0.3, -0.2], atol=1e-6))
                client.send_message("/spatialkey/action/record", [])
                wait_for(got, lambda a, args: a == "/spatialkey/take" and args == (1,))
                time.sleep(0.3)
                client.send_message("/spatialkey/action/record", [])
                wait_for(got, lambda a, args: a == "/spatialkey/take" and args == (0,))
            except BaseException as exc:
                failed.append(exc)
            finally:
                client.send_message("/spatialkey/estop", [])

        thread = threading.Thread(target=controller, daemon=True)
        thread.start()
        ran = run_cli("perform", str(FIGURE), KEYS, "--sim", "--input", f"osc:{port}",
                      "--osc-out", str(out_port), "--record", str(record), "--takes",
                      str(takes), "--duration", "120", "--status", "off")
        thread.join(timeout=60)
        wait_for(got, lambda a, args: a == "/spatialkey/state" and args != ("running",))
        until_every_frame(got)  # the last datagrams, handled by the server's threads
    assert not failed, failed
    assert ran.returncode == 1, ran.stderr
    assert "Traceback" not in ran.stderr
    perf = read_performance(record)
    assert perf.stop["stop"] == "estop"
    assert received(got, "/spatialkey/state") == [("running",), ("estop",)]
    assert received(got, "/spatialkey/take") == [(1,), (0,)]
    assert (tmp_path / "take-1.jsonl").exists()
    check_joints(got, perf.ticks[-1].t, 50.0)

    # The run played back through the same keys sends the figure the same way, at a
    # lower rate if asked.
    with osc_receiver() as (out_port, got):
        played = run_cli("play", str(FIGURE), KEYS, str(record), "--sim", "--osc-out",
                         f"127.0.0.1:{out_port}", "--osc-out-rate", "20", "--status", "off")
        wait_for(got, lambda a, args: a == "/spatialkey/state" and args != ("running",))
        until_every_frame(got)
    assert played.returncode == 0, played.stderr
    assert received(got, "/spatialkey/state") == [("running",), ("stopped",)]
    check_joints(got, perf.ticks[-1].t, 20.0)
    assert received(got, "/spatialkey/take") == []  # play records no takes


def until_frames(got: list, addresses: list[str], n: int, timeout_s: float = 60.0) -> None:
    """Until the server got at least `n` messages on each of `addresses`."""
    end = time.monotonic() + timeout_s
    while min(sum(a == address for _, a, _ in list(got)) for address in addresses) < n:
        if time.monotonic() > end:
            raise TimeoutError(f"not {n} of each of {addresses} in {timeout_s} s")
        time.sleep(0.02)


def test_teach_sends_the_figure_as_it_is_posed(tmp_path):
    from tests.cli_run import Scripted

    profile = load_profile(FIGURE)
    with osc_receiver() as (out_port, got):
        with Scripted("teach", FIGURE, tmp_path / "taught.json", "--sim", "--joints", "neck",
                      "--input", "figure8", "--osc-out", str(out_port)) as run:
            run.until("capture")  # the help: teach is running
            names = [f"/spatialkey/joint/{spec.name}" for spec in profile.servos]
            until_frames(got, names, 5)  # some frames of every servo
            run.send("q")
            code = run.finish()
        wait_for(got, lambda a, args: a == "/spatialkey/state" and args != ("running",))
        time.sleep(0.2)
    assert code == 0, run.seen
    assert received(got, "/spatialkey/state") == [("running",), ("stopped",)]
    # The present angles, read from the simulated servos: the figure stands at its zero.
    for spec in profile.servos:
        angles = np.array(received(got, f"/spatialkey/joint/{spec.name}"))[:, 0]
        assert len(angles) >= 5 and np.allclose(angles, 0.0, atol=1.0), spec.name
    cursors = np.array(received(got, "/spatialkey/cursor"))
    assert np.ptp(cursors[:, 0]) > 0  # the figure-eight moved the cursor


def test_a_show_sends_the_figure_as_its_cues_play(show_takes, tmp_path):  # noqa: F811
    path, log, port = show_file(show_takes, tmp_path), tmp_path / "log.jsonl", free_port()
    client = SimpleUDPClient("127.0.0.1", port)
    with osc_receiver() as (out_port, got):
        with Scripted("show", path, "--sim", "--input", f"osc:{port}", "--record", log,
                      "--osc-out", str(out_port), "--status", "off",
                      "--priority", "normal") as run:
            wait_for(got, lambda a, args: a == "/spatialkey/state" and args == ("running",))
            client.send_message("/spatialkey/action/go", [])
            until(log, ("end", "cue 1 'hello'"))
            client.send_message("/spatialkey/action/stop", [])
            code = run.finish()
        wait_for(got, lambda a, args: a == "/spatialkey/state" and args != ("running",))
        until_every_frame(got)
    assert code == 0, run.seen
    assert received(got, "/spatialkey/state") == [("running",), ("stopped",)]
    pans = np.array(received(got, "/spatialkey/joint/neck_pan"))[:, 0]
    assert len(pans) >= 20 and np.ptp(pans) > 5  # the figure-eight's cue moved the head
    # The cue as it plays, then none: what a desk following the show keys its looks on.
    assert received(got, "/spatialkey/cue") == [(1, "hello"), (0, "")]

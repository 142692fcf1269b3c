"""`perform --zenoh` in this process on the simulator, watched by a Zenoh peer of the test's
own over loopback: what it warns about, what it publishes, the e-stops it takes."""

from __future__ import annotations

import json
import threading
import time

import pytest

from tests.cli_run import run_cli
from tests.driver.zenoh.loopback import config_file, free_port, session
from tests.e2e.conftest import ROOT

FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"

pytestmark = pytest.mark.slow  # each runs perform or play on the simulator


def test_perform_warns_of_a_listener_off_loopback_without_tls_or_password(tmp_path):
    # An address of no host here (TEST-NET-1): the listen fails, nothing is ever sent.
    path = tmp_path / "exposed.json5"
    path.write_text('{mode: "peer", listen: {endpoints: ["tcp/192.0.2.1:7447"], '
                    'exit_on_failure: true}, scouting: {multicast: {enabled: false}}}')
    out = run_cli("perform", FIGURE, KEYS, "--sim", "--input", "figure8", "--duration", "0.2",
                  "--status", "off", "--zenoh", path)
    assert out.returncode == 1
    assert ("spatialkey perform: warning: Zenoh listens on tcp/192.0.2.1:7447 with neither "
            "TLS nor a user and password") in out.stderr
    assert f"spatialkey perform: error: {path}: cannot open a Zenoh session" in out.stderr
    assert "Traceback" not in out.stderr


class Heard:
    """Every sample under spatialkey/** a peer of the test's own hears, decoded."""

    def __init__(self, peer):
        self.samples: list[tuple[str, dict]] = []
        self.first_joints = threading.Event()
        self._sub = peer.declare_subscriber("spatialkey/**", self._on)

    def _on(self, sample) -> None:
        key = str(sample.key_expr)
        self.samples.append((key, json.loads(sample.payload.to_bytes())))
        if key.endswith("/joints"):
            self.first_joints.set()

    def until_stopped(self, timeout_s: float = 10.0) -> None:
        """Until the run's stop event and last status (published after its last joints)
        have come."""
        end = time.monotonic() + timeout_s
        while not (any(p["state"] == "stopped" for p in self.on("status"))
                   and any(p["event"] == "stop" for p in self.on("events"))):
            assert time.monotonic() < end, (
                f"no stopped status and stop event heard in {timeout_s:g} s: states "
                f"{[p['state'] for p in self.on('status')]}, events "
                f"{[p['event'] for p in self.on('events')]}, {len(self.on('joints'))} joints")
            time.sleep(0.02)

    def on(self, suffix: str) -> list[dict]:
        return [p for k, p in self.samples if k == f"spatialkey/dxl_figure/{suffix}"]


def test_perform_publishes_joints_status_and_events(tmp_path):
    hub = free_port()
    peer = session(hub)
    try:
        heard = Heard(peer)
        path = config_file(tmp_path, "figure", None, (hub,))
        out = run_cli("perform", FIGURE, KEYS, "--sim", "--input", "figure8", "--duration",
                      "1.5", "--rate", "100", "--status", "off", "--zenoh", path)
        heard.until_stopped()  # the last samples on their way
    finally:
        peer.close()
    assert out.returncode == 0, out.stderr
    assert "warning" not in out.stderr
    joints, status, events = heard.on("joints"), heard.on("status"), heard.on("events")
    assert len(joints) > 50  # ~150 ticks; a busy machine may drop a few
    last = joints[-1]
    assert set(last["joints"]) >= {"neck", "jaw"} and len(last["cursors"]) == 1
    assert all(len(v) in (1, 2, 3) for v in last["joints"].values())
    assert len(last["goal"]) == 9 and all(":" in k for k in last["goal"])
    assert any(j["present"] for j in joints)
    cursors = [j["cursors"][0] for j in joints]
    assert max(c[0] for c in cursors) - min(c[0] for c in cursors) > 0.1  # it moved
    assert status[0]["state"] == "running" and status[-1]["state"] == "stopped"
    assert status[-1]["stop"] == "exit" and status[-1]["inputs"] == ["figure8"]
    assert events[-1]["event"] == "stop" and events[-1]["stop"] == "exit"


def test_perform_publishes_the_joints_at_a_set_lower_rate(tmp_path):
    hub = free_port()
    peer = session(hub)
    try:
        heard = Heard(peer)
        path = config_file(tmp_path, "figure", None, (hub,))
        out = run_cli("perform", FIGURE, KEYS, "--sim", "--input", "figure8", "--duration",
                      "1.5", "--rate", "100", "--status", "off", "--zenoh", path,
                      "--zenoh-rate", "10")
        heard.until_stopped()
    finally:
        peer.close()
    assert out.returncode == 0, out.stderr
    assert 5 <= len(heard.on("joints")) <= 17


def estop_once_running(peer, heard: Heard, key: str) -> None:
    """On a thread: put an e-stop on `key` once the figure's first joints are heard."""
    def put():
        if heard.first_joints.wait(120):
            peer.put(key, b"{}")
    threading.Thread(target=put, daemon=True).start()


def test_an_estop_from_any_host_stops_a_run_whatever_its_input(tmp_path):
    hub = free_port()
    peer = session(hub)
    try:
        heard = Heard(peer)
        estop_once_running(peer, heard, "spatialkey/estop")
        path = config_file(tmp_path, "figure", None, (hub,))
        out = run_cli("perform", FIGURE, KEYS, "--sim", "--input", "figure8", "--status",
                      "off", "--zenoh", path, "--duration", "60")
    finally:
        peer.close()
    assert out.returncode == 1, out.stderr
    assert "estop: e-stop pressed on Zenoh spatialkey/estop" in out.stderr
    assert "Traceback" not in out.stderr


def test_play_publishes_the_take_and_takes_estops(tmp_path):
    from driver.profile import load_profile
    from spatialkey import KeyframeSet
    from tests.e2e.test_export_player import wave, write_take

    # A 3 s take written as perform would record it (no need to perform it in real time).
    record = write_take(tmp_path / "take.jsonl", load_profile(FIGURE), KEYS,
                        KeyframeSet.load(KEYS), 3.0, wave(2.0, 3.0, 1.0))
    hub = free_port()
    peer = session(hub)
    try:
        heard = Heard(peer)
        estop_once_running(peer, heard, "spatialkey/dxl_figure/estop")
        out = run_cli("play", FIGURE, KEYS, record, "--sim", "--status", "off", "--zenoh",
                      config_file(tmp_path, "figure", None, (hub,)))
        heard.until_stopped()  # the last status on its way
    finally:
        peer.close()
    assert out.returncode == 1, out.stderr
    assert "estop: e-stop pressed on Zenoh spatialkey/dxl_figure/estop" in out.stderr
    status = heard.on("status")
    assert status[-1]["stop"] == "estop" and status[-1]["inputs"][0].startswith("recording:")

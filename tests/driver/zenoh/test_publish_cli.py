"""`spatialkey input publish` and `spatialkey status --zenoh` in this process, against a
Zenoh peer of the test's own over loopback."""

from __future__ import annotations

import json
import threading
import time

from driver.hosts.listing import listen, render
from driver.zenoh import hosts
from tests.cli_run import run_cli
from tests.driver.zenoh.loopback import config_file, free_port, heard, session


def test_input_publish_sends_the_cursor_each_poll_its_actions_and_its_liveliness(tmp_path):
    script = tmp_path / "path.csv"
    # button 1 is set_key for a script
    script.write_text("t,x,y,z,buttons\n0,0,0,0,0\n0.3,0.5,0.25,-0.5,0\n0.35,0.5,0.25,-0.5,1\n"
                      "0.4,0.5,0.25,-0.5,0\n0.8,0.5,0.25,-0.5,0\n")
    hub = free_port()
    peer = session(hub)
    got: list[tuple[str, dict]] = []
    alive: list[str] = []
    try:
        peer.declare_subscriber("spatialkey/**", lambda s: got.append(
            (str(s.key_expr), json.loads(s.payload.to_bytes()))))
        peer.liveliness().declare_subscriber(
            "spatialkey/fig/inputs/*", lambda s: alive.append(str(s.kind)), history=True)
        path = config_file(tmp_path, "performer", None, (hub,))
        out = run_cli("input", "publish", f"script:{script}", "--figure", "fig", "--zenoh",
                      path, "--rate", "50")
        # Its session's end comes after its last sample.
        heard(lambda: alive and alive[-1].endswith("DELETE"), what_for="the publisher's end")
    finally:
        peer.close()
    assert out.returncode == 0, out.stderr
    assert "publishing script" in out.stderr and "as spatialkey/fig/cursor at 50 Hz" in out.stderr
    assert "end of input" in out.stderr
    cursors = [p for k, p in got if k == "spatialkey/fig/cursor"]
    assert len(cursors) > 20  # ~40 in 0.8 s at 50 Hz, moving or not
    assert cursors[-1]["cursor"] == [0.5, 0.25, -0.5]
    assert [p["seq"] for p in cursors] == sorted(p["seq"] for p in cursors)
    assert [k for k, _ in got if "/action/" in k] == ["spatialkey/fig/action/set_key"]
    assert alive[0].endswith("PUT") and alive[-1].endswith("DELETE")


def test_the_input_s_estop_stops_the_figure_or_every_figure(tmp_path):
    script = tmp_path / "stop.csv"  # button 10: a script's e-stop
    script.write_text("t,x,y,z,buttons\n0,0,0,0,0\n0.2,0,0,0,0\n0.25,0,0,0,512\n5,0,0,0,512\n")
    hub = free_port()
    peer = session(hub)
    got: list[str] = []
    try:
        peer.declare_subscriber("spatialkey/**", lambda s: got.append(str(s.key_expr)))
        path = config_file(tmp_path, "performer", None, (hub,))
        for extra in ((), ("--estop-all",)):
            out = run_cli("input", "publish", f"script:{script}", "--figure", "fig",
                          "--zenoh", path, *extra)
            assert out.returncode == 0, out.stderr
            assert "spatialkey input: estop:" in out.stderr and "1 e-stop(s) sent" in out.stderr
        heard(lambda: sum(k.endswith("estop") for k in got) >= 2, what_for="both e-stops")
    finally:
        peer.close()
    assert [k for k in got if k.endswith("estop")] == ["spatialkey/fig/estop", "spatialkey/estop"]


def test_status_lists_the_figures_it_hears(tmp_path):
    hub = free_port()
    peer = session(hub)
    stop = threading.Event()

    def figure():
        while not stop.is_set():
            for name, state in (("head", "running"), ("arm", "stopped")):
                peer.put(f"spatialkey/{name}/status", json.dumps(
                    {"figure": name, "state": state, "host": "ab" * 16, "time": time.time(),
                     "t_s": 12.5, "rate_hz": 100, "layers": ["body", "jaw"],
                     **({"stop": "estop", "message": "e-stop pressed"} if state == "stopped"
                        else {})}))
            stop.wait(0.1)
    thread = threading.Thread(target=figure, daemon=True)
    thread.start()
    try:
        path = config_file(tmp_path, "status", None, (hub,))
        out = run_cli("status", "--zenoh", path, "--wait", "1.0")
        with hosts.open_host(path) as host:
            heard = listen(host, 1.0)
    finally:
        stop.set()
        thread.join()
        peer.close()
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].split() == ["FIGURE", "STATE", "HOST", "RATE", "LAYERS", "TIME", "OFFSET",
                                "STOP"]
    assert lines[1].split()[:6] == ["arm", "stopped", "abababab", "100", "Hz", "body,jaw"]
    assert "estop: e-stop pressed" in lines[1] and lines[2].startswith("head")
    assert [h.figure for h in heard] == ["arm", "head"]
    assert all(abs(h.offset_s) < 1.0 for h in heard)  # one machine: one clock
    assert render([]).startswith("no figure heard")


def test_status_needs_zenoh():
    out = run_cli("status")
    assert out.returncode == 1 and "give --zenoh" in out.stderr

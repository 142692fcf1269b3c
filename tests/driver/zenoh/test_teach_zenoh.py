"""`teach --zenoh` on the simulator, driven and watched by a Zenoh peer of the test's own
over loopback: its cursor and capture from Zenoh, the figure published, an e-stop."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from spatialkey import KeyframeSet
from tests.cli_run import Scripted
from tests.driver.zenoh.loopback import config_file, free_port, session
from tests.driver.zenoh.test_perform_zenoh import FIGURE, Heard
from tests.sim.helpers import wait_for

pytestmark = pytest.mark.slow  # teach on the simulator

TARGET = [0.25, -0.15, 0.1]


def test_teach_captures_from_zenoh_publishes_the_figure_and_ends_on_an_estop(tmp_path):
    hub = free_port()
    peer = session(hub)
    keys = tmp_path / "taught.json"
    done = threading.Event()
    try:
        heard = Heard(peer)
        path = config_file(tmp_path, "figure", None, (hub,))
        with Scripted("teach", FIGURE, keys, "--sim", "--joints", "neck", "--input", "zenoh",
                      "--zenoh", path, "--zenoh-rate", "20") as run:
            run.until("capture")  # the help: teach is running
            assert heard.first_joints.wait(60), run.seen

            def performer():  # a remote input: its cursor, every 20 ms
                while not done.is_set():
                    peer.put("spatialkey/dxl_figure/cursor", f'{{"cursor": {TARGET}}}')
                    time.sleep(0.02)
            threading.Thread(target=performer, daemon=True).start()
            assert wait_for(lambda: np.allclose(heard.on("joints")[-1]["cursors"][0], TARGET,
                                                atol=1e-6), timeout_s=30), run.seen
            peer.put("spatialkey/dxl_figure/action/set_key", "{}")
            run.until("captured key1")
            time.sleep(0.4)  # some frames more, at 20 a second
            peer.put("spatialkey/estop", "{}")
            run.until("teach: estop")
            code = run.finish()
        # The last samples on their way: the stop event and the stopped status end the run.
        assert wait_for(lambda: any(e["event"] == "stop" for e in heard.on("events"))
                        and any(p["state"] == "stopped" for p in heard.on("status")),
                        timeout_s=15), run.seen
    finally:
        done.set()
        peer.close()
    assert code == 0, run.seen
    assert "teach: estop; torque hold" in run.seen  # dxl_figure: on_fault = "hold"
    assert "Traceback" not in run.seen
    taught = KeyframeSet.load(keys)
    assert taught.names == ("key1",) and np.allclose(taught.get("key1").cursor, TARGET)
    # The joints as read: the figure stands at its zero; the cursor the performer's.
    joints = heard.on("joints")
    assert len(joints) >= 5 and len(joints[-1]["present"]) == 9
    assert all(abs(a) < 1.0 for j in joints for angles in j["joints"].values() for a in angles)
    events = heard.on("events")
    edits = [e for e in events if e["event"] == "key"]
    assert [(e["edit"], e["key"], e["keys"]) for e in edits] == [("capture", "key1", ["key1"])]
    assert {"event": "action", "action": "set_key"}.items() <= next(
        e for e in events if e["event"] == "action").items()
    assert events[-1]["event"] == "stop" and events[-1]["stop"] == "estop"
    status = heard.on("status")
    assert status[0]["state"] == "teaching" and status[0]["inputs"] == ["zenoh"]
    assert status[-1]["state"] == "stopped" and status[-1]["stop"] == "estop"
    assert status[-1]["keys"] == ["key1"] and status[-1]["taught"] == ["neck"]

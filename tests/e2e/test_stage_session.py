"""The stage beside a real run on the simulator, no browser: what the loop publishes is
what the servos reported, and the page's teach commands edit keys as the keyboard does."""

from __future__ import annotations

import time
import urllib.request

import numpy as np

from driver.input import open_source
from driver.live import Layer, LiveLoop
from driver.session import input_config
from driver.stage import _TeachStage
from driver.stage.process import LoopPublisher, StageProcess
from driver.stage.slot import STOPPED
from driver.teach import TeachSession
from spatialkey import KeyframeSet
from tests.e2e.conftest import POSES, figure_profile, keyset, rig_bus, start_sim


def test_the_slot_holds_what_the_servos_reported(tmp_path):
    profile = figure_profile(tmp_path, stall_timeout_ms=5000)
    keys = keyset(profile)
    keys.save(tmp_path / "keys.json")
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus, \
            StageProcess(profile, [("keys", tmp_path / "keys.json")], mode="perform") as stage:
        with urllib.request.urlopen(stage.url, timeout=30) as page:  # the client is served
            assert page.status == 200 and b"<html" in page.read(2000).lower()
        source = open_source("figure8", input_config(profile, [keys]), time.monotonic)
        loop = LiveLoop(profile, bus, [Layer("keys", keys, "keys.json", source, "figure8")],
                        rate_hz=100.0, duration_s=1.5, feedback_every=2,
                        observers=[LoopPublisher(stage.slot, profile)])
        result = loop.run()
        assert result.event == "exit"
        frame = stage.slot.read(ring=True)
        assert frame.state == STOPPED and frame.note.startswith("exit: ran its 1.5 s")
        assert frame.ticks == result.ticks and frame.count == result.ticks
        for k, spec in enumerate(profile.servos):
            assert frame.servo["present"][k] == loop.feedback[spec.name].position_ticks
            assert frame.servo["temperature"][k] == loop.feedback[spec.name].temperature_c
        order = [loop.names.index(s.name) for s in profile.servos]
        assert np.array_equal(frame.servo["command"], loop.command_ticks[order])
        assert np.allclose(frame.cursors[0], loop.cursors[0])
        # The tick ring is the loop's own: the stage's timing is the panel's.
        assert np.isclose(frame.busy_s[:result.ticks].max(),
                          loop.stats._busy[:result.ticks].max())
        # torque_off at exit: the figure is drawn limp.
        assert np.all(frame.servo["torque"] == 0.0)
        assert stage.stats()["frames"] > 0  # it drew


def test_page_commands_edit_the_keys_through_the_session(tmp_path, capsys):
    profile = figure_profile(tmp_path)
    keys_path = tmp_path / "taught.json"
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus:
        session = TeachSession(profile, bus, keys_path)
        session.begin()
        with StageProcess(profile, [("taught", keys_path)], mode="teach") as stage:
            teach = _TeachStage(None, session, stage, out=None)
            cursor, angles = POSES["left"]
            for spec in profile.servos:
                sim.hand_move(spec.id, round(spec.angle_to_ticks(angles.get(spec.name, 0.0))))
            assert teach.do({"op": "capture"}, np.array(cursor)) == \
                "captured key1 at (-0.800, +0.000, +0.000)"
            assert teach.do({"op": "rename", "old": "key1", "new": "left"}, cursor) == \
                "renamed key1 to left"
            assert teach.do({"op": "move", "name": "left", "cursor": [0.1, 0.2, 0.3]},
                            cursor) == "moved left"
            assert KeyframeSet.load(keys_path).get("left").cursor.tolist() == [0.1, 0.2, 0.3]
            # The drag is undone, and the message says so.
            assert teach.do({"op": "undo"}, cursor) == \
                "undone: the move of left to (+0.100, +0.200, +0.300)"
            assert KeyframeSet.load(keys_path).get("left").cursor.tolist() == cursor
            # A drag out of the profile's cursor box is refused, as the keyboard's move is.
            refused = teach.do({"op": "move", "name": "left", "cursor": [5.0, 0.0, 0.0]}, cursor)
            assert refused.startswith("not done: cursor [5.0, 0.0, 0.0] is outside the cursor box")
            assert teach.do({"op": "delete"}, cursor) == "deleted left"
            assert KeyframeSet.load(keys_path).names == ()
        session.end("exit")


def test_view_command_drives_the_figure_from_the_page_cursor(tmp_path):
    from driver.cli.view import PageCursor
    from driver.stage.slot import Slot
    from tests.cli_run import run_cli
    from tests.e2e.conftest import ROOT

    slot = Slot(9, 2, ring=8)
    try:
        source = PageCursor(slot, (np.array([-1.0, -1, -1]), np.array([1.0, 1, 1])), layer=1)
        assert source.poll(0.0).cursor.tolist() == [0, 0, 0]  # the box's middle, undragged
        slot.put_page_cursor([0.5, 0.25, -0.5], layer=1)
        assert source.poll(0.0).cursor.tolist() == [0.5, 0.25, -0.5]
        assert slot.page_cursor(0) is None  # the other layer's handle did not move
    finally:
        slot.close()
    profile = figure_profile(tmp_path, stall_timeout_ms=5000)
    # The command in this process (what is tested is its output, not the process).
    out = run_cli("view", profile.path, ROOT / "spatialkey" / "examples" / "figure_keys.json",
                  "--sim", "--duration", "1", "--view", "0")
    assert out.returncode == 0, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("view: http://127.0.0.1:")  # the one line, first
    assert "exit: ran its 1 s" in out.stderr

"""The stage through its Python API: a slot's state in, the scene's nodes out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from driver.profile import load_profile
from driver.stage.geometry import Figure
from driver.stage.scene import COLOURS, Stage, health, shares
from driver.stage.slot import STOPPED, Slot
from spatialkey import KeyframeSet

ROOT = Path(__file__).resolve().parents[3]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"


@pytest.fixture
def stage():
    profile = load_profile(FIGURE)
    s = Stage(profile, [("figure", KeyframeSet.load(KEYS))], port=0)
    yield s
    s.stop()


@pytest.fixture
def slot():
    profile = load_profile(FIGURE)
    s = Slot(len(profile.servos), 1, ring=64)
    yield s
    s.close()


def _write(slot, profile, angles: dict, cursor, command_offset_deg: float = 0.0, **fields):
    with slot.writing():
        slot.set_tick(1.5, 150, 0)
        slot.cursors[0] = cursor
        for k, spec in enumerate(profile.servos):
            a = angles.get(spec.name, 0.0)
            slot.servo["present"][k] = spec.angle_to_ticks(a)
            slot.servo["command"][k] = spec.angle_to_ticks(a + command_offset_deg)
            slot.servo["goal_at_read"][k] = spec.angle_to_ticks(a + command_offset_deg)
            slot.servo["torque"][k] = 1.0
            slot.servo["temperature"][k] = 30.0
            slot.servo["error"][k] = 0.0
        for field, values in fields.items():
            slot.servo[field][:] = values


def test_the_figure_stands_at_the_positions_read(stage, slot):
    angles = {"l_shoulder_pitch": 60.0, "neck_pan": -25.0, "r_elbow": 45.0}
    _write(slot, stage.profile, angles, [0.0, 0.0, 0.0])
    stage.apply(slot.read())
    expected = Figure(stage.profile).pose(angles)
    got = stage.joint_positions()
    for j, name in enumerate(stage.figure.joints):
        # present ticks are whole ticks: within a tick's angle (0.088°) of the pose
        assert np.allclose(got[name], expected.positions[j], atol=1e-3), name
    assert not stage.ghost.visible  # the command is where the servos are


def test_a_command_away_from_the_present_pose_shows_the_ghost(stage, slot):
    _write(slot, stage.profile, {"l_elbow": 10.0}, [0.0, 0.0, 0.0], command_offset_deg=8.0)
    stage.apply(slot.read())
    assert stage.ghost.visible
    ghost_ends = np.asarray(stage.ghost.points)[:, 1]
    links_ends = np.asarray(stage.links.points)[:, 1]
    assert not np.allclose(ghost_ends, links_ends)


def test_keys_sit_at_their_cursors_and_show_their_shares(stage, slot):
    keys = KeyframeSet.load(KEYS)
    at = stage.key_positions()
    assert set(at) == set(keys.names)
    for key in keys.keys:
        assert np.allclose(at[key.name], stage.to_scene(0, key.cursor))
    # On a key, that key is the whole blend (RBF keys are reproduced exactly).
    key = keys.keys[2]
    _write(slot, stage.profile, {}, key.cursor)
    stage.apply(slot.read())
    labels = stage.share_labels()
    assert labels[key.name] == f"{key.name} +100%"
    assert all(labels[k.name] == f"{k.name} +0%" for k in keys.keys if k is not key)
    assert np.allclose(stage.cursor_nodes[0].position, stage.to_scene(0, key.cursor))


def test_shares_are_absolute_weights_that_add_up_to_one():
    s = shares([0.7, 0.5, -0.2])
    assert np.allclose(s, [0.5, 0.5 * 5 / 7, -0.2 / 1.4])
    assert np.isclose(np.abs(s).sum(), 1.0)
    assert np.allclose(shares([0.0, 0.0]), 0.0)


def test_health_order():
    assert health(0x04, 1.0, 30.0, 0.1) == "error"  # a latched error wins over all
    assert health(0.0, 0.0, 80.0, 9.0) == "off"
    assert health(0.0, 1.0, 65.0, 9.0) == "hot"
    assert health(0.0, 1.0, 30.0, -6.0) == "tracking"
    assert health(0.0, 1.0, 30.0, None) == "unread"
    assert health(0.0, 1.0, 30.0, 1.0) == "ok"


def test_each_servo_is_coloured_by_its_state(stage, slot):
    n = len(stage.profile.servos)
    error = np.zeros(n)
    error[0] = 0x04  # neck_pan: overheating latched (Dynamixel bit 2)
    torque = np.ones(n)
    torque[2] = 0.0  # jaw limp
    _write(slot, stage.profile, {}, [0, 0, 0], error=error, torque=torque)
    with slot.writing():
        slot.set_note("fault: bus 'body' servo 1 reported overheating", stopped=True)
    frame = slot.read()
    assert frame.state == STOPPED
    stage.apply(frame)
    colours = np.asarray(stage.axes.colors)
    at = {s: colours[i, 0].tolist() for i, s in enumerate(stage._axis_servo)}
    assert at["neck_pan"] == list(COLOURS["error"])
    assert at["jaw"] == list(COLOURS["off"])
    assert at["l_elbow"] == list(COLOURS["ok"])
    assert "Overheating" in stage.servo_html.content or "overheat" in stage.servo_html.content
    assert "fault: bus 'body' servo 1" in stage.status_md.content


def test_a_slot_copy_is_never_half_written(slot):
    slot_reader = Slot(*slot.spec()[:3], name=slot.name)
    try:
        with slot.writing():
            slot.cursors[0] = [1, 2, 3]
            assert slot_reader.read(tries=3) is None  # mid-write: no copy
        frame = slot_reader.read()
        assert frame is not None and frame.cursors[0].tolist() == [1, 2, 3]
        slot.put_page_cursor([0.1, 0.2, 0.3])
        assert slot_reader.page_cursor().tolist() == pytest.approx([0.1, 0.2, 0.3])
    finally:
        slot_reader.close()


def test_the_timeline_scrubs_the_recording_through_the_keys():
    profile = load_profile(FIGURE)
    t_s = np.linspace(0.0, 2.0, 201)
    angles = np.zeros((len(t_s), len(profile.servos)))
    elbow = [s.name for s in profile.servos].index("l_elbow")
    angles[:, elbow] = 60.0 * t_s  # the elbow bends 0 → 120° over the take
    stage = Stage(profile, [("figure", KeyframeSet.load(KEYS))], port=0, mode="play",
                  tracks=(t_s, angles))
    try:
        assert stage.timeline.max == 2.0 and stage.follow.value
        stage.scrub(1.5)
        assert not stage.follow.value and stage.ghost.visible
        expected = Figure(profile).pose({"l_elbow": 90.0}).links(stage.figure.parents)
        assert np.allclose(stage.ghost.points, expected, atol=1e-6)
    finally:
        stage.stop()


def test_after_the_run_the_scrubbed_preview_still_plays(slot):
    # play --view keeps the stage up after the take: no new state comes from the loop,
    # so the preview playing is what makes the stage's process draw (`animating`).
    profile = load_profile(FIGURE)
    t_s = np.linspace(0.0, 2.0, 201)
    angles = np.zeros((len(t_s), len(profile.servos)))
    angles[:, [s.name for s in profile.servos].index("l_elbow")] = 60.0 * t_s
    stage = Stage(profile, [("figure", KeyframeSet.load(KEYS))], port=0, mode="play",
                  tracks=(t_s, angles))
    try:
        _write(slot, profile, {}, [0.0, 0.0, 0.0])
        slot.set_note("exit: ran its 2 s", stopped=True)
        frame = slot.read()
        stage.apply(frame, now_s=100.0)
        assert not stage.animating  # following the (ended) run: nothing moves by itself
        stage.scrub(0.5)
        stage.playing.value = True
        assert stage.animating
        stage.apply(frame, now_s=101.0)  # the preview starts from the scrubbed time
        stage.apply(frame, now_s=101.5)
        assert stage.timeline.value == pytest.approx(1.0)
        expected = Figure(profile).pose({"l_elbow": 60.0}).links(stage.figure.parents)
        assert np.allclose(stage.ghost.points, expected, atol=1e-6)
        stage.apply(frame, now_s=110.0)  # past the end: the preview stops there
        assert stage.timeline.value == 2.0 and not stage.animating
        stage.message("play: the take is over: the stage stays up")
        assert "stays up" in stage.message_md.content
    finally:
        stage.stop()


URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"><visual><geometry><box size="0.05 0.05 0.02"/></geometry></visual></link>
  <link name="upper"><visual><geometry><cylinder radius="0.01" length="0.1"/></geometry></visual>
  </link>
  <link name="lower"><visual><geometry><cylinder radius="0.01" length="0.1"/></geometry></visual>
  </link>
  <joint name="neck_pan" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.02"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="l_elbow" type="revolute"><parent link="upper"/><child link="lower"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
</robot>
"""


def test_a_profile_urdf_is_drawn_posed_by_the_servos(tmp_path):
    pytest.importorskip("yourdfpy")
    (tmp_path / "figure.urdf").write_text(URDF)
    path = tmp_path / "figure.toml"
    path.write_text(FIGURE.read_text() + '\n[figure]\nurdf = "figure.urdf"\n')
    profile = load_profile(path)
    assert profile.figure_urdf == (tmp_path / "figure.urdf").resolve()
    stage = Stage(profile, [("figure", KeyframeSet.load(KEYS))], port=0)
    slot = Slot(len(profile.servos), 1, ring=16)
    try:
        _write(slot, profile, {"neck_pan": 30.0, "l_elbow": -45.0}, [0, 0, 0])
        stage.apply(slot.read())
        got = stage.urdf_angles_deg()
        assert got["neck_pan"] == pytest.approx(30.0, abs=0.1)  # within a tick
        assert got["l_elbow"] == pytest.approx(-45.0, abs=0.1)
    finally:
        slot.close()
        stage.stop()


def test_a_missing_urdf_names_the_key(tmp_path):
    from driver.errors import ProfileError

    path = tmp_path / "figure.toml"
    path.write_text(FIGURE.read_text() + '\n[figure]\nurdf = "nope.urdf"\n')
    with pytest.raises(ProfileError, match=r"key 'figure\.urdf': no URDF file .*nope\.urdf"):
        load_profile(path)


def test_dragging_on_the_page_moves_the_cursor_and_keys():
    profile = load_profile(FIGURE)
    keys = KeyframeSet.load(KEYS)
    asked = []
    view = Stage(profile, [("figure", keys)], port=0, mode="view")
    teach = Stage(profile, [("figure", keys)], port=0, mode="teach", on_command=asked.append)
    try:
        target = np.array([0.25, -0.5, 0.5])
        view.drag_cursor(0, view.to_scene(0, target))
        assert np.allclose(view.page_cursor[0], target)
        key = keys.keys[0].name
        teach.drag_key(key, teach.to_scene(0, target))
        assert asked[-1]["op"] == "move" and asked[-1]["name"] == key
        assert np.allclose(asked[-1]["cursor"], target)
        # A drag past the box stops at its wall: the cursor stays where an input can go.
        view.drag_cursor(0, view.to_scene(0, [9.0, 0.0, 0.0]))
        assert view.page_cursor[0][0] == pytest.approx(view.boxes[0][1][0])
    finally:
        view.stop()
        teach.stop()


def test_in_teach_the_ghost_is_the_keys_blend_at_the_cursor(slot):
    from driver.tickmath import TickMath

    profile = load_profile(FIGURE)
    keys = KeyframeSet.load(KEYS)
    stage = Stage(profile, [("figure", keys)], port=0, mode="teach")
    try:
        key = keys.keys[1]
        _write(slot, profile, {}, key.cursor)
        stage.apply(slot.read())
        assert stage.ghost.visible
        angles = TickMath(profile, [keys]).angles_deg(key.cursor, np.zeros(len(profile.servos)))
        expected = Figure(profile).pose(dict(zip(stage.servo_names, angles, strict=True)))
        assert np.allclose(stage.ghost.points, expected.links(stage.figure.parents))
        # A key moved away (a drag on the page): the blend at the cursor changes at once.
        stage.keys_changed(0, keys.move(key.name, [0.9, 0.9, 0.9]))
        stage.apply(slot.read())
        assert not np.allclose(stage.ghost.points, expected.links(stage.figure.parents))
    finally:
        stage.stop()


def test_while_a_key_is_dragged_the_figure_re_blends_live(slot):
    from driver.tickmath import TickMath

    profile = load_profile(FIGURE)
    keys = KeyframeSet.load(KEYS)
    stage = Stage(profile, [("figure", keys)], port=0, mode="teach")
    try:
        key = keys.keys[1]
        _write(slot, profile, {}, key.cursor)
        stage.apply(slot.read())
        still = np.array(stage.ghost.points)
        point = stage.to_scene(0, [0.9, 0.9, 0.9])
        stage.preview_key(key.name, point)  # mid-drag: nothing sent to the session yet
        assert np.allclose(stage.key_positions()[key.name], point)
        stage.apply(slot.read())
        moved = keys.move(key.name, stage.to_cursor(0, point))
        angles = TickMath(profile, [moved]).angles_deg(key.cursor, np.zeros(len(profile.servos)))
        expected = Figure(profile).pose(dict(zip(stage.servo_names, angles, strict=True)))
        assert np.allclose(stage.ghost.points, expected.links(stage.figure.parents))
        assert not np.allclose(stage.ghost.points, still)
        assert stage.layers[0][1] is keys  # the key itself moves when the drag lets go
    finally:
        stage.stop()


def test_the_servo_table_has_the_terminal_panels_columns(stage, slot):
    angles = {"neck_pan": 10.0}
    _write(slot, stage.profile, angles, [0.0, 0.0, 0.0], command_offset_deg=2.0,
           load=[12.0] * len(stage.profile.servos))
    stage.apply(slot.read())
    table = stage.servo_html.content
    for head in ("goal °", "present °", "err °", "load %", "°C"):
        assert head in table
    # neck_pan: goal 12, present 10 (within a tick), err +2.00, load +12 %, 30 °C
    row = table.split("neck_pan")[1].split("</tr>")[0]
    assert "+12.0" in row and "+10.0" in row and "+2.0" in row and "+12<" in row


def test_the_scene_is_light_for_a_software_rasteriser(stage):
    # Screen-space lines are drawn in one pass (world-unit ones twice: core + fringe), and
    # the markers are low-poly spheres with no shadow passes: what the bench's stage
    # section measured as a fifth less of the browser's CPU per frame.
    lines = [stage.links, stage.ghost, stage.axes]
    assert all(node.thickness_units == "screen" for node in lines)
    spheres = [*stage.joint_nodes.values(), *stage.key_nodes[0].values(), *stage.cursor_nodes]
    assert spheres and all(not s.cast_shadow and not s.receive_shadow for s in spheres)
    assert all(s.subdivisions <= 2 for s in spheres)
    # What the bench compares it with: viser's defaults.
    heavy = Stage(stage.profile, stage.layers, port=0, light=False)
    try:
        assert heavy.links.thickness_units == "world" and heavy.joint_nodes["neck"].cast_shadow
    finally:
        heavy.stop()


def test_the_loop_publishes_torque_as_read_back(slot):
    # The terminal panel shows a servo whose torque reads off (a brown-out reset it) as
    # "torque off"; the stage shows what the same read said, not what the run asked for.
    from types import SimpleNamespace

    from driver.bus.base import Feedback
    from driver.observers import Tick
    from driver.stage.process import LoopPublisher
    from driver.tickstats import TickStats

    profile = load_profile(FIGURE)
    names = tuple(s.name for s in profile.servos)
    stats = TickStats(0.01, window=64)
    stats.add(0.0, 0.001, True)
    first, second, last = names[0], names[1], names[-1]
    assert "jaw" not in (first, second, last)
    feedback = {n: Feedback(2048, 0.1, 31, 0, torque_on=True) for n in names[2:]}
    feedback["jaw"] = Feedback(2048, 0.0, 31, 0, torque_on=False)  # read off
    tick = Tick(names, np.zeros((1, 3)), [0], np.full(len(names), 2048.0),
                np.full(len(names), 2048.0), feedback, stats)
    tick.t_s, tick.ticks, tick.torque_on = 0.01, 1, names[1:]
    publisher = LoopPublisher(slot, profile)
    publisher.on_start(SimpleNamespace(names=names))
    publisher.on_tick(tick)
    torque = dict(zip(names, slot.read().servo["torque"], strict=True))
    assert torque["jaw"] == 0.0 and torque[last] == 1.0
    assert torque[second] == 1.0  # not read yet: on, as the run switched it on
    assert np.isnan(torque[first])  # neither read nor switched on: unknown
    stage = Stage(profile, [("figure", KeyframeSet.load(KEYS))], port=0)
    try:
        stage.apply(slot.read())
        assert stage._servo_states(slot.read(), stage._present_deg())["jaw"] == "off"
    finally:
        stage.stop()


def test_teach_click_a_joint_then_slide_moves_its_servo(slot):
    profile = load_profile(FIGURE)
    moved = []
    stage = Stage(profile, [("figure", KeyframeSet.load(KEYS))], port=0, mode="teach",
                  move_servo=lambda servo, angle: moved.append((servo, angle)))
    try:
        _write(slot, profile, {"l_elbow": 0.0}, [0.0, 0.0, 0.0])
        stage.apply(slot.read())
        stage._select_joint("l_elbow")  # what clicking the joint's sphere does
        spec = profile.servo("l_elbow")
        assert stage.servo_pick.value == "l_elbow"
        assert (stage.slider.min, stage.slider.max) == (spec.min_deg, spec.max_deg)
        assert moved == []  # showing where the servo is does not move it
        stage.slider.value = 30.0  # the builder slides
        assert moved == [("l_elbow", 30.0)]
        # The slider already at the present angle: picking the servo again changes
        # nothing, and the next slide still moves it.
        stage._select_servo("l_elbow")
        stage.slider.value = 20.0
        assert moved[-1] == ("l_elbow", 20.0)
    finally:
        stage.stop()


def test_a_publisher_shows_its_notes_on_the_page(slot):
    # A show's cue list (its runner's status line) on the stage, as on the terminal panel.
    from types import SimpleNamespace

    from driver.observers import Tick
    from driver.stage.process import NOTE_EVERY_S, LoopPublisher
    from driver.tickstats import TickStats

    profile = load_profile(FIGURE)
    names = tuple(s.name for s in profile.servos)
    stats = TickStats(0.01, window=64)
    stats.add(0.0, 0.001, True)
    tick = Tick(names, np.zeros((1, 3)), [0], np.full(len(names), 2048.0),
                np.full(len(names), 2048.0), {}, stats)
    said = iter(["cues: >1 'hello' 0.1/2.2 s · 2 'song'", "cues: >1 'hello' 0.4/2.2 s"])
    publisher = LoopPublisher(slot, profile, notes=[lambda: next(said)])
    publisher.on_start(SimpleNamespace(names=names))
    publisher.on_tick(tick)
    assert slot.read().note == "cues: >1 'hello' 0.1/2.2 s · 2 'song'"
    tick.now_s += NOTE_EVERY_S / 2  # not asked again so soon
    publisher.on_tick(tick)
    assert slot.read().note == "cues: >1 'hello' 0.1/2.2 s · 2 'song'"
    tick.now_s += NOTE_EVERY_S
    publisher.on_tick(tick)
    assert slot.read().note == "cues: >1 'hello' 0.4/2.2 s"
    stage = Stage(profile, [("figure", KeyframeSet.load(KEYS))], port=0)
    try:
        stage.apply(slot.read())
        assert "cues: >1 'hello' 0.4/2.2 s" in stage.status_md.content
    finally:
        stage.stop()

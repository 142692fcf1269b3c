"""The stage's scene and page: the figure, each layer's cursor space, health, and the
teach and play controls, on a viser server (which serves its own client from the
installed package: nothing is fetched from the network).

`Stage` is the Python API the tests drive: `apply(frame)` draws one `Frame` of the
slot; `joint_positions()`, `key_positions()` and `shares()` say what the scene holds.
It runs in the stage's own process (`driver.stage.process`), never in the loop's.

Shares: the blend is pose = Σ w_j · key_j with RBF weights w that sum to 1 but may
be negative or above 1 between keys. A person reads "how much of each key": each
marker shows |w_j| / Σ|w| as a percentage (the shares add up to 100 %), with a
minus sign where the key is subtracted, and its sphere grows with the share.

Health colours, per servo (its axis on the figure and its row on the page), in the
order they win: a latched hardware error red; torque off grey; hotter than
`HOT_C` orange; |tracking error| above `TRACKING_WARN_DEG` yellow; not read yet
light grey; else green. The numbers are the terminal panel's (`driver.status`).
"""

from __future__ import annotations

import html
import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from driver.stage.geometry import Figure
from driver.stage.slot import STOPPED, Frame

if TYPE_CHECKING:
    from driver.profile import Profile

HOT_C = 60.0
TRACKING_WARN_DEG = 5.0
#: The commanded pose is drawn as a ghost when some servo is this far from it.
GHOST_DEG = 1.0
#: How often the page's text (timing, the servo table) is rewritten.
STATUS_EVERY_S = 0.25
#: How often the keys' shares are rewritten: ten times a second is as fast as one reads.
SHARES_EVERY_S = 0.1
TRAIL = 160  # cursor samples in the trail (4 s at the stage's 40 frames a second)
COLOURS = {"error": (220, 40, 40), "off": (130, 130, 130), "hot": (240, 140, 20),
           "tracking": (230, 200, 30), "unread": (200, 200, 200), "ok": (40, 180, 80)}
FIGURE_RGB = (40, 110, 230)  # the figure's links: the e2e test looks for this colour
JOINT_RGB = (20, 60, 150)
GHOST_RGB = (150, 170, 210)
KEY_RGB = (230, 120, 30)
CURSOR_RGB = (220, 30, 120)
BACKGROUND_RGB = np.array([255.0, 255.0, 255.0])
#: Line widths in screen pixels. Screen-space lines are drawn in one pass; viser draws a
#: world-unit line twice (an opaque core, then a blended antialiasing fringe), which on
#: software WebGL (no GPU) made each frame about a fifth dearer (bench stage: 59 -> 47
#: ms of the browser's CPU per frame, 960 x 540).
LINK_PX, GHOST_PX, AXIS_PX, BOX_PX, TRAIL_PX = 6.0, 3.0, 4.0, 1.0, 2.0
#: Markers: a subdivided icosahedron of 320 faces (viser's default, 1280, costs the
#: software rasteriser for no visible gain at this size), no shadows (no light casts one).
SPHERE = {"subdivisions": 2, "cast_shadow": False, "receive_shadow": False}


def shares(weights) -> np.ndarray:
    """|w| / Σ|w|, signed like w: how much of each key the blend holds (see module doc)."""
    w = np.asarray(weights, dtype=float)
    total = float(np.sum(np.abs(w)))
    return w / total if total > 0 else np.zeros_like(w)


def health(error_bits: float, torque: float, temperature_c: float,
           tracking_deg: float | None) -> str:
    """A servo's state, a key of COLOURS (see module doc for the order)."""
    if error_bits == error_bits and error_bits:
        return "error"
    if torque == 0.0:
        return "off"
    if temperature_c == temperature_c and temperature_c >= HOT_C:
        return "hot"
    if tracking_deg is None:
        return "unread"
    if abs(tracking_deg) > TRACKING_WARN_DEG:
        return "tracking"
    return "ok"


class Stage:
    """The scene for `profile` and `layers` [(name, KeyframeSet)] on a viser server at
    `host`:`port` (0: any free port). `mode` is perform, teach, play or view; `on_command`
    takes what the page asks for (a dict, see `driver.stage.process`); `move_servo`
    (servo name, degrees) moves a servo by hand, when there is a way to (the simulator);
    `tracks` (t_s (T,), {servo: (T,) degrees}) are a recording's servo tracks for play.
    ``light=False`` draws lines and markers as viser's defaults do (world-unit lines,
    full spheres with shadows): only for `spatialkey bench --only stage` to compare."""

    def __init__(self, profile: Profile, layers: Sequence, *, host: str = "127.0.0.1",
                 port: int = 0,
                 mode: str = "perform", boxes: Sequence | None = None,
                 on_command: Callable[[dict], None] | None = None,
                 move_servo: Callable[[str, float], None] | None = None,
                 tracks=None, server=None, light: bool = True):
        import viser

        self.profile, self.mode, self.light = profile, mode, light
        self._sphere = SPHERE if light else {}
        self.layers = [(name, keys) for name, keys in layers]
        self.figure = Figure(profile)
        self.servo_names = tuple(s.name for s in profile.servos)
        self.on_command = on_command or (lambda command: None)
        self.move_servo = move_servo
        self.tables = _fault_tables(profile)
        self.server = server or viser.ViserServer(host=host, port=_free_port(host, port),
                                                  verbose=False)
        scene = self.server.scene
        scene.set_up_direction("+z")
        # Software WebGL (no GPU) is the common case on a rig's laptop or CI: no shadows,
        # no environment map, so a frame stays cheap.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.configure_environment_map(hdri=None)
        scene.add_light_ambient("/ambient", intensity=1.6)
        scene.world_axes.visible = False
        self.server.gui.configure_theme(control_width="large", show_share_button=False,
                                        show_logo=False)
        self.scale = self.figure.size()
        self.boxes = [tuple(np.asarray(b, dtype=float) for b in box) for box in
                      (boxes or [_box_of(keys) for _, keys in self.layers])]
        self.frames = 0
        self.last_frame: Frame | None = None
        self._trails = [np.full((TRAIL, 3), np.nan) for _ in self.layers]
        self._stats_s = self._text_s = self._shares_s = -math.inf
        self._axis_states = None
        self._timing = ""
        self._build_figure()
        self._build_cursor_spaces()
        self._build_gui(tracks)
        self.blend = self._blend()
        # Aimed right of the middle: the page's panel covers the right of the view.
        middle = (np.array([0.0, 0.0, 0.5 * self.scale]) + self._space_origin(0)) / 2 \
            + np.array([0.7 * self.scale, 0.0, 0.0])
        self.server.initial_camera.look_at = middle
        self.server.initial_camera.position = middle + self.scale * np.array(
            [0.4, -3.0 - 0.6 * len(self.layers), 1.2])
        self.server.initial_camera.fov = math.radians(38.0)  # the figure fills the view

    # --- building -----------------------------------------------------------------------

    def _line(self, px: float, world: float) -> dict:
        """A line's width: `px` screen pixels, or (``light=False``, viser's default, kept
        for the bench's comparison) `world` scene units."""
        return {"thickness": px, "thickness_units": "screen"} if self.light else \
            {"thickness": world}

    def _build_figure(self) -> None:
        scene = self.server.scene
        scene.add_grid("/floor", width=2 * self.scale, height=2 * self.scale,
                       cell_size=self.scale / 10, plane="xy")
        rest = self.figure.pose({})
        self.links = scene.add_line_segments("/figure/links", rest.links(self.figure.parents),
                                             FIGURE_RGB,
                                             **self._line(LINK_PX, 0.012 * self.scale / 0.3))
        self.ghost = scene.add_line_segments("/figure/ghost", rest.links(self.figure.parents),
                                             GHOST_RGB, visible=False,
                                             **self._line(GHOST_PX, 0.006 * self.scale / 0.3))
        self.axes = scene.add_line_segments(
            "/figure/servo_axes", rest.servo_axes,
            np.tile(np.array(COLOURS["unread"], dtype=np.uint8), (len(rest.servo_axes), 2, 1)),
            **self._line(AXIS_PX, 0.008 * self.scale / 0.3))
        self.joint_nodes = {}
        for j, name in enumerate(self.figure.joints):
            node = scene.add_icosphere(f"/figure/joints/{name}", radius=0.012 * self.scale / 0.3,
                                       color=JOINT_RGB, position=rest.positions[j], **self._sphere)
            node.on_click(lambda _event, name=name: self._select_joint(name))
            self.joint_nodes[name] = node
        self._axis_servo = [s for spec in self.figure.specs for s in spec.servos]
        self.urdf = self._urdf_joints = None
        if self.profile.figure_urdf is not None:
            self._build_urdf()

    def _build_urdf(self) -> None:
        """The figure as its URDF draws it (viser's `ViserUrdf`, yourdfpy underneath),
        beside the skeleton, which keeps the health colours and the clickable joints.
        A URDF joint turns by the angle of the servo of its name, or of the one-servo
        joint of its name (the LeRobot convention: the SO-101's names match)."""
        try:
            from viser.extras import ViserUrdf
        except ImportError as exc:
            raise OSError(f"{self.profile.path}: [figure] urdf needs yourdfpy "
                          f"(pip install yourdfpy): {exc}") from None
        self.server.scene.add_frame("/urdf", show_axes=False,
                                    position=(0.0, -1.2 * self.scale, 0.0))
        self.urdf = ViserUrdf(self.server, self.profile.figure_urdf, root_node_name="/urdf")
        servo_of = {s.name: s.name for s in self.profile.servos}
        servo_of.update({j.name: j.servos[0] for j in self.profile.joints if len(j.servos) == 1})
        self._urdf_joints = [servo_of.get(n) for n in self.urdf.get_actuated_joint_names()]

    def _space_origin(self, layer: int) -> np.ndarray:
        return np.array([1.5 * self.scale, (layer - (len(self.layers) - 1) / 2) * 1.3 * self.scale,
                         0.6 * self.scale])

    def to_scene(self, layer: int, cursor) -> np.ndarray:
        """Where cursor-space point `cursor` of `layer` is drawn: its box as a cube of the
        figure's size beside the figure."""
        lo, hi = self.boxes[layer]
        unit = (np.asarray(cursor, dtype=float) - (lo + hi) / 2) / np.max(hi - lo)
        return self._space_origin(layer) + unit * self.scale

    def to_cursor(self, layer: int, point) -> np.ndarray:
        lo, hi = self.boxes[layer]
        cursor = (np.asarray(point) - self._space_origin(layer)) / self.scale * np.max(hi - lo) \
            + (lo + hi) / 2
        return np.clip(cursor, lo, hi)

    def _build_cursor_spaces(self) -> None:
        scene = self.server.scene
        self.key_nodes: list[dict] = []
        self.key_labels: list[dict] = []
        self.cursor_nodes, self.trail_nodes, self.handles = [], [], []
        for i, (name, _keys) in enumerate(self.layers):
            lo, hi = self.boxes[i]
            corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
            edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
                     if np.sum(corners[a] != corners[b]) == 1]
            points = np.array([[self.to_scene(i, lo + corners[a] * (hi - lo)),
                                self.to_scene(i, lo + corners[b] * (hi - lo))]
                               for a, b in edges])
            scene.add_line_segments(f"/space{i}/box", points, (150, 150, 150),
                                    **self._line(BOX_PX, 0.003 * self.scale))
            scene.add_label(f"/space{i}/title", f"layer {name}",
                            position=self.to_scene(i, (lo + hi) / 2)
                            + np.array([0, 0, 0.75 * self.scale]))
            self.cursor_nodes.append(scene.add_icosphere(
                f"/space{i}/cursor", radius=0.02 * self.scale, color=CURSOR_RGB,
                position=self.to_scene(i, (lo + hi) / 2), **self._sphere))
            self.trail_nodes.append(None)
            self.key_nodes.append({})
            self.key_labels.append({})
            self._draw_keys(i)
            if self.mode == "view":
                handle = scene.add_transform_controls(
                    f"/space{i}/handle", scale=0.25 * self.scale, disable_rotations=True,
                    position=self.to_scene(i, (lo + hi) / 2))
                handle.on_update(lambda _e, i=i: self._dragged_cursor(i))
                self.handles.append(handle)
        self.page_cursor: list[np.ndarray | None] = [None] * len(self.layers)

    def _draw_keys(self, layer: int) -> None:
        scene = self.server.scene
        for node in [*self.key_nodes[layer].values(), *self.key_labels[layer].values()]:
            node.remove()
        self.key_nodes[layer], self.key_labels[layer] = {}, {}
        for key in self.layers[layer][1].keys:
            p = self.to_scene(layer, key.cursor)
            self.key_nodes[layer][key.name] = scene.add_icosphere(
                f"/space{layer}/keys/{key.name}", radius=0.022 * self.scale, color=KEY_RGB,
                position=p, **self._sphere)
            self.key_labels[layer][key.name] = scene.add_label(
                f"/space{layer}/labels/{key.name}", key.name,
                position=p + np.array([0, 0, 0.04 * self.scale]))

    def _build_gui(self, tracks) -> None:
        gui = self.server.gui
        gui.add_markdown(f"**spatialkey stage** · {self.profile.name} · {self.mode}")
        self.status_md = gui.add_markdown("waiting for the first tick…")
        self.servo_html = gui.add_html("")
        self.slider = self.selected = None
        if self.mode == "teach":
            self._build_teach()
        self.timeline = None
        if self.mode == "play" and tracks is not None:
            self._build_play(tracks)

    def _build_teach(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Teach: pose a servo"):
            self.servo_pick = gui.add_dropdown("servo", self.servo_names,
                                               initial_value=self.servo_names[0])
            spec = self.profile.servo(self.servo_names[0])
            self.slider = gui.add_slider("angle °", spec.min_deg, spec.max_deg, 0.5, 0.0)
            self.servo_pick.on_update(lambda _e: self._select_servo(self.servo_pick.value))
            self.slider.on_update(lambda _e: self._slid())
            self.hand_note = gui.add_markdown(
                "" if self.move_servo is not None else
                "on hardware the taught servos are limp: pose them by hand; the figure shows "
                "where they are")
        with gui.add_folder("Teach: keys"):
            gui.add_button("capture at the cursor").on_click(
                lambda _e: self.on_command({"op": "capture"}))
            gui.add_button("undo").on_click(lambda _e: self.on_command({"op": "undo"}))
            gui.add_button("delete the nearest key").on_click(
                lambda _e: self.on_command({"op": "delete"}))
            names = self._key_names() or ("(no keys)",)
            self.key_pick = gui.add_dropdown("key", names, initial_value=names[0])
            self.new_name = gui.add_text("new name", "")
            gui.add_button("rename").on_click(lambda _e: self._rename())
            gui.add_button("move the key: drag its handle").on_click(
                lambda _e: self._grab_key(self.key_pick.value))
        self.key_handle = None
        self.message_md = gui.add_markdown("")

    def _build_play(self, tracks) -> None:
        gui = self.server.gui
        t_s, angles = tracks
        if not isinstance(angles, dict):  # `driver.play.servo_tracks`: (T, N), profile order
            angles = {s.name: np.asarray(angles)[:, i] for i, s in enumerate(self.profile.servos)}
        self.tracks = (np.asarray(t_s), {k: np.asarray(v) for k, v in angles.items()})
        end = float(t_s[-1]) if len(t_s) else 0.0
        with gui.add_folder("Play: the recording through the current keys"):
            self.follow = gui.add_checkbox("follow the run", True)
            self.timeline = gui.add_slider("time s", 0.0, max(end, 0.01), 0.01, 0.0)
            self.playing = gui.add_checkbox("play the scrubbed preview", False)
            self.timeline.on_update(lambda _e: self._scrubbed())
            self.message_md = gui.add_markdown("")
            from viser import uplot

            names = list(self.tracks[1])
            every = max(1, len(t_s) // 2000)  # a plot of a long take: every k-th tick
            gui.add_uplot(data=(self.tracks[0][::every],
                                *(self.tracks[1][n][::every] for n in names)),
                          series=(uplot.Series(label="t s"),
                                  *(uplot.Series(label=n, stroke=_hex(_series_rgb(k)), width=1.5)
                                    for k, n in enumerate(names))),
                          scales={"x": uplot.Scale(time=False)},
                          title="servo tracks (°) against time (s)", aspect=1.6)
        self._play_clock = None

    # --- what the page does -------------------------------------------------------------

    def _key_names(self) -> tuple[str, ...]:
        return tuple(self.layers[0][1].names) if self.layers else ()

    def _select_joint(self, joint: str) -> None:
        if self.slider is not None:
            self.servo_pick.value = self.profile.joint(joint).servos[0]

    def _select_servo(self, servo: str) -> None:
        spec = self.profile.servo(servo)
        self.slider.min, self.slider.max = spec.min_deg, spec.max_deg
        present = self._present_deg().get(servo)
        if present is not None and present == present:
            # The slider shows where the servo is, which is no request to move it. viser
            # calls the callback at once, and not at all for an unchanged value: the flag
            # is up only around the assignment (a flag left up would eat the next slide).
            self._ignore_slide = True
            try:
                self.slider.value = float(np.clip(present, spec.min_deg, spec.max_deg))
            finally:
                self._ignore_slide = False

    def _slid(self) -> None:
        if getattr(self, "_ignore_slide", False):
            return
        if self.move_servo is not None:
            try:
                self.move_servo(self.servo_pick.value, float(self.slider.value))
            except Exception as exc:  # the channel's error names the servo; show it, go on
                self.message_md.content = f"not moved: {exc}"

    def _rename(self) -> None:
        new = self.new_name.value.strip()
        if new:
            self.on_command({"op": "rename", "old": self.key_pick.value, "new": new})

    def _grab_key(self, name: str) -> None:
        key = next((k for k in self.layers[0][1].keys if k.name == name), None)
        if key is None:
            return
        if self.key_handle is not None:
            self.key_handle.remove()
        self.key_handle = self.server.scene.add_transform_controls(
            "/space0/key_handle", scale=0.2 * self.scale, disable_rotations=True,
            position=self.to_scene(0, key.cursor))

        @self.key_handle.on_update
        def _dragged(event) -> None:
            if event.phase == "end":  # the key moves once, where the drag lets go
                self.on_command({"op": "move", "name": name,
                                 "cursor": self.to_cursor(0, self.key_handle.position).tolist()})
            else:
                self.preview_key(name, self.key_handle.position)

    def preview_key(self, name: str, point) -> None:
        """While key `name`'s handle is dragged to scene point `point` (teach): its marker
        follows, and the ghost re-blends the keys as if it were there, live. The key
        itself moves when the drag lets go (a session command, with undo)."""
        keys = self.layers[0][1]
        try:
            moved = keys.move(name, self.to_cursor(0, point))
        except (KeyError, ValueError):  # gone meanwhile (KeyframeError is a ValueError)
            return
        node = self.key_nodes[0].get(name)
        if node is not None:
            node.position = np.asarray(point, dtype=float)
            self.key_labels[0][name].position = node.position + np.array(
                [0, 0, 0.04 * self.scale])
        self.blend = self._blend(moved)  # the next frame draws it (teach reads at 20 Hz)

    def _dragged_cursor(self, layer: int) -> None:
        self.page_cursor[layer] = self.to_cursor(layer, self.handles[layer].position)

    def drag_cursor(self, layer: int, point) -> None:
        """What dragging `layer`'s cursor handle to scene point `point` does (view)."""
        self.handles[layer].position = np.asarray(point, dtype=float)
        self._dragged_cursor(layer)

    def drag_key(self, name: str, point) -> None:
        """What grabbing key `name` and dropping its handle at scene point `point` does
        (teach): the page asks for the key to move there."""
        self._grab_key(name)
        self.key_handle.position = np.asarray(point, dtype=float)
        self.on_command({"op": "move", "name": name,
                         "cursor": self.to_cursor(0, self.key_handle.position).tolist()})

    def _scrubbed(self) -> None:
        if not getattr(self, "_following", False):
            self.scrub(float(self.timeline.value))

    def scrub(self, t_s: float) -> None:
        """What dragging the timeline does: stop following the run, and show the pose the
        current keys give at `t_s` of the recording (as the ghost)."""
        self.follow.value = False
        self.timeline.value = t_s
        self._show_track_pose(t_s)

    def _show_track_pose(self, t_s: float) -> None:
        times, angles = self.tracks
        k = int(np.clip(np.searchsorted(times, t_s), 0, len(times) - 1))
        pose = self.figure.pose({n: float(a[k]) for n, a in angles.items()})
        self.ghost.points = pose.links(self.figure.parents)
        self.ghost.visible = True

    def _blend(self, keys=None):
        """Teach: the keys' blend (a `driver.tickmath.TickMath`), for the ghost; None without keys."""
        keys = keys if keys is not None else self.layers[0][1] if self.layers else None
        if self.mode != "teach" or keys is None or not len(keys.keys):
            return None
        from driver.tickmath import TickMath

        try:
            return TickMath(self.profile, [keys])
        except ValueError:  # a set the rig refuses: teach says why when it saves; no ghost
            return None

    def keys_changed(self, layer: int, keys) -> None:
        """A layer's key set changed (a teach edit): redraw its markers, re-blend."""
        self.layers[layer] = (self.layers[layer][0], keys)
        self._draw_keys(layer)
        if layer == 0:
            self.blend = self._blend()
        if self.slider is not None and layer == 0:
            names = self._key_names() or ("(no keys)",)
            self.key_pick.options = names
            if self.key_pick.value not in names:
                self.key_pick.value = names[0]
            if self.key_handle is not None:
                self.key_handle.remove()
                self.key_handle = None

    @property
    def animating(self) -> bool:
        """Whether the scene changes with no new state from the run: the page's own cursor
        (view), or the scrubbed preview playing (play, also after the run ended)."""
        return self.mode == "view" or (self.timeline is not None and self.playing.value)

    def message(self, text: str) -> None:
        if getattr(self, "message_md", None) is not None:
            self.message_md.content = text

    # --- drawing a frame ----------------------------------------------------------------

    def _present_deg(self, frame: Frame | None = None) -> dict:
        frame = frame or self.last_frame
        if frame is None:
            return {}
        return {s.name: (np.nan if frame.servo["present"][i] != frame.servo["present"][i]
                         else s.ticks_to_angle(frame.servo["present"][i]))
                for i, s in enumerate(self.profile.servos)}

    def apply(self, frame: Frame, now_s: float | None = None) -> None:
        """Draw `frame`: the figure at its present positions, the ghost at its command,
        the cursors, trails and shares, and the health."""
        now_s = time.monotonic() if now_s is None else now_s
        self.last_frame = frame
        servo = frame.servo
        present = self._present_deg(frame)
        command = {s.name: (np.nan if servo["command"][i] != servo["command"][i]
                            else s.ticks_to_angle(servo["command"][i]))
                   for i, s in enumerate(self.profile.servos)}
        with self.server.atomic():
            pose = self.figure.pose(present)
            self.links.points = pose.links(self.figure.parents)
            for j, name in enumerate(self.figure.joints):
                self.joint_nodes[name].position = pose.positions[j]
            self.axes.points = pose.servo_axes
            if self.urdf is not None:
                self.urdf.update_cfg(np.radians([
                    0.0 if s is None or present.get(s) != present.get(s) else present[s]
                    for s in self._urdf_joints]))
            states = self._servo_states(frame, present)
            colours = tuple(states[s] for s in self._axis_servo)
            if colours != self._axis_states:  # the page gets a colour when it changes
                self._axis_states = colours
                self.axes.colors = np.array([[COLOURS[c]] * 2 for c in colours],
                                            dtype=np.uint8)
            differs = any(abs(command[n] - present[n]) > GHOST_DEG for n in present
                          if present[n] == present[n] and command[n] == command[n])
            if self.blend is not None:
                # Teach: the ghost is what the keys blend to at the cursor (what perform
                # would show there), from the pose read.
                previous = np.array([0.0 if present[n] != present[n] else present[n]
                                     for n in self.servo_names])
                blended = self.blend.angles_deg(frame.cursors[0], previous)
                self.ghost.points = self.figure.pose(
                    dict(zip(self.servo_names, blended, strict=True))).links(self.figure.parents)
                self.ghost.visible = True
            elif self.timeline is None or self.follow.value:
                if differs:
                    self.ghost.points = self.figure.pose(command).links(self.figure.parents)
                self.ghost.visible = differs
            shares_due = now_s - self._shares_s >= SHARES_EVERY_S
            if shares_due:
                self._shares_s = now_s
            for i in range(len(self.layers)):
                self._draw_cursor(i, frame.cursors[i], shares_due)
            self._draw_status(frame, states, present, command, now_s)
            self._follow_timeline(frame, now_s)
        self.frames += 1

    def _servo_states(self, frame: Frame, present: dict) -> dict:
        servo = frame.servo
        out = {}
        for i, s in enumerate(self.profile.servos):
            goal = servo["goal_at_read"][i]
            p = present[s.name]
            tracking = None if goal != goal or p != p else s.ticks_to_angle(goal) - p
            out[s.name] = health(servo["error"][i], servo["torque"][i],
                                 servo["temperature"][i], tracking)
        return out

    def _draw_cursor(self, layer: int, cursor, shares_due: bool = True) -> None:
        if self.page_cursor[layer] is not None and self.mode == "view":
            cursor = self.page_cursor[layer]
        p = self.to_scene(layer, cursor)
        self.cursor_nodes[layer].position = p
        trail = self._trails[layer]
        if np.isnan(trail[0, 0]):
            trail[:] = p  # a trail of the first point, so its length never changes
        trail[:-1] = trail[1:]
        trail[-1] = p
        segments = np.stack([trail[:-1], trail[1:]], axis=1)
        if self.trail_nodes[layer] is None:
            age = np.linspace(1.0, 0.0, len(segments))[:, None]  # 1: the oldest, faded out
            rgb = np.array(CURSOR_RGB, dtype=float) * (1 - age) + BACKGROUND_RGB * age
            colours = np.repeat(rgb[:, None, :], 2, axis=1).astype(np.uint8)
            self.trail_nodes[layer] = self.server.scene.add_line_segments(
                f"/space{layer}/trail", segments, colours,
                **self._line(TRAIL_PX, 0.004 * self.scale))
        else:
            self.trail_nodes[layer].points = segments
        keys = self.layers[layer][1]
        if len(keys.keys) and shares_due:
            share = shares(keys.key_weights(np.asarray(cursor, dtype=float)))
            for key, sh in zip(keys.keys, share, strict=True):
                node = self.key_nodes[layer].get(key.name)
                if node is None:
                    continue
                pct = round(100 * sh) + 0  # + 0: no "-0"
                label = self.key_labels[layer][key.name]
                if label.text != f"{key.name} {pct:+d}%":  # the page gets changes only
                    label.text = f"{key.name} {pct:+d}%"
                    node.scale = 1.0 + 2.0 * abs(pct) / 100

    def wants_stats(self, now_s: float) -> bool:
        """Whether the next frame should carry the tick stats ring (a few times a second:
        it is large, and a percentile over it costs a millisecond)."""
        return now_s - self._stats_s >= STATUS_EVERY_S

    def _draw_status(self, frame: Frame, states: dict, present: dict, command: dict,
                     now_s: float) -> None:
        if len(frame.start_s):
            self._stats_s = now_s
            self._timing = _timing_text(frame, self.target_rate_hz)
        elif now_s - self._text_s < STATUS_EVERY_S and frame.state != STOPPED:
            return  # the text a few times a second is all a reader takes in
        self._text_s = now_s
        note = f"  \n**{frame.note}**" if frame.note else ""
        ended = " (stopped)" if frame.state == STOPPED else ""
        self.status_md.content = (f"t {frame.t_s:.1f} s · ticks {frame.ticks}{ended}  \n"
                                  f"{self._timing}{note}")
        cells = "padding:1px 6px;text-align:right"
        # The terminal panel's columns (`driver.status`): err is the goal when present was
        # read − present, as feedback is a few ticks old.
        heads = "".join(f"<th style='{cells}'>{h}</th>"
                        for h in ("goal °", "present °", "err °", "load %", "°C"))
        rows = [f"<tr><th style='text-align:left'>servo</th>{heads}"
                "<th style='text-align:left'>state</th></tr>"]
        for i, s in enumerate(self.profile.servos):
            error = int(frame.servo["error"][i]) if frame.servo["error"][i] == frame.servo[
                "error"][i] else 0
            what = ", ".join(self.tables[s.name].fault_names(error)) if error else states[s.name]
            if frame.servo["torque"][i] == 0.0 and states[s.name] != "off":
                what += ", torque off"
            goal = frame.servo["goal_at_read"][i]
            err = None if goal != goal else s.ticks_to_angle(goal) - present[s.name]
            rgb = _hex(COLOURS[states[s.name]])
            rows.append(f"<tr><td><span style='color:{rgb}'>&#9679;</span> {s.name}</td>"
                        f"<td style='{cells}'>{_num(command[s.name])}</td>"
                        f"<td style='{cells}'>{_num(present[s.name])}</td>"
                        f"<td style='{cells}'>{_num(err, '+.2f')}</td>"
                        f"<td style='{cells}'>{_num(frame.servo['load'][i], '+.0f')}</td>"
                        f"<td style='{cells}'>{_num(frame.servo['temperature'][i], '.0f')}</td>"
                        f"<td style='color:{rgb}'>{html.escape(what)}</td></tr>")
        content = ("<table style='font-size:0.8em;border-collapse:collapse'>"
                   + "".join(rows) + "</table>")
        if content != self.servo_html.content:
            self.servo_html.content = content

    target_rate_hz: float | None = None

    def _follow_timeline(self, frame: Frame, now_s: float) -> None:
        if self.timeline is None:
            return
        if self.playing.value:
            if self._play_clock is None:
                self._play_clock = (now_s, float(self.timeline.value))
            t_s = self._play_clock[1] + now_s - self._play_clock[0]
            if t_s > self.timeline.max:
                t_s, self.playing.value = float(self.timeline.max), False
            self._following = True
            self.timeline.value = t_s
            self._following = False
            self._show_track_pose(t_s)
            return
        self._play_clock = None
        if self.follow.value:
            self._following = True
            self.timeline.value = float(min(frame.t_s, self.timeline.max))
            self._following = False

    # --- what the tests read ------------------------------------------------------------

    def urdf_angles_deg(self) -> dict[str, float]:
        """The URDF's actuated joints as last posed (degrees), by URDF joint name."""
        if self.urdf is None:
            return {}
        cfg = self.urdf._urdf.cfg  # yourdfpy keeps the configuration it was given
        return dict(zip(self.urdf.get_actuated_joint_names(), np.degrees(cfg), strict=True))

    def joint_positions(self) -> dict[str, np.ndarray]:
        return {n: np.asarray(node.position) for n, node in self.joint_nodes.items()}

    def key_positions(self, layer: int = 0) -> dict[str, np.ndarray]:
        return {n: np.asarray(node.position) for n, node in self.key_nodes[layer].items()}

    def share_labels(self, layer: int = 0) -> dict[str, str]:
        return {n: node.text for n, node in self.key_labels[layer].items()}

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{self.server.get_port()}"

    def stop(self) -> None:
        self.server.stop()


def _timing_text(frame: Frame, target_rate_hz) -> str:
    """The panel's rate and tick times (`driver.tickstats.TickStats.summary` over the ring)."""
    from driver.tickstats import TickStats

    if frame.count < 2:
        return ""
    period = None if target_rate_hz is None else 1.0 / target_rate_hz
    stats = TickStats(period, window=len(frame.start_s))
    stats._start[:], stats._busy[:], stats._read[:] = frame.start_s, frame.busy_s, frame.read
    stats.count = frame.count
    t = stats.summary()
    target = "max" if target_rate_hz is None else f"{target_rate_hz:g} Hz"
    return (f"loop {t.rate_hz:.1f} Hz (target {target}) · tick p50 {t.tick_p50_ms:.3f} ms "
            f"p99 {t.tick_p99_ms:.3f} ms · interval jitter p99 {t.jitter_p99_ms:.3f} ms")


def _fault_tables(profile: Profile) -> dict:
    from driver.protocols import PROTOCOLS

    return {s.name: PROTOCOLS[profile.bus(s.bus).protocol].table for s in profile.servos}


def _box_of(keys):
    if not len(keys.keys):
        return (-np.ones(3), np.ones(3))
    c = np.stack([k.cursor for k in keys.keys])
    lo, hi = c.min(axis=0), c.max(axis=0)
    pad = 0.1 * (float(np.max(hi - lo)) or 1.0)
    return lo - pad, hi + pad


def _free_port(host: str, port: int) -> int:
    if port:
        return port
    import socket

    with socket.socket() as s:
        s.bind((host if host not in ("", "0.0.0.0") else "127.0.0.1", 0))
        return s.getsockname()[1]


def _num(v, spec: str = "+.1f") -> str:
    return "–" if v is None or v != v else format(float(v), spec)


def _series_rgb(k: int) -> tuple[int, int, int]:
    palette = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
               (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
    return palette[k % len(palette)]


def _hex(rgb) -> str:
    return "#" + "".join(f"{c:02x}" for c in rgb)

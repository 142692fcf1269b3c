"""Rig profiles: the TOML file that says which servos sit on which bus and how
they move which joint, loaded into frozen dataclasses and validated.

Every problem is a `ProfileError` naming the file and the dotted key path and
saying what to do; an unknown key suggests the closest known one. The format is
documented in docs/profiles.md. Parsing is stdlib `tomllib`;
the checks are hand-written because no schema library gives errors in terms of
servo ranges and joint axes; `driver._toml` keeps their messages uniform. The
`[input]` table is checked at load by its own parser (`driver.input.config`) and
kept raw in `Profile.input`.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from driver._toml import Table, read_toml
from driver.errors import ProfileError
from driver.events import EVENTS, OFFENDING
from driver.input.config import parse_input_config
from driver.lipsync import parse_settings as parse_lipsync
from driver.protocols import ServoModel, get_model, get_protocol

if TYPE_CHECKING:  # numpy is imported where the arrays are made (`servo_arrays`): `sim
    from driver.servoarrays import ServoArrays  # serve` and the set-up commands read a
    # profile without it

AXIS_LETTERS = "xyz"
SPACES = ("rotation", "angle")
ACTIONS = ("hold", "torque_off")
#: Upper bounds of the [safety] and feedback settings: past them a check never acts (a
#: read every 100 ticks is a second apart at 100 Hz; a stall of 10 s or a tracking error
#: held 10 s is no longer a safety stop; no servo gets a turn from its goal or its limits).
MAX_FEEDBACK_EVERY = 100
MAX_TIMEOUT_MS = 10_000.0
MAX_ANGLE_DEG = 360.0


@dataclass(frozen=True)
class BusSpec:
    name: str
    protocol: str
    port: str
    baudrate: int
    feedback_every: int  # ticks between feedback reads (present position, load, ...)


@dataclass(frozen=True)
class ServoSpec:
    name: str
    bus: str
    id: int
    model: str
    zero_ticks: int
    direction: int  # +1 or -1: sign between joint angle and ticks
    min_deg: float
    max_deg: float
    max_speed_dps: float
    # What the servo itself must hold (checked at connect, written by `configure`):
    # its Homing Offset in ticks, and whether Drive Mode's reverse bit is set. A
    # LeRobot calibration writes both into the servo on purpose.
    homing_offset: int = 0
    drive_reverse: bool = False

    # The one home of a servo's limits and of angle <-> tick conversion; what needs
    # them for every servo at once takes `Profile.servo_arrays`, built from these.

    @property
    def model_info(self) -> ServoModel:
        return get_model(self.model)

    @property
    def ticks_per_deg(self) -> float:
        return self.model_info.ticks_per_rev / 360.0

    def angle_to_ticks(self, angle_deg: float) -> float:
        """Where the servo sits at `angle_deg` (unrounded)."""
        return (self.zero_ticks
                + self.direction * angle_deg * self.model_info.ticks_per_rev / 360.0)

    def ticks_to_angle(self, position_ticks: float) -> float:
        return (position_ticks - self.zero_ticks) * self.direction / self.ticks_per_deg

    @property
    def tick_limits(self) -> tuple[int, int]:
        """(low, high) ticks the servo may be commanded to: the angle limits, rounded
        inwards so rounding never leaves them, within the model's position range."""
        a, b = sorted((self.angle_to_ticks(self.min_deg), self.angle_to_ticks(self.max_deg)))
        model = self.model_info
        return (max(math.ceil(a - 1e-9), model.min_position_ticks),
                min(math.floor(b + 1e-9), model.max_position_ticks))


@dataclass(frozen=True)
class JointSpec:
    name: str
    axes: str  # intrinsic chain, e.g. "zy": first servo turns about z, the next about the new y
    servos: tuple[str, ...]  # one servo name per axis, in chain order
    space: str  # "rotation" (blend rotations, the paper's) or "angle" (blend servo angles)
    # Figure geometry, for drawing only (the stage): the joint this one is carried by
    # (None: the one before it in the file; "base": the figure's base), where it sits in
    # that joint's turned frame (metres), and for a joint nothing hangs from, where its
    # link ends. None: the defaults of `driver.stage.geometry`.
    parent: str | None = None
    offset: tuple[float, float, float] | None = None
    tip: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class RootSpec:
    """Root translation driven by servos: component `axes[i]` (in keyframe units)
    turns servo `servos[i]` by `deg_per_unit[i]` degrees per unit, e.g. a rack
    and pinion lifting the figure."""

    axes: str
    servos: tuple[str, ...]
    deg_per_unit: tuple[float, ...]


@dataclass(frozen=True)
class SafetyPolicy:
    on_fault: str  # "hold" | "torque_off": on a hardware error, stall, e-stop or Ctrl-C
    on_exit: str  # "hold" | "torque_off": at a normal exit
    stall_timeout_s: float
    # Checks on every feedback read of a running loop; these are the defaults:
    limit_margin_deg: float = 5.0  # present position this far outside min/max_deg: a fault
    tracking_error_deg: float = 20.0  # |goal - present| above this ...
    tracking_timeout_s: float = 0.5  # ... for longer than this: a fault
    # [safety.on_event]: an event's own action instead of on_fault's (never "exit": on_exit).
    on_event: Mapping[str, str] = dataclasses.field(
        default_factory=lambda: MappingProxyType({}))

    def action_for(self, event: str) -> str:
        """What to do with torque on `event` (one of EVENTS): "hold" or "torque_off". For
        an `OFFENDING` event, what the rest of the figure does: the servos it names are
        switched off whatever this says."""
        if event not in EVENTS:
            raise ValueError(f"unknown safety event {event!r}; expected one of {', '.join(EVENTS)}")
        if event == "exit":
            return self.on_exit
        return self.on_event.get(event, self.on_fault)


@dataclass(frozen=True)
class Profile:
    path: Path
    name: str
    buses: tuple[BusSpec, ...]
    servos: tuple[ServoSpec, ...]
    joints: tuple[JointSpec, ...]
    root: RootSpec | None
    safety: SafetyPolicy
    cursor_box: tuple[tuple[float, float, float], tuple[float, float, float]] | None
    input: Mapping[str, Any]
    figure_urdf: Path | None = None  # [figure] urdf: the stage draws the figure from it

    def bus(self, name: str) -> BusSpec:
        return _by_name(self.buses, name, "bus", self.path)

    def servo(self, name: str) -> ServoSpec:
        return _by_name(self.servos, name, "servo", self.path)

    def joint(self, name: str) -> JointSpec:
        return _by_name(self.joints, name, "joint", self.path)

    @functools.cached_property
    def servo_arrays(self) -> ServoArrays:
        """Every servo's limits and conversions as arrays, in `servos` order."""
        from driver.servoarrays import ServoArrays  # numpy, once a run asks for them

        return ServoArrays.of(self.servos)

    def servos_on(self, bus: str) -> tuple[ServoSpec, ...]:
        self.bus(bus)
        return tuple(s for s in self.servos if s.bus == bus)

    def with_ports(self, ports: Mapping[str, str]) -> Profile:
        """A copy with the named buses' ports replaced (e.g. by simulator ptys)."""
        for bus in ports:
            self.bus(bus)
        buses = tuple(
            dataclasses.replace(b, port=ports[b.name]) if b.name in ports else b
            for b in self.buses
        )
        return dataclasses.replace(self, buses=buses)


def _by_name(items, name, kind, path):
    for item in items:
        if item.name == name:
            return item
    known = ", ".join(i.name for i in items)
    raise ProfileError(f"no {kind} named {name!r}; the profile has: {known}", path=str(path))


def load_profile(path: str | Path) -> Profile:
    """Read and validate the rig profile at `path`."""
    path = Path(path)
    where = str(path)
    raw = read_toml(path, "profile", json_hint=(
        "this is JSON, not a rig profile (TOML): a keyframe file given as PROFILE? Give the "
        "profile first, then the keys: PROFILE.toml KEYS.json"))
    top = Table(where, "", raw, ("name", "safety", "cursor", "buses", "servos", "joints",
                                 "root", "input", "figure", "lipsync"))
    name = top.get("name", str)
    if not name.strip():
        top.fail("name", "name is empty; give the rig a name")
    buses = _buses(top.entries("buses", _SUBTABLE_KEYS["buses"]))
    servos = _servos(where, top.entries("servos", _SUBTABLE_KEYS["servos"]), {b.name: b for b in buses})
    by_servo = {s.name: s for s in servos}
    users: dict[str, str] = {}
    joint_tables = top.entries("joints", _SUBTABLE_KEYS["joints"])
    joints = tuple(_joint(n, t, by_servo, users) for n, t in joint_tables)
    _check_parents(joints, dict(joint_tables))
    root = _root(top.sub("root", _SUBTABLE_KEYS["root"]), by_servo, users) if "root" in raw else None
    # Checked here, not first when `perform` opens the input device: a profile that
    # `spatialkey profile` calls ok must run.
    input_table = dict(top.get("input", dict, default={}))
    parse_input_config(input_table, where)
    parse_lipsync(top.get("lipsync", dict, default={}), where)  # the jaw's voice envelope
    for servo in servos:
        if servo.name not in users:
            raise ProfileError(
                "servo is not driven by any joint or the root; add it to a joint's "
                "`servos` or remove it", path=where, key=f"servos.{servo.name}")
    return Profile(
        path=path, name=name, buses=buses, servos=servos, joints=joints, root=root,
        safety=_safety(top.sub("safety", _SUBTABLE_KEYS["safety"], default={})),
        cursor_box=_cursor(top.sub("cursor", _SUBTABLE_KEYS["cursor"])) if "cursor" in raw else None,
        input=MappingProxyType(input_table),
        figure_urdf=_figure_urdf(top.sub("figure", ("urdf",)), path) if "figure" in raw else None,
    )


def _buses(tables) -> tuple[BusSpec, ...]:
    buses: dict[str, BusSpec] = {}
    for name, t in tables:
        bus = _bus(name, t)
        other = next((b.name for b in buses.values() if b.port == bus.port), None)
        if other is not None:
            t.fail("port", f"port {bus.port!r} is also bus {other!r}'s; one adapter is one bus: "
                           f"put both buses' servos under one [buses.NAME]")
        buses[name] = bus
    return tuple(buses.values())


def _bus(name: str, t: Table) -> BusSpec:
    protocol = t.get("protocol", str)
    get_protocol(protocol, path=t.where, key=t.key("protocol"))
    baudrate = t.get("baudrate", int)
    feedback_every = t.get("feedback_every", int, default=10)
    if baudrate <= 0:
        t.fail("baudrate", f"baudrate must be positive, got {baudrate}")
    if not 1 <= feedback_every <= MAX_FEEDBACK_EVERY:
        t.fail("feedback_every", f"must be 1 to {MAX_FEEDBACK_EVERY} (ticks between feedback "
                                 f"reads, on which the running checks act), "
                                 f"got {feedback_every}")
    return BusSpec(name, protocol, t.get("port", str), baudrate, feedback_every)


def _servos(where: str, tables, buses: dict[str, BusSpec]) -> tuple[ServoSpec, ...]:
    ids: dict[tuple[str, int], str] = {}
    servos = []
    for name, t in tables:
        bus_name = t.get("bus", str)
        if bus_name not in buses:
            t.fail("bus", f"unknown bus {bus_name!r}; define [buses.{bus_name}] or use one of "
                          f"{', '.join(buses)}")
        bus = buses[bus_name]
        model = get_model(t.get("model", str), path=where, key=t.key("model"))
        if model.protocol != bus.protocol:
            t.fail("model", f"{model.name} speaks {model.protocol}, but bus {bus_name!r} is "
                            f"{bus.protocol}; put it on a {model.protocol} bus")
        if bus.baudrate not in model.baudrates:
            # The bus's baudrate is what to change (every servo on it shares it): named there.
            raise ProfileError(f"{model.name} (servo {name!r}) does not support baudrate "
                               f"{bus.baudrate}; use one of "
                               f"{', '.join(map(str, model.baudrates))}", path=where,
                               key=f"buses.{bus_name}.baudrate")
        servo_id = t.get("id", int)
        max_id = get_protocol(bus.protocol).max_id
        if not 0 <= servo_id <= max_id:
            t.fail("id", f"id {servo_id} is outside 0..{max_id} for {bus.protocol}")
        if (bus_name, servo_id) in ids:
            t.fail("id", f"id {servo_id} is already used on bus {bus_name!r} by servo "
                         f"{ids[bus_name, servo_id]!r}; give each servo on a bus its own id")
        ids[bus_name, servo_id] = name
        zero = t.get("zero", int)
        lo, hi = model.min_position_ticks, model.max_position_ticks
        if not lo <= zero <= hi:
            t.fail("zero", f"zero {zero} is outside {model.name}'s range {lo}..{hi} ticks")
        direction = t.get("direction", int)
        if direction not in (1, -1):
            t.fail("direction", f"direction must be 1 or -1, got {direction}")
        min_deg, max_deg = t.get("min_deg", float), t.get("max_deg", float)
        if min_deg >= max_deg:
            t.fail("min_deg", f"min_deg {min_deg:g} must be below max_deg {max_deg:g}")
        for key, angle in (("min_deg", min_deg), ("max_deg", max_deg)):
            ticks = ServoSpec(name, bus_name, servo_id, model.name, zero, direction, min_deg,
                              max_deg, 0.0).angle_to_ticks(angle)
            if not lo <= ticks <= hi:
                t.fail(key, f"{angle:g} deg is tick {ticks:.0f} (zero {zero}, direction "
                            f"{direction:+d}), outside {model.name}'s range {lo}..{hi}; "
                            f"narrow the limit or move zero")
        speed = t.get("max_speed_dps", float)
        if not 0 < speed <= model.no_load_speed_dps:
            t.fail("max_speed_dps", f"must be in (0, {model.no_load_speed_dps:g}], "
                                    f"{model.name}'s no-load speed; got {speed:g}")
        servos.append(ServoSpec(name, bus_name, servo_id, model.name, zero, direction,
                                min_deg, max_deg, speed, *_servo_setup(t, model)))
    return tuple(servos)


def _servo_setup(t: Table, model: ServoModel) -> tuple[int, bool]:
    """(homing_offset, drive_reverse): what the profile expects the servo to hold."""
    offset = t.get("homing_offset", int, default=0)
    limit = model.max_homing_offset
    if not -limit <= offset <= limit:
        t.fail("homing_offset", f"{offset} ticks is outside {model.name}'s Homing Offset range "
                                f"-{limit}..{limit}")
    reverse = t.data.get("drive_reverse", False)
    if not isinstance(reverse, bool):  # driver._toml has no booleans; this is the one
        t.fail("drive_reverse", f"expected true or false, got {reverse!r}")
    if reverse and not get_protocol(model.protocol).drive_reverse:
        t.fail("drive_reverse", f"{model.name} has no Drive Mode register to reverse; mirror "
                                "the servo with direction = -1 instead")
    return offset, reverse


def _axes(t: Table, key: str, *, distinct: bool) -> str:
    axes = t.get(key, str)
    if not 1 <= len(axes) <= 3 or any(a not in AXIS_LETTERS for a in axes):
        t.fail(key, f"axes {axes!r} must be 1 to 3 of the letters x, y, z, e.g. \"zy\"")
    if distinct and len(set(axes)) != len(axes):
        t.fail(key, f"axes {axes!r} repeat a letter; name each axis once")
    if any(a == b for a, b in itertools.pairwise(axes)):
        t.fail(key, f"axes {axes!r} turn twice in a row about the same axis; "
                    f"consecutive axes must differ")
    return axes


def _chain_servos(t: Table, axes: str, by_servo, users: dict[str, str], owner: str):
    servos = tuple(t.get("servos", list[str]))
    if len(servos) != len(axes):
        t.fail("servos", f"{len(axes)} axes {axes!r} need {len(axes)} servos, one per axis; "
                         f"got {len(servos)}")
    for servo in servos:
        if servo not in by_servo:
            t.fail("servos", f"unknown servo {servo!r}; define [servos.{servo}] or use one of "
                             f"{', '.join(by_servo)}")
        if servo in users:
            t.fail("servos", f"servo {servo!r} is already driven by {users[servo]}; "
                             f"a servo can serve one joint only")
        users[servo] = owner
    return servos


def _joint(name, t: Table, by_servo, users) -> JointSpec:
    axes = _axes(t, "axes", distinct=False)
    servos = _chain_servos(t, axes, by_servo, users, f"joint {name!r}")
    space = t.get("space", str, default="rotation")
    if space not in SPACES:
        t.fail("space", f"space {space!r} must be one of {', '.join(SPACES)}")
    return JointSpec(name, axes, servos, space, parent=t.get("parent", str, default=None),
                     offset=t.get("offset", "vec3", default=None),
                     tip=t.get("tip", "vec3", default=None))


#: The `parent` that names the figure's base rather than a joint.
BASE = "base"


def _check_parents(joints, tables) -> None:
    """Each `parent` names another joint (or "base"), and no joint carries itself."""
    names = [j.name for j in joints]
    parent_of = {}
    for i, j in enumerate(joints):
        parent = j.parent if j.parent is not None else (names[i - 1] if i else BASE)
        if parent != BASE and parent not in names:
            tables[j.name].fail("parent", f"unknown joint {parent!r}; name one of "
                                          f"{', '.join(names)}, or \"{BASE}\"")
        if parent == j.name:
            tables[j.name].fail("parent", "a joint cannot carry itself; name the joint it "
                                          f"hangs from, or \"{BASE}\"")
        parent_of[j.name] = parent
    for name in names:
        seen, at = [name], parent_of[name]
        while at != BASE:
            if at in seen:
                loop = " -> ".join([*seen[seen.index(at):], at])
                tables[name].fail("parent", f"the parents go round in a loop ({loop}); one "
                                            f"of them must hang from another joint or \"{BASE}\"")
            seen.append(at)
            at = parent_of[at]


def _root(t: Table, by_servo, users) -> RootSpec:
    axes = _axes(t, "axes", distinct=True)
    servos = _chain_servos(t, axes, by_servo, users, "the root")
    scale = tuple(t.get("deg_per_unit", list[float]))
    if len(scale) != len(axes) or 0.0 in scale:
        t.fail("deg_per_unit", f"give one non-zero scale per axis of {axes!r}, got {list(scale)}")
    return RootSpec(axes, servos, scale)


def _figure_urdf(t: Table, path: Path) -> Path | None:
    """[figure] urdf: a URDF of the figure, relative to the profile's folder."""
    urdf = t.get("urdf", str, default=None)
    if urdf is None:
        return None
    found = (path.parent / urdf).resolve()
    if not found.is_file():
        t.fail("urdf", f"no URDF file {str(found)!r}; give its path relative to the profile, "
                       "or remove [figure] urdf to draw the joints' geometry")
    return found


def _safety(t: Table) -> SafetyPolicy:
    actions = {}
    for key, default in (("on_fault", "hold"), ("on_exit", "torque_off")):
        actions[key] = t.get(key, str, default=default)
        if actions[key] not in ACTIONS:
            t.fail(key, f"{actions[key]!r} must be one of {', '.join(ACTIONS)}")
    stall_ms = t.get("stall_timeout_ms", float, default=250.0)
    if not 0 < stall_ms <= MAX_TIMEOUT_MS:
        t.fail("stall_timeout_ms", f"must be over 0 and at most {MAX_TIMEOUT_MS:g} ms (a longer "
                                   f"stall is no longer caught), got {stall_ms:g}")
    return SafetyPolicy(stall_timeout_s=stall_ms / 1000.0, **actions, **_running_checks(t),
                        on_event=_on_event(t.sub("on_event", EVENTS, default={})))


def _on_event(t: Table) -> Mapping[str, str]:
    """[safety.on_event]: EVENT = "hold" | "torque_off" instead of on_fault. For an
    OFFENDING event the action is the rest of the figure's; the table form
    ``{offending = "torque_off", rest = "hold"}`` says so, and refuses ``offending = "hold"``:
    the servo such a stop is about may be running away."""
    chosen = {}
    for event in t.data:
        if event == "exit":
            t.fail(event, "a normal exit is on_exit's; set [safety] on_exit instead")
        if isinstance(t.data[event], dict):
            entry = t.sub(event, ("offending", "rest"))
            offending = entry.get("offending", str, default="torque_off")
            if event not in OFFENDING:
                if "offending" in entry.data:
                    entry.fail("offending", f"a {event!r} stop is about no servo in particular; "
                                            f"only {', '.join(OFFENDING)} are. Remove the key")
            elif offending != "torque_off":
                entry.fail("offending", (
                    f"{offending!r}: the servo a {event!r} stop names may be running away "
                    "(left in wheel mode, a wrong homing offset), so it is always switched "
                    "off; only \"torque_off\" goes here. Say what the rest of the figure "
                    "does with `rest`"))
            if "rest" not in entry.data:
                continue  # the rest follows on_fault
            action, where, key = entry.get("rest", str), entry, "rest"
        else:
            action, where, key = t.get(event, str), t, event
        if action not in ACTIONS:
            where.fail(key, f"{action!r} must be one of {', '.join(ACTIONS)}")
        chosen[event] = action
    return MappingProxyType(chosen)


def _running_checks(t: Table) -> dict[str, float]:
    """The [safety] keys of the checks on every feedback read (see SafetyPolicy)."""
    margin = t.get("limit_margin_deg", float, default=SafetyPolicy.limit_margin_deg)
    if not 0 <= margin < MAX_ANGLE_DEG:
        t.fail("limit_margin_deg", f"must be 0 or more degrees outside min_deg/max_deg, and "
                                   f"under {MAX_ANGLE_DEG:g} (a turn: no servo gets that far "
                                   f"outside), got {margin:g}")
    error = t.get("tracking_error_deg", float, default=SafetyPolicy.tracking_error_deg)
    if not 0 < error < MAX_ANGLE_DEG:
        t.fail("tracking_error_deg", f"must be a positive number of degrees under "
                                     f"{MAX_ANGLE_DEG:g} (a turn: no servo gets that far from "
                                     f"its goal), got {error:g}")
    tracking_ms = t.get("tracking_timeout_ms", float,
                        default=SafetyPolicy.tracking_timeout_s * 1000.0)
    if not 0 < tracking_ms <= MAX_TIMEOUT_MS:
        t.fail("tracking_timeout_ms", f"must be over 0 and at most {MAX_TIMEOUT_MS:g} ms (an "
                                      f"error held longer is no longer caught), got "
                                      f"{tracking_ms:g}")
    return {"limit_margin_deg": margin, "tracking_error_deg": error,
            "tracking_timeout_s": tracking_ms / 1000.0}


def _cursor(t: Table):
    lo, hi = t.get("box_min", "vec3"), t.get("box_max", "vec3")
    if not all(a < b for a, b in zip(lo, hi, strict=True)):
        t.fail("box_min", f"box_min {list(lo)} must be below box_max {list(hi)} in x, y and z")
    return lo, hi


_SUBTABLE_KEYS = {
    "buses": ("protocol", "port", "baudrate", "feedback_every"),
    "servos": ("bus", "id", "model", "zero", "direction", "min_deg", "max_deg", "max_speed_dps",
               "homing_offset", "drive_reverse"),
    "joints": ("axes", "servos", "space", "parent", "offset", "tip"),
    "root": ("axes", "servos", "deg_per_unit"),
    "safety": ("on_fault", "on_exit", "on_event", "stall_timeout_ms",
               "limit_margin_deg", "tracking_error_deg", "tracking_timeout_ms"),
    "cursor": ("box_min", "box_max"),
}

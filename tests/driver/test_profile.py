"""Rig profiles: the shipped ones load; every malformed one gets its own message."""

from __future__ import annotations

from pathlib import Path

import pytest

from driver.errors import ProfileError
from driver.events import EVENTS
from driver.profile import load_profile
from driver.protocols import MODELS, get_model

SHIPPED = Path(__file__).resolve().parents[2] / "hw_profiles"

BASE = """\
name = "t"

[safety]
on_fault = "hold"
on_exit = "torque_off"
stall_timeout_ms = 50

[cursor]
box_min = [-1, -1, -1]
box_max = [1, 1, 1]

[buses.b]
protocol = "dynamixel2"
port = "/dev/null"
baudrate = 1000000

[servos.pan]
bus = "b"
id = 1
model = "XL430-W250"
zero = 2048
direction = 1
min_deg = -90.0
max_deg = 90.0
max_speed_dps = 300.0

[servos.tilt]
bus = "b"
id = 2
model = "XL430-W250"
zero = 2048
direction = -1
min_deg = -45.0
max_deg = 45.0
max_speed_dps = 300.0

[joints.neck]
axes = "zy"
servos = ["pan", "tilt"]

[input]
device = "spacemouse"
"""


def write(tmp_path, text: str) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


def load_edited(tmp_path, old: str, new: str):
    assert old in BASE, old
    return load_profile(write(tmp_path, BASE.replace(old, new, 1)))


def test_shipped_dxl_figure_matches_the_contract():
    p = load_profile(SHIPPED / "dxl_figure.toml")
    assert [(b.name, b.protocol, b.baudrate) for b in p.buses] == [("body", "dynamixel2", 1_000_000)]
    joints = {j.name: (j.axes, tuple(p.servo(s).id for s in j.servos), j.space) for j in p.joints}
    assert joints == {
        "neck": ("zy", (1, 2), "rotation"), "jaw": ("x", (3,), "angle"),
        "l_shoulder": ("yx", (4, 5), "rotation"), "l_elbow": ("y", (6,), "rotation"),
        "r_shoulder": ("yx", (7, 8), "rotation"), "r_elbow": ("y", (9,), "rotation"),
    }
    models = {s.id: s.model for s in p.servos}
    assert models == {1: "XL430-W250", 2: "XL430-W250", 3: "XL330-M288", 4: "XM430-W350",
                      5: "XM430-W350", 6: "XL430-W250", 7: "XM430-W350", 8: "XM430-W350",
                      9: "XL430-W250"}


def test_shipped_so101_matches_the_contract():
    p = load_profile(SHIPPED / "so101_follower.toml")
    assert [(b.name, b.protocol) for b in p.buses] == [("arm", "feetech-sts")]
    assert [(j.name, j.axes, p.servo(j.servos[0]).id, j.space) for j in p.joints] == [
        ("shoulder_pan", "z", 1, "rotation"), ("shoulder_lift", "y", 2, "rotation"),
        ("elbow_flex", "y", 3, "rotation"), ("wrist_flex", "y", 4, "rotation"),
        ("wrist_roll", "x", 5, "rotation"), ("gripper", "x", 6, "angle"),
    ]
    assert {s.model for s in p.servos} == {"STS3215"}


def test_loaded_values_and_port_override(tmp_path):
    p = load_profile(write(tmp_path, BASE))
    assert p.safety.stall_timeout_s == pytest.approx(0.05)
    # The running checks' defaults.
    assert (p.safety.limit_margin_deg, p.safety.tracking_error_deg,
            p.safety.tracking_timeout_s) == (5.0, 20.0, 0.5)
    assert p.safety.action_for("stall") == "hold" and p.safety.action_for("exit") == "torque_off"
    assert p.cursor_box == ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
    assert p.bus("b").feedback_every == 10
    assert p.input["device"] == "spacemouse"
    tilt = p.servo("tilt")
    assert tilt.tick_limits == (2048 - 512, 2048 + 512)
    assert tilt.angle_to_ticks(45.0) == 2048 - 512
    assert tilt.ticks_to_angle(tilt.angle_to_ticks(12.5)) == pytest.approx(12.5)
    q = p.with_ports({"b": "/dev/pts/7"})
    assert q.bus("b").port == "/dev/pts/7" and p.bus("b").port == "/dev/null"
    with pytest.raises(ProfileError, match="no bus named 'nope'"):
        p.with_ports({"nope": "x"})


def test_frozen(tmp_path):
    p = load_profile(write(tmp_path, BASE))
    with pytest.raises(AttributeError):
        p.name = "other"
    with pytest.raises(TypeError):
        p.input["device"] = "joystick"


def test_model_table():
    assert {m: MODELS[m].model_number for m in MODELS} == {
        "XL430-W250": 1060, "XM430-W350": 1020, "XL330-M288": 1200, "STS3215": 777,
        "AX-12A": 12, "AX-18A": 18, "MX-28": 29, "MX-64": 310, "MX-106": 320,
        "SCS0009": 1284, "SCS15": 1285}
    assert all(m.ticks_per_rev == 4096 and m.max_position_ticks == 4095 for m in MODELS.values()
               if m.protocol in ("dynamixel2", "feetech-sts") or m.name.startswith("MX"))
    # 10 bits over 300 deg (AX, SCS0009) or 200 deg (SCS15).
    assert {n: MODELS[n].ticks_per_rev for n in ("AX-12A", "SCS0009", "SCS15")} == {
        "AX-12A": pytest.approx(1228.8), "SCS0009": pytest.approx(1228.8),
        "SCS15": pytest.approx(1843.2)}
    with pytest.raises(ProfileError, match="unknown servo model 'XL320'; known models: AX-12A, "):
        get_model("XL320")


@pytest.mark.parametrize(("old", "new", "match"), [
    ('name = "t"', 'name = "t', r"rig\.toml: not valid TOML: .*line 1"),
    ('name = "t"', 'nmae = "t"', r"key 'nmae': unknown key 'nmae'; did you mean 'name'\?"),
    ("min_deg = -90.0", "min_dg = -90.0", r"'servos\.pan\.min_dg'.*did you mean 'min_deg'"),
    ('name = "t"', "", r"key 'name': missing required key 'name'"),
    ('name = "t"', 'name = " "', r"key 'name': name is empty; give the rig a name"),
    ("baudrate = 1000000", 'baudrate = 1000000\n[buses.c]\nprotocol = "feetech-sts"\nport = "/dev/null"\nbaudrate = 1000000',
     r"'buses\.c\.port': port '/dev/null' is also bus 'b''s; one adapter is one bus"),
    ("id = 1", 'id = "1"', r"'servos\.pan\.id': expected an integer, got '1'"),
    ("id = 1", "id = true", r"'servos\.pan\.id': expected an integer, got True"),
    ("min_deg = -90.0", 'min_deg = "low"', r"'servos\.pan\.min_deg': expected a finite number, got 'low'"),
    ("max_deg = 90.0", "max_deg = nan", r"'servos\.pan\.max_deg': expected a finite number, got nan"),
    ('servos = ["pan", "tilt"]', 'servos = "pan"', r"'joints\.neck\.servos': expected a list of strings"),
    ("box_min = [-1, -1, -1]", "box_min = [-1, -1]", r"'cursor\.box_min': expected a list of 3 finite numbers"),
    ("box_min = [-1, -1, -1]", "box_min = [-1, 1, -1]", r"'cursor\.box_min': .* must be below box_max"),
    ('model = "XL430-W250"', 'model = "XL999"', r"'servos\.pan\.model': unknown servo model 'XL999'; known models"),
    ('protocol = "dynamixel2"', 'protocol = "dynamixel3"', r"'buses\.b\.protocol': unknown protocol 'dynamixel3'; known protocols: dynamixel1, dynamixel2, feetech-scs, feetech-sts"),
    ("baudrate = 1000000", "baudrate = 0", r"'buses\.b\.baudrate': baudrate must be positive"),
    ("baudrate = 1000000", "baudrate = 1000000\nfeedback_every = 0", r"'buses\.b\.feedback_every': must be 1 to 100"),
    ('model = "XL430-W250"', 'model = "STS3215"', r"'servos\.pan\.model': STS3215 speaks feetech-sts, but bus 'b' is dynamixel2"),
    ("baudrate = 1000000", "baudrate = 250000", r"'buses\.b\.baudrate': XL430-W250 \(servo 'pan'\) does not support baudrate 250000; "
     "use one of"),
    ('bus = "b"', 'bus = "c"', r"'servos\.pan\.bus': unknown bus 'c'; define \[buses\.c\]"),
    ("id = 2", "id = 1", r"'servos\.tilt\.id': id 1 is already used on bus 'b' by servo 'pan'"),
    ("id = 1", "id = 253", r"'servos\.pan\.id': id 253 is outside 0\.\.252 for dynamixel2"),
    ("zero = 2048", "zero = 5000", r"'servos\.pan\.zero': zero 5000 is outside XL430-W250's range 0\.\.4095"),
    ("direction = 1", "direction = 2", r"'servos\.pan\.direction': direction must be 1 or -1"),
    ("max_deg = 90.0", "max_deg = -90.0", r"'servos\.pan\.min_deg': min_deg -90 must be below max_deg -90"),
    ("max_deg = 90.0", "max_deg = 200.0", r"'servos\.pan\.max_deg': 200 deg is tick 4324 .*outside XL430-W250's range 0\.\.4095; narrow the limit or move zero"),
    ("max_speed_dps = 300.0", "max_speed_dps = 400.0", r"'servos\.pan\.max_speed_dps': must be in \(0, 342\], XL430-W250's no-load speed"),
    ('axes = "zy"', 'axes = "zq"', r"'joints\.neck\.axes': axes 'zq' must be 1 to 3 of the letters x, y, z"),
    ('axes = "zy"', 'axes = "zz"', r"'joints\.neck\.axes': axes 'zz' turn twice in a row"),
    ('axes = "zy"', 'axes = "zyx"', r"'joints\.neck\.servos': 3 axes 'zyx' need 3 servos, one per axis; got 2"),
    ('servos = ["pan", "tilt"]', 'servos = ["pan", "tlt"]', r"'joints\.neck\.servos': unknown servo 'tlt'"),
    ('servos = ["pan", "tilt"]', 'servos = ["pan", "tilt"]\nspace = "euler"', r"'joints\.neck\.space': space 'euler' must be one of rotation, angle"),
    ('servos = ["pan", "tilt"]', 'servos = ["pan", "tilt"]\n[joints.head]\naxes = "z"\nservos = ["pan"]', r"'joints\.head\.servos': servo 'pan' is already driven by joint 'neck'"),
    ('axes = "zy"\nservos = ["pan", "tilt"]', 'axes = "z"\nservos = ["pan"]', r"'servos\.tilt': servo is not driven by any joint or the root"),
    ('on_fault = "hold"', 'on_fault = "brake"', r"'safety\.on_fault': 'brake' must be one of hold, torque_off"),
    ("stall_timeout_ms = 50", "stall_timeout_ms = 0",
     r"'safety\.stall_timeout_ms': must be over 0 and at most 10000 ms"),
    # Values that would switch a check off, quietly: each refused, naming the bound.
    ("stall_timeout_ms = 50", "stall_timeout_ms = 1e12",
     r"'safety\.stall_timeout_ms': must be over 0 and at most 10000 ms \(a longer stall is "
     r"no longer caught\), got 1e\+12"),
    ("stall_timeout_ms = 50", "stall_timeout_ms = 50\ntracking_timeout_ms = 1e9",
     r"'safety\.tracking_timeout_ms': must be over 0 and at most 10000 ms"),
    ("stall_timeout_ms = 50", "stall_timeout_ms = 50\ntracking_error_deg = 1e6",
     r"'safety\.tracking_error_deg': must be a positive number of degrees under 360"),
    ("stall_timeout_ms = 50", "stall_timeout_ms = 50\nlimit_margin_deg = 400",
     r"'safety\.limit_margin_deg': must be 0 or more degrees .* under 360"),
    ("baudrate = 1000000", "baudrate = 1000000\nfeedback_every = 100000000",
     r"'buses\.b\.feedback_every': must be 1 to 100 \(ticks between feedback reads, on which "
     r"the running checks act\), got 100000000"),
    ("stall_timeout_ms = 50", "stall_timeout_ms = 50\nlimit_margin_deg = -1",
     r"'safety\.limit_margin_deg': must be 0 or more degrees outside min_deg/max_deg, .*got -1"),
    ("stall_timeout_ms = 50", "stall_timeout_ms = 50\ntracking_error_deg = 0",
     r"'safety\.tracking_error_deg': must be a positive number of degrees .*got 0"),
    ("stall_timeout_ms = 50", 'stall_timeout_ms = 50\ntracking_error_deg = "big"',
     r"'safety\.tracking_error_deg': expected a finite number, got 'big'"),
    ("stall_timeout_ms = 50", "stall_timeout_ms = 50\ntracking_timeout_ms = -5",
     r"'safety\.tracking_timeout_ms': must be over 0 .*got -5"),
    ("stall_timeout_ms = 50", "stall_timeout_ms = 50\ntracking_timout_ms = 300",
     r"'safety\.tracking_timout_ms': unknown key 'tracking_timout_ms'; did you mean "
     r"'tracking_timeout_ms'\?"),
    ("stall_timeout_ms = 50", "stall_timeout_ms = 50\nlimit_margin = 3",
     r"'safety\.limit_margin': unknown key 'limit_margin'; did you mean 'limit_margin_deg'\?"),
    # [safety.on_event]: the servo an out_of_limits, tracking or fault stop is about is
    # always switched off; a profile cannot ask to hold it.
    ("stall_timeout_ms = 50", 'stall_timeout_ms = 50\n[safety.on_event]\n'
     'out_of_limits = {offending = "hold", rest = "hold"}',
     r"'safety\.on_event\.out_of_limits\.offending': 'hold': the servo a 'out_of_limits' stop "
     r"names may be running away .* so it is always switched off; only \"torque_off\" goes here"),
    ("stall_timeout_ms = 50", 'stall_timeout_ms = 50\n[safety.on_event]\n'
     'tracking = {offending = "hold"}', r"'safety\.on_event\.tracking\.offending': 'hold'"),
    ("stall_timeout_ms = 50", 'stall_timeout_ms = 50\n[safety.on_event]\n'
     'stall = {offending = "torque_off"}',
     r"'safety\.on_event\.stall\.offending': a 'stall' stop is about no servo in particular"),
    ("stall_timeout_ms = 50", 'stall_timeout_ms = 50\n[safety.on_event]\nexit = "hold"',
     r"'safety\.on_event\.exit': a normal exit is on_exit's; set \[safety\] on_exit instead"),
    ("stall_timeout_ms = 50", 'stall_timeout_ms = 50\n[safety.on_event]\nstal = "torque_off"',
     r"'safety\.on_event\.stal': unknown key 'stal'; did you mean 'stall'\?"),
    ("stall_timeout_ms = 50", 'stall_timeout_ms = 50\n[safety.on_event]\nestop = "brake"',
     r"'safety\.on_event\.estop': 'brake' must be one of hold, torque_off"),
    ("stall_timeout_ms = 50", 'stall_timeout_ms = 50\n[safety.on_event]\n'
     'fault = {rest = "limp"}', r"'safety\.on_event\.fault\.rest': 'limp' must be one of"),
])
def test_each_error_names_file_and_key(tmp_path, old, new, match):
    with pytest.raises(ProfileError, match=match) as info:
        load_edited(tmp_path, old, new)
    assert str(tmp_path / "rig.toml") in str(info.value)


def test_no_buses(tmp_path):
    text = BASE.replace('[buses.b]\nprotocol = "dynamixel2"\nport = "/dev/null"\nbaudrate = 1000000\n',
                        "[buses]\n")
    with pytest.raises(ProfileError, match=r"key 'buses': no entries; add at least one \[buses\.NAME\]"):
        load_profile(write(tmp_path, text))


def test_bus_entry_not_a_table(tmp_path):
    text = BASE.replace("[buses.b]", "[buses]\nc = 3\n[buses.b]")
    with pytest.raises(ProfileError, match=r"key 'buses\.c': expected a table \[buses\.c\]"):
        load_profile(write(tmp_path, text))


def test_a_file_that_is_not_utf8_or_not_readable_is_named(tmp_path):
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(BASE.replace('name = "t"', 'name = "\u00e9tude"').encode("latin-1"))
    with pytest.raises(ProfileError, match=rf"^{latin1}: not UTF-8 text \(byte 0xe9 at offset "
                                           r"\d+\); save the file as UTF-8"):
        load_profile(latin1)
    with pytest.raises(ProfileError, match=rf"^{tmp_path}: cannot read the profile \(.*\); "
                                           r"give the path of a TOML file"):
        load_profile(tmp_path)  # a directory


@pytest.mark.parametrize(("new", "match"), [
    ("bogus = 1", r"key 'input\.bogus': unknown key 'bogus'"),
    ('mode = "warp"', r"key 'input\.mode': unknown mode 'warp'"),
    ("[input.axes.z]\ngain = true", r"key 'input\.axes\.z\.gain': expected a number"),
])
def test_a_broken_input_table_fails_at_load(tmp_path, new, match):
    with pytest.raises(ProfileError, match=match) as info:
        load_edited(tmp_path, 'device = "spacemouse"', new)
    assert info.value.path == str(tmp_path / "rig.toml")


def test_missing_file(tmp_path):
    with pytest.raises(ProfileError, match=r"missing\.toml: no such profile file"):
        load_profile(tmp_path / "missing.toml")


ROOT = """
[servos.lift]
bus = "b"
id = 3
model = "XM430-W350"
zero = 2048
direction = 1
min_deg = -170.0
max_deg = 170.0
max_speed_dps = 200.0

[root]
axes = "z"
servos = ["lift"]
deg_per_unit = [360.0]
"""


def test_root_mapping(tmp_path):
    p = load_profile(write(tmp_path, BASE.replace("[input]", ROOT + "\n[input]")))
    assert (p.root.axes, p.root.servos, p.root.deg_per_unit) == ("z", ("lift",), (360.0,))


@pytest.mark.parametrize(("old", "new", "match"), [
    ('axes = "z"\nservos = ["lift"]', 'axes = "zz"\nservos = ["lift", "lift"]', r"'root\.axes': axes 'zz' repeat a letter"),
    ("deg_per_unit = [360.0]", "deg_per_unit = [0.0]", r"'root\.deg_per_unit': give one non-zero scale per axis"),
    ('servos = ["lift"]', 'servos = ["pan"]', r"'root\.servos': servo 'pan' is already driven by joint 'neck'"),
    ("deg_per_unit = [360.0]", "deg_per_unit = [360.0]\nscale = 1", r"'root\.scale': unknown key"),
])
def test_root_errors(tmp_path, old, new, match):
    text = BASE.replace("[input]", ROOT.replace(old, new) + "\n[input]")
    with pytest.raises(ProfileError, match=match):
        load_profile(write(tmp_path, text))


def test_the_profiles_page_example_loads(tmp_path):
    page = (SHIPPED.parent / "docs" / "profiles.md").read_text()
    example = page.split("```toml\n", 1)[1].split("```", 1)[0]
    p = load_profile(write(tmp_path, example))
    assert [j.name for j in p.joints] == ["neck"] and p.root.servos == ("lift",)
    assert p.servo("neck_tilt").direction == -1


def test_safety_on_event_sets_single_events_and_the_rest_of_others(tmp_path):
    text = BASE.replace("stall_timeout_ms = 50", 'stall_timeout_ms = 50\n[safety.on_event]\n'
                        'stall = "torque_off"\nestop = "torque_off"\n'
                        'out_of_limits = {offending = "torque_off", rest = "torque_off"}\n'
                        'tracking = {offending = "torque_off"}')
    safety = load_profile(write(tmp_path, text)).safety
    assert {e: safety.action_for(e) for e in EVENTS} == {
        "fault": "hold", "stall": "torque_off", "servo_late": "hold", "estop": "torque_off",
        "interrupt": "hold", "limit": "hold", "out_of_limits": "torque_off",
        "torque_lost": "hold", "tracking": "hold", "exit": "torque_off"}
    assert load_profile(write(tmp_path, BASE)).safety.on_event == {}


def test_the_running_checks_are_set_in_safety(tmp_path):
    text = BASE.replace("stall_timeout_ms = 50", "stall_timeout_ms = 50\nlimit_margin_deg = 0\n"
                        "tracking_error_deg = 7.5\ntracking_timeout_ms = 120")
    safety = load_profile(write(tmp_path, text)).safety
    assert (safety.limit_margin_deg, safety.tracking_error_deg) == (0.0, 7.5)
    assert safety.tracking_timeout_s == pytest.approx(0.12)

"""End-to-end fixtures: the shipped figure profile on a simulated bus, driven by the real
driver through the real SDKs and a pty. Nothing here stands in for a part of the product."""

from __future__ import annotations

import contextlib
import functools
import re
import time
from pathlib import Path

import numpy as np
import pytest

from driver.bus import RigBus, ServoBus
from driver.cli.sim import parse_servo
from driver.input import open_source
from driver.input.devices import FakeClock
from driver.kinematics import joint_rotation
from driver.profile import load_profile
from driver.session import input_config
from driver.simlaunch import configured_registers
from sim import SimulatedBus, running_buses
from spatialkey import KeyframeSet
from tests.sim.helpers import fresh, fresh_in, served_together

ROOT = Path(__file__).resolve().parents[2]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"

# Poses (servo angles, degrees) at cursor positions; servos not named are at 0.
POSES = {
    "left": ([-0.8, 0.0, 0.0], {"neck_pan": -30.0, "jaw": 5.0, "l_elbow": 20.0,
                                "l_shoulder_pitch": -20.0}),
    "right": ([0.8, 0.0, 0.0], {"neck_pan": 30.0, "jaw": 30.0, "l_elbow": 90.0,
                                "r_shoulder_roll": -30.0}),
    "up": ([0.0, 0.8, 0.0], {"neck_tilt": 20.0, "l_shoulder_roll": 40.0, "r_elbow": 45.0}),
    "front": ([0.0, 0.0, 0.8], {"r_elbow": 60.0, "neck_tilt": -10.0}),
}


def factory_bus(protocol: str, *servos: str, name: str = "bus") -> SimulatedBus:
    """Servos as they come out of the box (``ID:MODEL``; ids may repeat) on one simulated
    line, as `spatialkey sim serve --factory` serves them (not started yet)."""
    return SimulatedBus(protocol, [parse_servo(s) for s in servos], factory=True, name=name)


def walk_pan_then_tilt(run, line) -> None:
    """The rest of `setup`'s walk of a pan/tilt pair (ids 11 and 12 out of the box, `run`
    a `tests.cli_run.Scripted` on it) once only pan is connected: pan renumbered to 1,
    then pan unplugged and tilt plugged in, tilt renumbered to 2, the walk ending well."""
    run.until("pan: id 11 -> 1")
    run.until("connect only `tilt`")
    line.inject("absent", 1)  # pan unplugged, tilt plugged in
    line.clear_faults(12)
    run.send()
    run.until("tilt: id 12 -> 2")
    assert run.finish() == 0, run.seen


@pytest.fixture(scope="module")
def served(request):
    """The lines of the requesting module (its ``_lines()``: {name: a `SimulatedBus` not
    started}), each its own pty and servos, served by one simulator process."""
    with served_together(request.module._lines()) as lines:
        yield lines


@pytest.fixture
def fresh_line(served):
    """``fresh_line(NAME)``: the module's line NAME (`served`), fresh for this test
    (`fresh`): every servo as it started (ids, rates, EEPROM, plugged in), every fault
    cleared."""
    return functools.partial(fresh_in, served)


@pytest.fixture(autouse=True)
def no_leaks():
    """Fails a test that leaves a bus open or a simulator running (ones that a wider
    fixture, such as a module's shared simulator, had running before it are not its)."""
    before = set(map(id, ServoBus.open_buses)) | set(map(id, running_buses()))
    yield
    buses = [bus for bus in ServoBus.open_buses if id(bus) not in before]
    sims = [sim for sim in running_buses() if id(sim) not in before]
    for bus in buses:
        bus.close()
    for sim in sims:
        sim.stop()
    assert not buses and not sims, f"test left open: {buses} {sims}"


def figure_profile(tmp_path: Path, *, on_fault: str = "hold", on_exit: str = "torque_off",
                   stall_timeout_ms: float = 2000.0, port: str | None = None, extra: str = ""):
    """The shipped figure with its safety section (and port) rewritten.

    Tests that are not about stalls use a long stall timeout: the CI machine is shared
    and a 100 ms scheduling hiccup is not what they test."""
    text = FIGURE.read_text()
    text = re.sub(r'on_fault = "\w+"', f'on_fault = "{on_fault}"', text)
    text = re.sub(r'on_exit = "\w+"', f'on_exit = "{on_exit}"', text)
    text = re.sub(r"stall_timeout_ms = \d+", f"stall_timeout_ms = {stall_timeout_ms:g}", text)
    if port is not None:
        text = text.replace('port = "/dev/ttyUSB0"', f'port = "{port}"')
    path = tmp_path / "figure.toml"
    path.write_text(text + extra)
    return load_profile(path)


#: Reply timeout margin for the tests' buses: generous, because several test runs may
#: share the 2-core CI machine with their simulators (the product's default is 25 ms).
SLACK_MS = 250.0

#: Stall timeout for the tests about stalls, which a busy input poll makes (`BusyHost`): over
#: SLACK_MS, so a reply the bus still takes in time (the simulator answering 120 ms late on
#: a loaded machine) is no tick late enough to stop the run as servo_late first, as it did
#: at 100 ms.
STALL_MS = 400


def rig_bus(profile, sim: SimulatedBus, slack_ms: float | None = SLACK_MS) -> RigBus:
    """A RigBus for the profile on the simulator `sim` (not yet connected); `slack_ms`
    None: the product's own reply timeouts."""
    return RigBus(profile.with_ports({"body": sim.port}), timeout_slack_ms=slack_ms)


def _figure_sim(profile) -> SimulatedBus:
    """The profile's one bus as a simulator, not started."""
    (bus,) = profile.buses
    return SimulatedBus(bus.protocol, {s.id: s.model for s in profile.servos},
                        baudrate=bus.baudrate, name=bus.name)


def _set_up(sim: SimulatedBus, profile, configured: bool) -> SimulatedBus:
    for servo_id, values in (configured_registers(profile, sim.name) if configured
                             else {}).items():
        for field, value in values.items():
            sim.poke(servo_id, field, value)
    return sim


def start_sim(profile, configured: bool = True) -> SimulatedBus:
    """The profile's one bus, simulated and set up as `configure` leaves it (as --sim's), or
    (`configured` False) with its servos' own limits as they come, for configure to set."""
    return _set_up(_figure_sim(profile).start(), profile, configured)


@pytest.fixture(scope="module")
def shared_sim():
    """One simulator of the shipped figure's bus for a module's tests, which take it fresh
    through `fresh_sim`."""
    sim = _figure_sim(load_profile(FIGURE)).start()
    try:
        yield sim  # running before each test began: `no_leaks` does not count it
    finally:
        sim.stop()


@contextlib.contextmanager
def fresh_sim(shared: SimulatedBus, profile, configured: bool = True):
    """`start_sim`'s bus, on the module's `shared_sim` (`tests.sim.helpers.fresh`: every servo
    as it started, every fault cleared, a vanished port started again) rather than a new
    process; left running for the next test. The profile must be the shipped figure's bus."""
    (bus,) = profile.buses
    assert (bus.protocol, bus.baudrate, bus.name) == (shared.protocol, shared.baudrate,
                                                        shared.name), bus
    assert [(s.id, s.model) for s in profile.servos] == [(i, m) for i, m, _ in shared.servos]
    fresh([shared])
    yield _set_up(shared, profile, configured)


def keyset(profile, joints=None, poses=POSES) -> KeyframeSet:
    """Keys made from servo angles through the profile's kinematics."""
    joints = joints or [j.name for j in profile.joints]
    kset = KeyframeSet(tuple(joints))
    for name, (cursor, angles) in poses.items():
        rotations = {j: joint_rotation(profile.joint(j).axes,
                                       [angles.get(s, 0.0) for s in profile.joint(j).servos])
                     for j in joints}
        kset = kset.add(name, cursor, rotations)
    return kset


def hold_script(tmp_path: Path, cursor, name="hold.csv") -> str:
    path = tmp_path / name
    path.write_text("t,x,y,z\n0,{},{},{}\n".format(*cursor))
    return str(path)


class SimClock(FakeClock):
    """Loop time that advances only when the loop sleeps: ticks land at exact times,
    so two runs on the same inputs are comparable tick for tick."""

    def sleep(self, dt_s: float) -> None:
        self.tick(max(dt_s, 1e-5))


def angles_of(profile, ticks: dict[str, int]) -> np.ndarray:
    return np.array([s.ticks_to_angle(ticks[s.name]) for s in profile.servos])


class BusyHost:
    """figure8, whose `at_poll`-th poll takes `busy_s` of the host's own time (a busy
    machine; a late servo would make the time go in a bus call instead)."""

    def __init__(self, profile, at_poll=50, busy_s=STALL_MS / 1000 + 0.1):
        self.source, self.polls = open_source("figure8", input_config(profile)), 0
        self.at_poll, self.busy_s = at_poll, busy_s
        self.kind, self.description, self.estop = "figure8", "", ""

    def poll(self, now_s):
        self.polls += 1
        if self.polls == self.at_poll:
            time.sleep(self.busy_s)
        return self.source.poll(now_s)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.source.close()

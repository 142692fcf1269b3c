"""RigBus ticking several buses from one thread (`transport.replies_in`): a figure of four
buses in three protocols, through the real SDKs over the simulator's ptys, with faults on
one bus while the others go on."""

from __future__ import annotations

import termios
import time

import pytest

from driver.bus import FeedbackTimeout, RigBus
from driver.bus import transport as transport_module
from driver.errors import PortError, SafetyStop
from driver.profile import load_profile
from sim import SimulatedBus
from tests.sim.helpers import fresh, start_all, wait_for

# bus: (protocol, model, ids, zero). The AX-12A has no group read in Protocol 1.0 (READ in
# turn); the MX-28 is read by one BULK_READ; the XL430 by Fast Sync Read; the STS by SYNC_READ.
BUSES = {
    "body": ("dynamixel2", "XL430-W250", (1, 2, 3), 2048),
    "arm": ("feetech-sts", "STS3215", (1, 2), 2048),
    "head": ("dynamixel1", "AX-12A", (1, 2), 512),
    "neck": ("dynamixel1", "MX-28", (4, 5), 2048),
}
SERVO = """
[servos.{bus}_{id}]
bus = "{bus}"
id = {id}
model = "{model}"
zero = {zero}
direction = 1
min_deg = -60.0
max_deg = 60.0
max_speed_dps = 200.0

[joints.{bus}_{id}_joint]
axes = "z"
servos = ["{bus}_{id}"]
"""
NAMES = [f"{bus}_{i}" for bus, (_, _, ids, _) in BUSES.items() for i in ids]
# Four simulators and their client on 2 shared cores: reply timeouts with room for a busy
# host, so that only the faults injected here are timeouts.
SLACK_MS = 150.0


@pytest.fixture(scope="module")
def four_sims(tmp_path_factory):
    """The profile's file, and the four buses' simulators (one process each), started
    together for the module; `figure` gives each test fresh servos on them."""
    text = 'name = "four_buses"\n' + "".join(
        f'[buses.{bus}]\nprotocol = "{protocol}"\nport = "unset-{bus}"\nbaudrate = 1000000\n'
        for bus, (protocol, *_) in BUSES.items()) + "".join(
        SERVO.format(bus=bus, id=i, model=model, zero=zero)
        for bus, (_, model, ids, zero) in BUSES.items() for i in ids)
    path = tmp_path_factory.mktemp("four_buses") / "four_buses.toml"
    path.write_text(text)
    sims = {bus: SimulatedBus(protocol, dict.fromkeys(ids, model), name=bus)
            for bus, (protocol, model, ids, _) in BUSES.items()}
    start_all(sims.values())
    try:
        yield load_profile(path), sims
    finally:
        for sim in sims.values():
            sim.stop()


@pytest.fixture
def figure(four_sims):
    """A profile of the four buses on their simulators, and the simulators by bus: every
    servo fresh, every fault cleared (`sim.SimulatedBus.reset`)."""
    profile, sims = four_sims
    fresh(sims.values())
    return profile.with_ports({b: s.port for b, s in sims.items()}), sims


def _vmin(rig) -> dict[str, int]:
    return {name: termios.tcgetattr(bus._link.port.ser.fileno())[6][termios.VMIN]
            for name, bus in rig.buses.items()}


def test_a_figure_of_three_protocols_ticks_every_bus_by_name(figure):
    profile, sims = figure
    with RigBus(profile, timeout_slack_ms=SLACK_MS) as rig:
        vmin = _vmin(rig)
        rig.set_torque(on=True)
        zero = {s.name: s.zero_ticks for s in profile.servos}
        goals = {n: z + (40 if k % 2 else -40) for k, (n, z) in enumerate(zero.items())}
        before = rig.stats
        rig.begin_feedback()
        ticks = 0
        while True:  # the live loop's order: write (taking in the replies), finish, begin
            rig.write_goals(goals)
            got = rig.finish_feedback()
            assert list(got) == NAMES
            ticks += 1
            if all(abs(got[n].position_ticks - g) <= 2 for n, g in goals.items()) or ticks > 400:
                break
            rig.begin_feedback()
        assert ticks <= 400, {n: f.position_ticks for n, f in got.items()}
        for name, after in rig.stats.items():  # one read and one write a tick, none retried
            assert after.sync_reads - before[name].sync_reads == ticks
            assert after.sync_writes - before[name].sync_writes == ticks
            assert after.retries == before[name].retries
        assert rig.late == ()
        # The wait for whole replies left every port as the SDKs need it.
        assert _vmin(rig) == vmin
        assert [sims["head"].peek(i, "goal_position") for i in (1, 2)] == [
            goals["head_1"], goals["head_2"]]


@pytest.mark.parametrize("bus", ["body", "arm", "head", "neck"])
def test_a_servo_lost_on_one_bus_is_named_and_every_other_bus_read(figure, bus):
    profile, sims = figure
    lost = BUSES[bus][2][-1]
    with RigBus(profile, timeout_slack_ms=SLACK_MS) as rig:
        vmin = _vmin(rig)
        sims[bus].inject("absent", servo_id=lost)
        rig.begin_feedback()
        rig.write_goals({s.name: s.zero_ticks for s in profile.servos})  # still written everywhere
        with pytest.raises(FeedbackTimeout, match=rf"bus '{bus}' servo {lost}: servo\(s\) "
                                                  rf"{lost} \({bus}_{lost}\) gave no valid"):
            rig.finish_feedback()
        with pytest.raises(FeedbackTimeout) as info:
            rig.read_feedback()
        assert set(info.value.by_name) == set(NAMES) - {f"{bus}_{lost}"}
        assert rig.stats[bus].retries > 0
        assert all(s.retries == 0 for b, s in rig.stats.items() if b != bus)
        assert all(sims[s.bus].peek(s.id, "goal_position") == s.zero_ticks
                   for s in profile.servos if s.name != f"{bus}_{lost}")
        sims[bus].clear_faults()
        assert list(rig.read_feedback()) == NAMES  # the line settled; all answer again
        assert _vmin(rig) == vmin


def test_a_reply_timeout_on_one_bus_holds_up_only_that_bus(figure):
    profile, sims = figure
    delay_s = 0.6  # far past its reply timeout
    with RigBus(profile, timeout_slack_ms=SLACK_MS) as rig:
        sims["arm"].inject("delay_reply", servo_id=1, delay_s=delay_s)
        start = time.monotonic()
        with pytest.raises(FeedbackTimeout, match=r"bus 'arm' servo 1: .*arm_1") as info:
            rig.read_feedback()
        elapsed_s = time.monotonic() - start
        # Who is named late depends on when the delayed replies land among the retries
        # (`Transport.settle`); every other bus was read whole.
        assert set(info.value.by_name) >= {n for n in NAMES if not n.startswith("arm")}
        assert 1 in info.value.missing_ids
        # The read's timeout and arm_1's retries (each a timeout, the line left to go
        # quiet between), not any other bus's: bounded by the retries, not by the delay.
        assert elapsed_s < 3 * delay_s + 2.0
        assert rig.stats["arm"].timeouts >= 3 and rig.stats["body"].timeouts == 0
        sims["arm"].clear_faults()
        time.sleep(delay_s + 0.1)  # the delayed replies have all come out
        assert list(rig.read_feedback()) == NAMES
        assert rig.late == ()


def test_a_port_lost_with_a_read_in_flight_fails_that_bus_and_reads_the_others(figure):
    profile, sims = figure
    with RigBus(profile, timeout_slack_ms=SLACK_MS) as rig:
        rig.begin_feedback()
        sims["neck"].inject("vanish_port")
        with pytest.raises(PortError, match=r"bus 'neck'") as info:
            rig.finish_feedback()
        assert set(info.value.by_name) == {n for n in NAMES if not n.startswith("neck")}
        with pytest.raises(PortError, match=r"bus 'neck'"):  # the failure sticks
            rig.write_goals({s.name: s.zero_ticks for s in profile.servos})
        # The other buses' goals went out all the same.
        assert wait_for(lambda: sims["body"].peek(1, "goal_position") == 2048)


def test_a_goal_refused_while_reads_are_in_flight_moves_nothing(figure):
    profile, sims = figure
    with RigBus(profile, timeout_slack_ms=SLACK_MS) as rig:
        rig.begin_feedback()
        time.sleep(0.05)  # every request is in (and answered): count from here
        before = {b: s.stats()["packets_in"] for b, s in sims.items()}
        goals = {s.name: s.zero_ticks for s in profile.servos} | {"neck_5": 4000}
        with pytest.raises(SafetyStop, match=r"bus 'neck' servo 5 \(neck_5\): goal 4000"):
            rig.write_goals(goals)
        assert {b: s.stats()["packets_in"] for b, s in sims.items()} == before
        assert list(rig.finish_feedback()) == NAMES  # the reads in flight are intact


def test_without_termios_each_bus_waits_for_its_own_replies(figure, monkeypatch):
    """Where a port cannot be told to wake for whole replies (Windows has no termios),
    each bus's collect waits as it would alone: slower, the same results."""
    profile, _ = figure
    monkeypatch.setattr(transport_module, "termios", None)
    with RigBus(profile, timeout_slack_ms=SLACK_MS) as rig:
        for _ in range(3):
            rig.begin_feedback()
            rig.write_goals({s.name: s.zero_ticks for s in profile.servos})
            assert list(rig.finish_feedback()) == NAMES
        assert all(s.retries == 0 for s in rig.stats.values())


def test_faults_on_several_buses_raise_the_first_in_the_profile_with_the_others_noted(figure):
    """The AX bus (read in turn) is collected before the others, whose replies are still
    coming in; what is raised does not depend on that."""
    profile, sims = figure
    with RigBus(profile, timeout_slack_ms=SLACK_MS) as rig:
        sims["head"].inject("absent", servo_id=2)
        sims["body"].inject("absent", servo_id=3)
        with pytest.raises(FeedbackTimeout, match=r"bus 'body' servo 3") as info:
            rig.read_feedback()
        assert any("bus 'head' servo 2" in note for note in info.value.__notes__)
        assert set(info.value.by_name) == set(NAMES) - {"head_2", "body_3"}


def test_a_port_wakes_select_only_once_it_holds_the_replies_whole():
    """The kernel's side of `replies_in`, on a pty opened by pyserial as the SDKs open
    theirs: with VMIN set, select stays asleep through a partial reply, wakes when it is
    whole, and the port's own settings come back for the SDK's reads."""
    import os
    import pty
    import select
    from types import SimpleNamespace

    import serial

    master, slave = pty.openpty()
    port = serial.Serial(os.ttyname(slave), 1_000_000, timeout=0.001)
    try:
        fd = port.fileno()
        settings = termios.tcgetattr(fd)
        whole = transport_module._WholeReplies()
        with whole:
            assert whole.watch(SimpleNamespace(ser=port), 10) == fd
            os.write(master, b"12345")
            assert select.select([fd], [], [], 0.05)[0] == []
            os.write(master, b"67890")
            assert select.select([fd], [], [], 1.0)[0] == [fd]
        assert termios.tcgetattr(fd) == settings  # released on leaving, as pyserial set it
        assert port.read(10) == b"1234567890"
        # A reply longer than VMIN can say (one byte) wakes at 255; its collect reads on.
        with whole:
            whole.watch(SimpleNamespace(ser=port), 300)
            assert termios.tcgetattr(fd)[6][termios.VMIN] == 255
        assert termios.tcgetattr(fd) == settings
    finally:
        port.close()
        os.close(master)
        os.close(slave)

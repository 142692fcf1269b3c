"""Outside clients nobody here wrote, from PyPI, against the simulator through a real pty:
pypot's `DxlIO` (the Poppy project's, Protocol 1.0), pyax12 (Protocol 1.0, sends, waits a
fixed time, reads what came), dynamixel-python's `dxl2.v1` and `dxl2.v2` (Protocol 1.0
and 2.0) and feetech-cli's `PacketHandler` (Feetech SCS, big-endian, and STS).

A client that flushes its port's output (TCOFLUSH) straight after a write that gets no
reply can discard that write on a pty before the kernel has handed it over
(docs/simulator.md); pypot does so before every packet. The pypot tests here wait for the
simulator to have each such packet before the next call, as the bus's wire time would
on hardware, and check everything the client asked for was done.
"""

from __future__ import annotations

import pytest
import serial

from sim import SimulatedBus
from sim.pty import FLUSH_READ
from tests.sim.helpers import fresh, wait_for

P1_SERVOS = {1: "AX-12A", 2: "MX-28", 3: "AX-18A", 4: "MX-64"}
_LOADED_S = 10.0  # a wait for the simulator on a machine at load 4
# A client's own wait for a reply, which each id that is not there waits out: room for a
# reply the host held back (up to 41 ms at load 4 beside other test runs, docs/simulator.md).
_REPLY_TIMEOUT_S = 0.25


def _landed(bus: SimulatedBus, packets: int) -> None:
    """Wait until the simulator has received `packets` packets in all."""
    assert wait_for(lambda: bus.stats()["packets_in"] >= packets, _LOADED_S), (
        f"the simulator got {bus.stats()['packets_in']} packets, expected {packets}")


@pytest.fixture(scope="module")
def p1_sim():
    with SimulatedBus("dynamixel1", P1_SERVOS) as bus:
        yield bus


@pytest.fixture
def p1_bus(p1_sim):
    """The Protocol 1.0 bus, its servos fresh for each test (`SimulatedBus.reset`)."""
    fresh([p1_sim])
    return p1_sim


# --- pypot ---------------------------------------------------------------------------------

@pytest.fixture
def pypot_io(p1_bus):
    dxl = pytest.importorskip("pypot.dynamixel")
    io = dxl.DxlIO(p1_bus.port, baudrate=1_000_000, timeout=_REPLY_TIMEOUT_S)
    yield io
    io.close()


def _after_write(bus: SimulatedBus, call, *args) -> None:
    """A call that sends one packet with no reply, and the wait for it to land."""
    before = bus.stats()["packets_in"]
    call(*args)
    _landed(bus, before + 1)


def test_pypot_scans_and_names_each_model(pypot_io):
    ids = pypot_io.scan(range(1, 8))
    assert ids == [1, 2, 3, 4]
    assert pypot_io.get_model(ids) == ("AX-12", "MX-28", "AX-18", "MX-64")


def test_pypot_torque_and_goal_rounds_are_all_applied(pypot_io, p1_bus):
    ids = [1, 2, 3, 4]
    for k in range(8):
        goal_deg = 20.0 if k % 2 else -20.0
        _after_write(p1_bus, pypot_io.enable_torque, ids)
        assert pypot_io.is_torque_enabled(ids) == (True,) * 4
        _after_write(p1_bus, pypot_io.set_goal_position, dict.fromkeys(ids, goal_deg))
        got = pypot_io.get_goal_position(ids)
        assert all(abs(g - goal_deg) < 0.5 for g in got), got
        _after_write(p1_bus, pypot_io.disable_torque, ids)
        assert pypot_io.is_torque_enabled(ids) == (False,) * 4, f"round {k}"


def test_pypot_change_id_there_and_back(pypot_io, p1_bus):
    _after_write(p1_bus, pypot_io.change_id, {2: 12})
    assert pypot_io.scan([1, 2, 3, 4, 12]) == [1, 3, 4, 12]
    _after_write(p1_bus, pypot_io.change_id, {12: 2})
    assert pypot_io.scan([1, 2, 3, 4, 12]) == [1, 2, 3, 4]
    assert {s["id"] for s in p1_bus.state()} == {1, 2, 3, 4}


def test_the_simulator_hears_a_client_flush_its_port(pypot_io, p1_bus):
    """pypot flushes both ways before every packet: the simulator, in packet mode, sees
    the first of them, then stops watching (`sim.pty`) and still hears every packet."""
    assert p1_bus.stats()["client_flushes_output"] is False  # fresh: not seen yet
    assert pypot_io.ping(1) and pypot_io.ping(2) and pypot_io.ping(3)
    stats = p1_bus.stats()
    assert stats["client_flushes_output"] is True
    assert stats["client_input_flushes"] >= 1
    assert stats["packets_in"] == 3 and stats["checksum_errors"] == 0
    assert FLUSH_READ == 1  # Linux's TIOCPKT_FLUSHREAD


# --- pyax12 --------------------------------------------------------------------------------

@pytest.fixture
def pyax12_conn(p1_bus):
    connection = pytest.importorskip("pyax12.connection")
    # Its own fixed wait for a reply (20 ms by default), with room for a machine at load 4
    # (the host alone has held a reply back 41 ms there: docs/simulator.md).
    conn = connection.Connection(port=p1_bus.port, baudrate=1_000_000, waiting_time=0.25)
    yield conn
    conn.close()


def test_pyax12_scans_and_reads_each_servo(pyax12_conn):
    assert list(pyax12_conn.scan(bytes(range(1, 7)))) == [1, 2, 3, 4]
    assert [pyax12_conn.get_model_number(i) for i in (1, 2, 3, 4)] == [12, 29, 18, 310]
    assert pyax12_conn.get_present_position(1) == 512  # an AX's middle, 10 bits
    assert pyax12_conn.get_present_position(2) == 2048  # an MX's, 12 bits


def test_pyax12_goto_moves_the_servo(pyax12_conn, p1_bus):
    pyax12_conn.write_data(1, 24, bytes([1]))  # Torque Enable
    assert pyax12_conn.is_torque_enable(1)
    pyax12_conn.goto(1, 700, speed=512)
    assert pyax12_conn.get_goal_position(1) == 700
    assert wait_for(lambda: abs(p1_bus.peek(1, "present_position") - 700) <= 2, _LOADED_S)


# --- dynamixel-python (dxl2.v1) ----------------------------------------------------------

@pytest.fixture
def dxl2_bus(p1_bus):
    v1 = pytest.importorskip("dxl2.v1")
    motors = v1.MotorBus(p1_bus.port, baudrate=1_000_000, timeout=_REPLY_TIMEOUT_S)
    motors.connect()
    yield v1, motors
    motors.disconnect()


def test_dynamixel_python_pings_reads_and_writes(dxl2_bus, p1_bus):
    v1, motors = dxl2_bus
    assert [i for i in range(1, 7) if motors.ping(i).ok] == [1, 2, 3, 4]
    assert motors.read(3, 24, 1).data == 0  # Torque Enable, one byte
    assert motors.write(3, 24, 1, 1).ok
    assert motors.read(3, 24, 1).data == 1
    assert p1_bus.peek(3, "torque_enable") == 1
    # A SYNC WRITE gets no reply, as on a real bus (this version waits for one, in vain).
    params = v1.SyncParams(30, 2)
    params.add_value(1, 600)
    params.add_value(3, 800)  # an AX-18A: 10 bits
    before = p1_bus.stats()["packets_in"]
    motors.sync_write(params)
    _landed(p1_bus, before + 1)
    assert (p1_bus.peek(1, "goal_position"), p1_bus.peek(3, "goal_position")) == (600, 800)


@pytest.fixture
def dxl2_v2_bus():
    v2 = pytest.importorskip("dxl2.v2")
    with SimulatedBus("dynamixel2", {1: "XL430-W250", 2: "XM430-W350", 3: "XL330-M288"}) as bus:
        motors = v2.MotorBus(bus.port, baudrate=1_000_000, timeout=_REPLY_TIMEOUT_S)
        motors.connect()
        yield v2, motors, bus
        motors.disconnect()


def test_dynamixel_python_protocol_2_sync_and_fast_sync_read(dxl2_v2_bus):
    v2, motors, bus = dxl2_v2_bus
    assert [motors.ping(i).data["model_number"] for i in (1, 2, 3)] == [1060, 1020, 1200]
    assert motors.ping(9).timeout
    goals = v2.SyncParams(116, 4)  # Goal Position
    for i, goal in ((1, 1000), (2, 3000), (3, 2500)):
        goals.add_value(i, goal)
    before = bus.stats()["packets_in"]
    motors.sync_write(goals)
    _landed(bus, before + 1)
    assert [bus.peek(i, "goal_position") for i in (1, 2, 3)] == [1000, 3000, 2500]
    for i in (1, 2, 3):
        bus.move(i, 1500 + 100 * i)  # by hand, torque off: the horns stay there
    present = v2.SyncParams(132, 4)
    for i in (1, 2, 3):
        present.add_motor(i)
    assert motors.sync_read(present).data == [1600, 1700, 1800]
    assert motors.fast_sync_read(present).data == [1600, 1700, 1800]


# --- feetech-cli -------------------------------------------------------------------------

FEETECH = {"feetech-scs": ("SCS0009", False), "feetech-sts": ("STS3215", True)}


@pytest.fixture(params=sorted(FEETECH))
def feetech(request):
    protocol_module = pytest.importorskip("feetech_cli.protocol")
    model, little_endian = FEETECH[request.param]
    with (SimulatedBus(request.param, {1: model, 2: model, 3: model}) as bus,
          serial.Serial(bus.port, 1_000_000, timeout=_REPLY_TIMEOUT_S) as port):
        yield bus, protocol_module, protocol_module.PacketHandler(port, little_endian)


def test_feetech_cli_pings_reads_and_sync_reads(feetech):
    bus, protocol_module, ph = feetech
    assert [i for i in range(1, 6) if ph.ping(i)] == [1, 2, 3]
    bus.move(2, 1000)  # by hand, to a value whose two bytes differ: the order shows
    assert ph.decode_word(ph.read(2, 56, 2)) == 1000  # Present Position, its byte order
    middle = bus.peek(1, "present_position")
    if bus.protocol == "feetech-scs":  # the SCS has no SYNC READ: it goes unanswered
        with pytest.raises(protocol_module.FeetechTimeoutError, match="id 1"):
            ph.sync_read([1, 3], 56, 2)
        return
    answers = ph.sync_read([1, 2, 3], 56, 2)
    assert {i: ph.decode_word(data) for i, (_, data) in answers.items()} == {
        1: middle, 2: 1000, 3: middle}


def test_feetech_cli_writes_a_goal_the_servo_follows(feetech):
    bus, _, ph = feetech
    ph.write(2, 40, bytes([1]))  # Torque Enable
    goal = bus.peek(2, "present_position") + 100
    ph.write(2, 42, ph.encode_word(goal))
    assert bus.peek(2, "goal_position") == goal
    assert wait_for(lambda: abs(bus.peek(2, "present_position") - goal) <= 2, _LOADED_S)
    ph.sync_write(42, [(1, ph.encode_word(goal)), (3, ph.encode_word(goal - 50))])
    assert wait_for(lambda: (bus.peek(1, "goal_position"), bus.peek(3, "goal_position"))
                    == (goal, goal - 50), _LOADED_S)

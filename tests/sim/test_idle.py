"""The simulator answers on time, whatever happened on the bus before the request.

A servo catches up its motion when a request reaches it, so a request's cost must not
grow with the time since the last one: ROBOTIS's easy SDK used to see a sync read sent
1.5 s after a sync write answered past its 34 ms timeout, then take that stale reply
for the answer to its next request.

In process, with the server's clock injected, every idle time is cheap to try: the
work is counted (one closed-form motion step per servo a request names) and its CPU
time measured as process time, which a busy machine delays but does not inflate; the
least of a few tries is kept. Through the pty, the real SDKs wait with their own
default timeouts, and a read the host held back is tried again (`ATTEMPTS`).
Wall-clock figures are in the bench (`spatialkey bench --only sim`).
"""

from __future__ import annotations

import contextlib
import itertools
import struct
import time

import dynamixel_sdk.port_handler as dxl_port_handler
import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

from sim import SimulatedBus
from sim import servo as sv
from sim.protocols import dynamixel2 as dx
from sim.protocols import feetech_sts as fe
from sim.server import BusServer
from sim.wire import BITS_PER_BYTE

SERVOS = 20
BAUD = 1_000_000
IDLES_S = (0.0, 0.1, 1.5, 10.0)
TRIES = 5
#: CPU a 20-servo sync read may cost the simulator, whatever came before it: "a few ms"
#: of the SDKs' 34 ms timeout. Measured: ~0.4 ms (it was 50-150 ms after 1.5-10 s idle).
CPU_BUDGET_S = 0.003
SDK_LATENCY_TIMER_MS = 16  # the SDKs' own, which their packet timeouts are built on
#: Tries of each read through the pty. One the host holds past the SDK's timeout is tried
#: again after a fresh pause: beside two other test runs on this 2-core machine about 1
#: reply in 300 was written more than 25 ms late. A simulator whose cost grows with the
#: idle time misses every try (before the closed form: 5 of 5 at 1.5 s).
ATTEMPTS = 3

MODEL = {"dynamixel2": "XM430-W350", "feetech-sts": "STS3215"}
REG = {  # (address, size) of the registers used, by protocol
    "dynamixel2": {"goal_position": (116, 4), "present_position": (132, 4)},
    "feetech-sts": {"goal_position": (42, 2), "present_position": (56, 2)},
}


def sync_read(protocol: str, ids, address: int, length: int) -> bytes:
    if protocol == "dynamixel2":
        return dx.encode(dx.BROADCAST_ID, dx.SYNC_READ, struct.pack("<HH", address, length)
                         + bytes(ids))
    return fe.encode(fe.BROADCAST_ID, fe.SYNC_READ, bytes([address, length, *ids]))


def sync_write(protocol: str, address: int, blocks: dict[int, bytes]) -> bytes:
    length = len(next(iter(blocks.values())))
    body = b"".join(bytes([i]) + data for i, data in blocks.items())
    if protocol == "dynamixel2":
        return dx.encode(dx.BROADCAST_ID, dx.SYNC_WRITE, struct.pack("<HH", address, length) + body)
    return fe.encode(fe.BROADCAST_ID, fe.SYNC_WRITE, bytes([address, length]) + body)


def sync_read_wire_s(protocol: str, servos) -> float:
    """Request, then each reply after its servo's Return Delay Time (present position)."""
    request, reply = (14 + len(servos), 11 + 4) if protocol == "dynamixel2" else (
        8 + len(servos), 6 + 2)
    byte_s = BITS_PER_BYTE / BAUD
    return request * byte_s + sum(s.return_delay_s + reply * byte_s for s in servos)


def poke(servo, name: str, value: int, now_s: float) -> None:
    """A validated register write, as the servo's firmware takes it."""
    f = servo.table[name]
    data = f.encode(value)
    assert servo.write_error(f.address, data) == sv.OK, name
    servo.write(f.address, data, now_s)


# What the servos were doing when the line went quiet (then a sync write of goals came).
def at_rest(s, protocol):
    pass


def far_goals(s, protocol):
    poke(s, "torque_enable", 1, 0.0)


def slow_profile(s, protocol):
    if protocol == "dynamixel2":
        poke(s, "profile_velocity", 20, 0.0)  # 4.6 rev/min: still moving 10 s on
        poke(s, "profile_acceleration", 2, 0.0)
    else:
        poke(s, "goal_speed", 150, 0.0)
        poke(s, "acceleration", 5, 0.0)
    poke(s, "torque_enable", 1, 0.0)


def time_based(s, protocol):
    if protocol == "dynamixel2":
        poke(s, "drive_mode", 4, 0.0)
        poke(s, "profile_velocity", 3000, 0.0)  # a 3 s move with 1 s ramps
        poke(s, "profile_acceleration", 1000, 0.0)
    poke(s, "torque_enable", 1, 0.0)


def spinning(s, protocol):
    poke(s, "operating_mode", 1, 0.0)
    poke(s, "torque_enable", 1, 0.0)
    poke(s, "goal_velocity" if protocol == "dynamixel2" else "goal_speed", 200, 0.0)


def blocked(s, protocol):
    poke(s, "torque_enable", 1, 0.0)
    s.blocked = True


def watchdog(s, protocol):
    poke(s, "torque_enable", 1, 0.0)
    if protocol == "dynamixel2":
        poke(s, "bus_watchdog", 5, 0.0)  # fires 100 ms into the silence


BEFORE = [at_rest, far_goals, slow_profile, time_based, spinning, blocked, watchdog]


def quiet_bus(protocol: str, before) -> BusServer:
    """A bus of SERVOS servos doing `before`, sent far goals at t = 0.01 s."""
    server = BusServer(protocol, {i: MODEL[protocol] for i in range(1, SERVOS + 1)}, BAUD,
                       clock=lambda: 0.0)
    for s in server.servos.values():
        before(s, protocol)
    address, size = REG[protocol]["goal_position"]
    goals = {i: (500 + 150 * i).to_bytes(size, "little") for i in server.servos}
    server.receive(sync_write(protocol, address, goals), 0.01)
    assert not server.outbox
    return server


@pytest.mark.parametrize("before", BEFORE, ids=lambda f: f.__name__)
@pytest.mark.parametrize("protocol", ["dynamixel2", "feetech-sts"])
def test_a_sync_read_costs_the_same_after_any_idle_time(protocol, before, monkeypatch):
    steps = []
    real_step = sv.step_motion
    monkeypatch.setattr(sv, "step_motion", lambda m, **k: steps.append(k["dt"]) or real_step(m, **k))
    address, length = REG[protocol]["present_position"]
    request = sync_read(protocol, range(1, SERVOS + 1), address, length)
    cpu = {}
    for idle_s in IDLES_S:
        tries = []
        for _ in range(TRIES):
            server = quiet_bus(protocol, before)
            steps.clear()
            now_s = 0.01 + 0.0001 + idle_s
            on_wire_s = max(now_s, server.wire_free_s)  # after the write's bytes, if still going
            start = time.process_time()
            server.receive(request, now_s)
            tries.append(time.process_time() - start)
            # Work: one closed-form step per servo (two where the watchdog fired meanwhile).
            assert len(steps) <= 2 * SERVOS, f"{len(steps)} motion steps after {idle_s} s idle"
        cpu[idle_s] = min(tries)
        # Every servo answers, on the wire's schedule.
        assert len(server.outbox) == SERVOS
        wire_s = sync_read_wire_s(protocol, list(server.servos.values()))
        assert server.outbox[-1][0] == pytest.approx(on_wire_s + wire_s, abs=1e-9)
    figures = ", ".join(f"{idle:g} s idle: {t * 1e3:.3f} ms" for idle, t in cpu.items())
    assert max(cpu.values()) <= CPU_BUDGET_S, f"CPU of a {SERVOS}-servo sync read: {figures}"


@pytest.mark.parametrize("protocol", ["dynamixel2", "feetech-sts"])
def test_after_a_long_idle_the_reply_is_where_the_motion_ended(protocol):
    server = quiet_bus(protocol, far_goals)
    address, length = REG[protocol]["present_position"]
    server.receive(sync_read(protocol, range(1, SERVOS + 1), address, length), 10.0)
    header = 9 if protocol == "dynamixel2" else 5
    positions = [int.from_bytes(reply[header:header + length], "little")
                 for _, reply in server.outbox]
    assert positions == [500 + 150 * i for i in range(1, SERVOS + 1)]


@contextlib.contextmanager
def sdk_default_timeouts():
    """The SDK's own packet timeouts (2 x 16 + 2 ms) for the requests sent inside; the
    suite's patient ones (see conftest) for the rest, which are not what is tested here."""
    saved, dxl_port_handler.LATENCY_TIMER = dxl_port_handler.LATENCY_TIMER, SDK_LATENCY_TIMER_MS
    try:
        yield
    finally:
        dxl_port_handler.LATENCY_TIMER = saved


def answered_within_attempts(read, attempts: int, pause, retry) -> list[str]:
    """`read()` (True when answered in time) after `pause()`, tried again (`retry()`, then
    a fresh pause) when it missed, up to `attempts` times; the misses, or AssertionError."""
    misses = []
    for _ in range(attempts):
        pause()
        with sdk_default_timeouts():
            answered, why = read()
        if answered:
            return misses
        misses.append(why)
        time.sleep(0.1)  # a late reply comes and is dropped, as a careful client would
        retry()
    raise AssertionError(f"missed the SDK's timeout {attempts} times in a row: {misses}")


@pytest.mark.slow
def test_sdk_sync_read_after_idle_meets_the_sdk_timeout():
    """20 servos, 1 Mbps, Return Delay 0: a sync write, a pause, a GroupSyncRead of all
    within the SDK's default timeout, repeated; the next request gets its own reply (goal,
    not present, position), not a late one."""
    ids = range(1, SERVOS + 1)
    goal_address = REG["dynamixel2"]["goal_position"][0]
    with SimulatedBus("dynamixel2", {i: "XM430-W350" for i in ids}, baudrate=BAUD) as bus:
        for i in ids:
            bus.poke(i, "return_delay_time", 0)
            bus.poke(i, "torque_enable", 1)
        port = PortHandler(bus.port)
        assert port.openPort() and port.setBaudRate(BAUD)
        try:
            ph = PacketHandler(2.0)
            reader = GroupSyncRead(port, ph, REG["dynamixel2"]["present_position"][0], 4)
            for i in ids:
                reader.addParam(i)
            goals, moves = {}, itertools.count()

            def write_then_wait(idle_s):
                k = next(moves)
                writer = GroupSyncWrite(port, ph, goal_address, 4)
                goals.clear()
                goals.update({i: 1000 + 2000 * (k % 2) + 10 * i for i in ids})
                for i, goal in goals.items():
                    writer.addParam(i, list(goal.to_bytes(4, "little")))
                assert writer.txPacket() == COMM_SUCCESS
                time.sleep(idle_s)

            def sync_read():
                result = reader.txRxPacket()
                return result == COMM_SUCCESS, ph.getTxRxResult(result)

            misses = []
            for idle_s in (0.0, 0.1, 1.5, 1.5, 1.5):
                misses += answered_within_attempts(sync_read, ATTEMPTS,
                                                   lambda s=idle_s: write_then_wait(s),
                                                   port.ser.reset_input_buffer)
                assert ph.read4ByteTxRx(port, SERVOS, goal_address) == (
                    goals[SERVOS], COMM_SUCCESS, 0)
            print(f"\nsync reads that missed the SDK's timeout and were tried again: {misses}")
        finally:
            port.closePort()


@pytest.mark.slow
def test_easy_sdk_group_read_after_idle():
    """The case the issue reports, through ROBOTIS's easy SDK: three servos, a staged
    SYNC_WRITE of goals, 1.5 s, a staged SYNC_READ of present positions, repeated."""
    from dynamixel_easy_sdk import Connector
    from dynamixel_easy_sdk.dynamixel_error import DxlRuntimeError

    with SimulatedBus("dynamixel2", {1: "XL430-W250", 2: "XL430-W250", 3: "XL430-W250"},
                      baudrate=BAUD) as bus:
        connector = Connector(bus.port, BAUD)
        try:
            motors = [connector.createMotor(i) for i in (1, 2, 3)]
            for motor in motors:
                motor.enableTorque()
            group = connector.createGroupExecutor()
            for k in range(2):
                goals = [1000 + 2000 * (k % 2) + 10 * m.id for m in motors]

                def write_then_wait(goals=goals):
                    for motor, goal in zip(motors, goals, strict=True):
                        group.addCmd(motor.stageSetGoalPosition(goal))
                    group.executeWrite()
                    group.clearStagedWriteCommands()
                    time.sleep(1.5)

                def staged_read(goals=goals):
                    for motor in motors:
                        group.addCmd(motor.stageGetPresentPosition())
                    try:
                        return group.executeRead() == goals, "arrived elsewhere"  # and in time
                    except DxlRuntimeError as exc:
                        return False, str(exc)
                    finally:
                        group.clearStagedReadCommands()

                answered_within_attempts(staged_read, ATTEMPTS, write_then_wait,
                                         connector._port_handler.ser.reset_input_buffer)
                assert connector.read4ByteData(3, REG["dynamixel2"]["goal_position"][0]) == goals[2]
        finally:
            connector.closePort()

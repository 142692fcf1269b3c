"""What a tick asks of the host, per bus: the port's own system calls and the Python work.

A RigBus tick's cost is its busiest bus's wire time plus the host's work on every bus,
one after another, so that work is kept small (`spatialkey bench --only buses`). These
tests hold it down without timing anything: stale input is still dropped before a
request and a watched port's settings come back as they were, while an empty port is not
flushed, and a tick of 4 buses × 5 servos stays within a budget of Python calls.
"""

from __future__ import annotations

import os
import sys
import termios
import time

import dynamixel_sdk
import pytest
import scservo_sdk

from driver.bus.sdkport import _timed
from driver.bus.transport import _WholeReplies


@pytest.fixture
def pty_port(request):
    """An SDK PortHandler (fixed, as the driver opens it) on a pty's slave, and the
    master's descriptor: what is written there arrives at the port."""
    master, slave = os.openpty()
    port = _timed(request.param)(os.ttyname(slave))
    assert port.openPort() and port.setBaudRate(1_000_000)
    os.set_blocking(port.ser.fileno(), False)
    yield port, master
    port.closePort()
    os.close(slave)
    os.close(master)


def _wait_waiting(port, n_bytes: int) -> None:
    give_up = time.monotonic() + 5.0
    while port.ser.in_waiting < n_bytes and time.monotonic() < give_up:
        time.sleep(0.001)
    assert port.ser.in_waiting == n_bytes


SDK_PORTS = [dynamixel_sdk.PortHandler, scservo_sdk.PortHandler]


@pytest.mark.parametrize("pty_port", SDK_PORTS, indirect=True, ids=["dynamixel", "feetech"])
def test_stale_input_is_dropped_before_a_request_and_what_follows_is_kept(pty_port):
    port, master = pty_port
    os.write(master, b"\xff\xff\xfd\x00\x01 stale")
    _wait_waiting(port, 11)
    port.clearPort()
    assert port.ser.in_waiting == 0
    port.clearPort()  # nothing waiting: nothing to drop
    os.write(master, b"reply")
    _wait_waiting(port, 5)
    port.clearPort()  # the SDKs clear before each request: what came before it goes
    assert port.ser.in_waiting == 0
    os.write(master, b"next")
    _wait_waiting(port, 4)
    assert port.ser.read(4) == b"next"


@pytest.mark.parametrize("pty_port", SDK_PORTS[:1], indirect=True, ids=["dynamixel"])
def test_a_port_watched_for_whole_replies_wakes_at_their_length_and_is_put_back(pty_port):
    port, _ = pty_port
    fd = port.ser.fileno()
    before = termios.tcgetattr(fd)
    with _WholeReplies() as whole:
        assert whole.watch(port, 73) == fd
        watched = termios.tcgetattr(fd)
        assert watched[6][termios.VMIN] == 73
        assert watched[:6] == before[:6]  # flags and speeds untouched
        assert [c for i, c in enumerate(watched[6]) if i != termios.VMIN] == [
            c for i, c in enumerate(before[6]) if i != termios.VMIN]
        whole.release(fd)
        assert termios.tcgetattr(fd) == before
        assert whole.watch(port, 300) == fd  # VMIN is one byte: a longer reply wakes at 255
        assert termios.tcgetattr(fd)[6][termios.VMIN] == 255
    assert termios.tcgetattr(fd) == before  # the `with` block puts back what is still watched


#: Python function calls of one tick (goal write + feedback read) of 4 buses × 5 servos,
#: every servo answering: 493 before the tick's work per bus was trimmed, about 270 after.
TICK_CALLS_BUDGET = 400


def test_a_tick_of_four_buses_stays_within_its_python_call_budget(tmp_path):
    from driver.bench.buses import EVEN, _rig  # the bench's figure: 4 buses x 5 XL430s

    with pytest.warns(Warning), _rig(EVEN, tmp_path) as (rig, _):
        goals = rig.read_positions()
        for _ in range(20):  # warm: plans made, requests recorded
            rig.write_goals(goals)
            rig.read_feedback()
        calls = []

        def count(frame, event, arg):
            if event == "call":
                calls.append(frame.f_code)

        ticks = 10
        sys.setprofile(count)
        try:
            for _ in range(ticks):
                rig.write_goals(goals)
                feedback = rig.read_feedback()
        finally:
            sys.setprofile(None)
    assert sorted(feedback) == sorted(goals)
    assert all(not f.hardware_error for f in feedback.values())
    per_tick = len(calls) / ticks
    assert per_tick <= TICK_CALLS_BUDGET, (
        f"a tick of 4 buses x 5 servos made {per_tick:.0f} Python calls (budget "
        f"{TICK_CALLS_BUDGET}); the busiest calls: "
        + ", ".join(f"{code.co_name} ({code.co_filename.rsplit('/', 1)[-1]}) x"
                    f"{calls.count(code) // ticks}"
                    for code in sorted(set(calls), key=calls.count, reverse=True)[:8]))

"""Several buses served by one simulator process (`SimulatedBus.start_together`), as
`sim serve PROFILE` runs a figure's: each keeps its own pty, servos, wire clock and
control, through the real SDKs."""

from __future__ import annotations

import json
import os
import select
import struct
import subprocess
import sys
import time

import pytest
import scservo_sdk as scs
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

from sim import SimulatedBus, running_buses
from sim.protocols import dynamixel2 as dx
from tests.conftest import TESTS
from tests.sim.helpers import wait_for


def _dxl(port_path: str, baud: int = 1_000_000):
    port = PortHandler(port_path)
    assert port.openPort() and port.setBaudRate(baud)
    return port, PacketHandler(2.0)


def test_buses_started_together_share_a_process_and_keep_their_own_servos():
    arm = SimulatedBus("dynamixel2", {1: "XL430-W250", 2: "XM430-W350"}, name="arm")
    head = SimulatedBus("feetech-sts", {7: "STS3215"}, name="head")
    try:
        assert SimulatedBus.start_together([arm, head]) == [arm, head]
        assert arm.pid == head.pid and arm.port != head.port
        assert set(running_buses()) >= {arm, head}
        assert arm.ids() == [1, 2] and head.ids() == [7]
        port, ph = _dxl(arm.port)
        model, comm, error = ph.ping(port, 2)
        assert (comm, error, model) == (COMM_SUCCESS, 0, 1020)  # XM430-W350
        fport = scs.PortHandler(head.port)
        assert fport.openPort() and fport.setBaudRate(1_000_000)
        assert scs.PacketHandler(0).ping(fport, 7) == (777, scs.COMM_SUCCESS, 0)  # STS3215
        # Control reaches its own bus: a poke on one is not seen on the other.
        arm.poke(1, "goal_position", 1000)
        assert arm.peek(1, "goal_position") == 1000
        with pytest.raises(KeyError, match="no simulated servo with id 1"):
            head.peek(1, "goal_position")
        assert arm.stats()["packets_in"] >= 1 and head.stats()["packets_in"] >= 1
        port.closePort()
        fport.closePort()
    finally:
        arm.stop()
        head.stop()
    assert not arm.is_running and not head.is_running


def test_stopping_one_closes_its_port_and_leaves_the_others_serving():
    a = SimulatedBus("dynamixel2", {1: "XL430-W250"}, name="a")
    b = SimulatedBus("dynamixel2", {1: "XL430-W250"}, name="b")
    SimulatedBus.start_together([a, b])
    try:
        port_a = a.port
        a.stop()
        assert not a.is_running and b.is_running and a not in running_buses()
        # Unplugged: the kernel removes the path as the last of the port is released, a
        # millisecond or so after the close when the port signalled its arrivals (SIGIO).
        assert wait_for(lambda: not os.path.exists(port_a), 5.0)
        port, ph = _dxl(b.port)
        assert ph.ping(port, 1)[1] == COMM_SUCCESS
        port.closePort()
        b.inject("vanish_port")  # a fault of b's alone ...
        assert b.is_running and b.state()[0]["id"] == 1  # ... its control still answers
    finally:
        a.stop()
        b.stop()
    assert not b.is_running


def test_start_together_refuses_what_cannot_share_a_process():
    with pytest.raises(ValueError, match="at least one"):
        SimulatedBus.start_together([])
    fast = SimulatedBus("dynamixel2", {1: "XL430-W250"}, name="fast")
    plain = SimulatedBus("dynamixel2", {1: "XL430-W250"}, name="plain", priority="normal")
    with pytest.raises(ValueError, match="one priority"):
        SimulatedBus.start_together([fast, plain])
    with fast, pytest.raises(ValueError, match="'fast' is already running"):
        SimulatedBus.start_together([fast, plain])
    assert not plain.is_running


def _await(fd: int, n: int, deadline_s: float) -> tuple[bytes, float]:
    """`n` bytes from `fd` and when the last came in."""
    data = b""
    while len(data) < n:
        left = deadline_s - time.perf_counter()
        assert left > 0 and select.select([fd], [], [], left)[0], f"got {len(data)} of {n} bytes"
        data += os.read(fd, n - len(data))
    return data, time.perf_counter()


def test_requests_on_every_bus_at_once_are_each_answered_on_their_own_wire_time():
    """Four buses' sync reads sent back to back: each bus's replies come no sooner than its
    own wire allows, reckoned from its own request (not after the others' turns)."""
    ids = range(1, 6)
    buses = [SimulatedBus("dynamixel2", {i: "XL430-W250" for i in ids}, name=f"b{k}")
             for k in range(4)]
    SimulatedBus.start_together(buses)
    try:
        ports = [_dxl(b.port) for b in buses]
        fds = [p.ser.fileno() for p, _ in ports]
        for bus in buses:
            for i in ids:
                bus.poke(i, "return_delay_time", 0)
        request = dx.encode(dx.BROADCAST_ID, dx.SYNC_READ,
                            struct.pack("<HH", 132, 4) + bytes(ids))
        reply_bytes = len(ids) * (11 + 4)
        wire_s = (len(request) + reply_bytes) * 10 / 1_000_000
        worst_late_s = []
        for _ in range(20):
            sent = []
            for fd in fds:  # stamped before the write: the simulator may run first
                sent.append(time.perf_counter())
                os.write(fd, request)
            late = []
            for fd, sent_s in zip(fds, sent, strict=True):
                data, got_s = _await(fd, reply_bytes, sent_s + 2.0)
                assert data.count(bytes([0xFF, 0xFF, 0xFD, 0x00])) == len(ids)
                assert got_s - sent_s >= wire_s  # never early
                late.append(got_s - sent_s - wire_s)
            worst_late_s.append(max(late))
            time.sleep(0.005)
        # The busiest rounds are the host's scheduling; the best shows the simulator's own.
        assert min(worst_late_s) < 0.001, f"late by {min(worst_late_s) * 1e3:.2f} ms at best"
        for port, _ in ports:
            port.closePort()
    finally:
        for bus in buses:
            bus.stop()


# A child whose main thread runs `sim.server.serve` on two Dynamixel buses (`buses`) as a
# simulator process does, and whose `client()` thread (the script's) talks to them through
# the ptys (`ports()` opens them) and ends the run with `done(result)`, printed as JSON.
_CHILD_HEAD = r'''
import json, os, select, signal, threading, time
import sim.server as server
from sim.protocols import dynamixel2 as dx

buses = [server.BusServer("dynamixel2", {1: "XL430-W250"}, 1_000_000) for _ in range(2)]
control_r, control_w = os.pipe()
hello_r, hello_w = os.pipe()

def ports():
    paths = json.loads(os.read(hello_r, 65536).splitlines()[0])["ports"]
    return [os.open(p, os.O_RDWR | os.O_NOCTTY) for p in paths]

def wait(predicate):
    deadline = time.monotonic() + 30
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)

def done(result):
    print(json.dumps(result), flush=True)
    server._term_requested = True
'''
_CHILD_TAIL = r'''
threading.Thread(target=client, daemon=True).start()
server.serve(buses, control_r, hello_w)
'''


def _served_in_child(script: str):
    """What the child `_CHILD_HEAD` + `script` + `_CHILD_TAIL` gave `done`."""
    out = subprocess.run([sys.executable, "-c", _CHILD_HEAD + script + _CHILD_TAIL],
                         capture_output=True, text=True, timeout=120, cwd=TESTS.parent)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.splitlines()[-1])


def test_a_request_to_one_bus_is_stamped_when_it_came_while_another_bus_is_served():
    # One process serves a figure's buses, a request at a time. A request that came in
    # while another bus's was being served was stamped only once that serve was done, and
    # its replies, reckoned from the stamp, came that much late (a 5-servo SYNC READ takes
    # the simulator 0.1 to 0.2 ms here). Bus 0 is made to take 0.3 s to serve: bus 1's
    # request, sent 0.05 s into it, is stamped when it came, not 0.25 s later.
    got = _served_in_child(r'''
plain = server.BusServer._serve

def slow(self, req, baudrate):  # bus 0 takes 0.3 s to serve, in Python as a serve does
    plain(self, req, baudrate)
    if self is buses[0]:
        until = time.perf_counter() + 0.3
        while time.perf_counter() < until:
            pass

server.BusServer._serve = slow

def client():
    fds = ports()
    os.write(fds[0], dx.encode(1, dx.PING))
    time.sleep(0.05)  # bus 0 is being served now
    sent_s = time.perf_counter()
    os.write(fds[1], dx.encode(1, dx.PING))
    wait(lambda: buses[1].counters["packets_in"] >= 1)
    done({"late_s": buses[1].counters["last_request_s"] - sent_s,
          "bus0": buses[0].counters["packets_in"]})
''')
    assert got["bus0"] == 1
    assert got["late_s"] < 0.15, got  # 0.25 s or more when stamped after bus 0's serve


def test_an_arrival_signal_between_a_read_and_its_inbox_keeps_the_requests_in_order():
    # The arrival signal's handler reads every port. Run between the loop's own read of a
    # request and its putting it in the inbox, it put the next request in first: a READ
    # was served before the goal WRITE sent ahead of it (a contract test saw the old goal).
    served = _served_in_child(r'''
served = []
plain_serve = server.BusServer._serve

def record(self, req, baudrate):
    served.append(req.instruction)
    plain_serve(self, req, baudrate)

server.BusServer._serve = record
plain_baudrate = server._port_baudrate
plain_open = server.open_pty
sent = {}

def open_pty():
    pty = plain_open()
    sent.setdefault("master", pty.master_fd)
    return pty

def baudrate_then_signal(slave_fd):
    # Called once the loop has read the first request, before it is in the inbox: the
    # client's next request is in by then, and an arrival signal comes (its handler runs
    # at once: the signal is the process's own).
    if "read" not in sent:
        sent["read"] = True
        os.write(sent["fd"], dx.encode(1, dx.READ, bytes([116, 0, 4, 0])))
        select.select([sent["master"]], [], [], 5.0)
        os.kill(os.getpid(), signal.SIGIO)
    return plain_baudrate(slave_fd)

server.open_pty = open_pty
server._port_baudrate = baudrate_then_signal

def client():
    sent["fd"] = ports()[0]
    os.write(sent["fd"], dx.encode(1, dx.WRITE, bytes([116, 0, 0, 8, 0, 0])))
    wait(lambda: len(served) >= 2)
    done(served)
''')
    assert served == [dx.WRITE, dx.READ]

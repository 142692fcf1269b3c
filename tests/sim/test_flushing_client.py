"""A client that flushes its port's output (pypot's DxlIO): its unanswered broadcasts are
held until it next waits on a reply, and its flushes stop being watched once seen
(`sim.server.BusServer.receive`, `sim.pty`; docs/simulator.md)."""

from __future__ import annotations

import pytest
import serial

from sim import SimulatedBus
from sim import server as srv
from sim.protocols import dynamixel1 as d1

TORQUE_ENABLE = 24  # Protocol 1.0's Torque Enable
IDS = (1, 2)


def _sync_torque(value: int) -> bytes:
    return d1.encode(d1.BROADCAST_ID, d1.SYNC_WRITE,
                     bytes([TORQUE_ENABLE, 1, *(b for i in IDS for b in (i, value))]))


def _server(flushes_output: bool) -> srv.BusServer:
    server = srv.BusServer("dynamixel1", dict.fromkeys(IDS, "AX-12A"), 1_000_000,
                           clock=lambda: 0.0)
    server.counters["client_flushes_output"] = flushes_output
    return server


def _torque(server: srv.BusServer, servo_id: int) -> int:
    return server.control("peek", {"servo_id": servo_id, "field": "torque_enable"})


def test_a_flushing_clients_sync_write_waits_for_its_next_read_and_is_served_first():
    server = _server(flushes_output=True)
    server.receive(_sync_torque(1), 0.001)
    assert server.counters["packets_in"] == 0 and len(server.held) == 1
    assert server.release_s() == pytest.approx(0.001 + srv._HOLD_MAX_S)
    server.receive(d1.encode(1, d1.READ, bytes([TORQUE_ENABLE, 1])), 0.002)
    assert not server.held and server.counters["packets_in"] == 2
    (_, reply), = server.outbox
    assert reply[5] == 1  # the READ saw the SYNC WRITE before it
    assert _torque(server, 2) == 1


def test_what_a_servo_answers_is_never_held_nor_is_anything_of_a_client_that_does_not_flush():
    flusher = _server(flushes_output=True)
    flusher.receive(d1.encode(d1.BROADCAST_ID, d1.PING), 0.0)  # every servo answers
    assert not flusher.held and len(flusher.outbox) == 1
    flusher.receive(d1.encode(1, d1.WRITE, bytes([TORQUE_ENABLE, 1])), 0.01)  # answered
    assert not flusher.held and _torque(flusher, 1) == 1
    other = _server(flushes_output=False)
    other.receive(_sync_torque(1), 0.0)
    assert not other.held and other.counters["packets_in"] == 1 and _torque(other, 1) == 1


def test_held_requests_are_served_in_order_at_their_own_arrival_times():
    server = _server(flushes_output=True)
    server.receive(_sync_torque(1), 0.001)
    server.receive(_sync_torque(0), 0.002)
    assert len(server.held) == 2
    server.release()
    assert not server.held and _torque(server, 1) == 0
    assert server.counters["last_request_s"] == 0.002


@pytest.fixture(scope="module")
def p1_sim():
    with SimulatedBus("dynamixel1", dict.fromkeys(IDS, "AX-12A")) as bus:
        yield bus


def test_over_the_pty_a_flush_is_seen_once_the_write_after_it_lands_and_a_reset_watches_again(
        p1_sim):
    p1_sim.reset()
    with serial.Serial(p1_sim.port, 1_000_000, timeout=0.25) as port:
        port.reset_input_buffer()
        port.reset_output_buffer()
        port.write(_sync_torque(1))
        # A control operation serves what is held first: the write is in, and applied.
        assert p1_sim.peek(1, "torque_enable") == 1
        stats = p1_sim.stats()
        assert stats["client_flushes_output"] is True and stats["packets_in"] == 1
        # Packet mode is off now: the bytes of a READ come through whole, answered.
        port.reset_output_buffer()
        port.write(d1.encode(2, d1.READ, bytes([TORQUE_ENABLE, 1])))
        reply = port.read(7)
        assert reply[:5] == bytes([0xFF, 0xFF, 2, 3, 0]) and reply[5] == 1
        p1_sim.reset()
        assert p1_sim.stats()["client_flushes_output"] is False
        port.reset_output_buffer()  # watched again: seen again
        port.write(d1.encode(1, d1.PING))
        assert len(port.read(6)) == 6
        assert p1_sim.stats()["client_flushes_output"] is True

"""`sim.SimulatedBus`: lifecycle, inspection, and its error messages."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

import sim.bus as sim_bus
from sim import SimulatedBus, running_buses


@pytest.mark.parametrize(("args", "message"), [
    (("can", {1: "XL430-W250"}), "unknown protocol 'can'"),
    (("dynamixel2", {}), "no servos"),
    (("dynamixel2", {300: "XL430-W250"}), "servo id 300 is not an integer 0..252"),
    (("dynamixel2", {1: "XL999"}), "servo 1: unknown servo model 'XL999'"),
    (("feetech-sts", {1: "XL430-W250"}), "speaks dynamixel2, not feetech-sts"),
])
def test_bad_arguments_are_clear_errors(args, message):
    with pytest.raises(ValueError, match=message):
        SimulatedBus(*args)


def test_unsupported_baud_rate_names_the_choices():
    with pytest.raises(ValueError, match=r"STS3215 cannot run at 4000000 baud; choose one of .*1000000"):
        SimulatedBus("feetech-sts", {1: "STS3215"}, baudrate=4_000_000)


def test_lifecycle_is_idempotent():
    bus = SimulatedBus("dynamixel2", {1: "XL430-W250"}, name="body")
    bus.stop()  # never started: nothing to do
    with bus:
        assert bus.is_running and bus in running_buses()
        assert bus.port.startswith("/dev/")
        assert "body" in repr(bus)
    assert not bus.is_running
    bus.stop()
    with pytest.raises(RuntimeError, match="'body' is not running"):
        bus.peek(1, "present_position")


def test_inspection_errors_name_the_servo_and_field():
    with SimulatedBus("dynamixel2", {1: "XL430-W250"}) as bus:
        with pytest.raises(KeyError, match="servo 1 \\(XL430-W250\\) has no field 'present_current'"):
            bus.peek(1, "present_current")  # the XL430 reports load, not current
        with pytest.raises(KeyError, match="no simulated servo with id 7"):
            bus.poke(7, "led", 1)
        bus.poke(1, "torque_enable", 1)
        with pytest.raises(ValueError, match="torque off"):
            bus.hand_move(1, 100)
        stats = bus.stats()
        assert {"packets_in", "packets_out", "bytes_in", "bytes_out", "wire_time_s",
                "last_transaction_s", "checksum_errors", "garbage_bytes"} <= set(stats)


def test_hand_move_is_seen_in_present_position():
    with SimulatedBus("feetech-sts", {3: "STS3215"}) as bus:
        bus.hand_move(3, 1234)
        assert bus.peek(3, "present_position") == 1234


def test_reset_makes_a_fresh_bus_on_the_same_port():
    import dynamixel_sdk

    with SimulatedBus("dynamixel2", {1: "XL430-W250", 2: "XM430-W350"}) as bus:
        fresh = bus.state()
        port = dynamixel_sdk.PortHandler(bus.port)
        assert port.openPort() and port.setBaudRate(1_000_000)
        handler = dynamixel_sdk.PacketHandler(2.0)
        assert handler.write1ByteTxRx(port, 1, 9, 17)[0] == dynamixel_sdk.COMM_SUCCESS  # EEPROM
        bus.poke(2, "torque_enable", 1)
        bus.move(2, 2100)  # held by hand against the motor
        bus.inject("absent", servo_id=1)
        bus.inject("overload", servo_id=2)
        bus.inject("line_noise", bit_error_rate=0.5)
        assert bus.stats()["packets_in"] > 0
        bus.reset()
        assert bus.state() == fresh
        stats = bus.stats()
        assert (stats["packets_in"], stats["bytes_in"], stats["wire_time_s"]) == (0, 0, 0.0)
        # The same port answers, with the servos as they started.
        value, result, error = handler.read1ByteTxRx(port, 1, 9)
        assert (value, result, error) == (250, dynamixel_sdk.COMM_SUCCESS, 0)
        port.closePort()
        bus.inject("vanish_port")
        with pytest.raises(ValueError, match=r"port is gone .*start another bus"):
            bus.reset()


def test_stop_ends_even_when_a_stop_signal_left_the_process_wait_lock_taken(monkeypatch):
    monkeypatch.setattr(sim_bus, "_EXIT_WAIT_S", 0.5)  # two such waits bound the stop
    # A stop signal raised inside `Popen.poll` (a check of whether the bus runs), between
    # its taking and its releasing of the process's wait lock, leaves that lock taken. A
    # stop that then waited on the killed server without a timeout never returned: `sim
    # serve` hung at SIGTERM. Here the lock is taken as such a signal leaves it.
    bus = SimulatedBus("dynamixel2", {1: "XL430-W250"}).start()
    proc = bus._proc
    assert proc._waitpid_lock.acquire(blocking=False)
    done = threading.Event()
    stopper = threading.Thread(target=lambda: (bus.stop(), done.set()), daemon=True)
    stopper.start()
    try:
        assert done.wait(60), "SimulatedBus.stop hung on the taken wait lock"
        assert not bus.is_running
        deadline = time.monotonic() + 10
        while os.waitpid(proc.pid, os.WNOHANG) == (0, 0):  # killed: reaped here by hand
            assert time.monotonic() < deadline, "the server process was not killed"
            time.sleep(0.05)
    finally:
        proc._waitpid_lock.release()


def test_stop_waits_for_a_call_in_flight_on_another_thread_and_never_closes_beneath_it():
    # A test's timer thread injected vanish_port while the run it stopped ended and the
    # bus was stopped: `stop` closed the control pipe beneath the call still reading it,
    # the next bus's pipe took the same descriptor number, and the old call read that
    # bus's start reply (KeyError 'ok') while the new bus's start timed out. Here the
    # server is frozen, so the call's reply never comes: stop must end that call (by
    # killing the process) before it closes the pipe, and the next bus must start.
    bus = SimulatedBus("dynamixel2", {1: "XL430-W250"}).start()
    os.kill(bus.pid, signal.SIGSTOP)
    ended: list[BaseException] = []

    def ask():
        try:
            bus.ids()
        except BaseException as exc:  # what ended the call is the finding
            ended.append(exc)

    caller = threading.Thread(target=ask, daemon=True)
    caller.start()
    time.sleep(0.2)  # the call is written and waits for its reply
    bus.stop()
    caller.join(10)
    assert not caller.is_alive(), "a call was left reading the stopped bus's pipe"
    assert len(ended) == 1 and isinstance(ended[0], RuntimeError), ended
    assert "exited" in str(ended[0]) or "not running" in str(ended[0])
    with SimulatedBus("dynamixel2", {1: "XL430-W250"}) as fresh:
        assert fresh.ids() == [1]


def test_two_threads_calls_each_get_their_own_reply():
    # A call is a line out and its reply in; two threads' calls at once must not take
    # each other's replies (a test's timer thread injects faults while the test reads).
    with SimulatedBus("dynamixel2", {1: "XL430-W250", 2: "XL430-W250"}) as bus:
        wrong: list[object] = []

        def peeks():
            for _ in range(300):
                value = bus.peek(2, "id")
                if value != 2:
                    wrong.append(value)

        other = threading.Thread(target=peeks, daemon=True)
        other.start()
        for _ in range(300):
            ids = bus.ids()
            if ids != [1, 2]:
                wrong.append(ids)
        other.join(60)
        assert not other.is_alive() and wrong == []

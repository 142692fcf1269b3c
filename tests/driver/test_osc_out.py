"""`driver.osc_out`: the figure sent back over OSC from a live loop on the simulator, to a
python-osc server on loopback (not the project's own parser)."""

from __future__ import annotations

import argparse
import contextlib
import socket
import threading
import time

import numpy as np
import pytest
from pythonosc import dispatcher, osc_server

from driver.osc_out import MAX_RATE_HZ, OscOut, OscTarget, osc_rate, osc_target
from tests.driver.test_observers import _run


@contextlib.contextmanager
def osc_receiver():
    """A python-osc server on 127.0.0.1 (any free port): (its port, what it got as
    (monotonic time, address, arguments))."""
    got: list = []
    routes = dispatcher.Dispatcher()
    routes.set_default_handler(lambda address, *args: got.append((time.monotonic(), address,
                                                                  args)))
    server = osc_server.ThreadingOSCUDPServer(("127.0.0.1", 0), routes)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server.server_address[1], got
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


def settle(got: list, address: str, timeout_s: float = 10.0) -> None:
    """Until `address` has come (the server's thread handles datagrams beside the test)."""
    end = time.monotonic() + timeout_s
    while not any(a == address for _, a, _ in got):
        assert time.monotonic() < end, f"no {address} in {timeout_s} s"
        time.sleep(0.01)


def test_targets_and_rates_are_checked_as_the_command_line_is_read():
    assert osc_target("9001").sockaddr == ("127.0.0.1", 9001)  # a bare port: loopback
    assert osc_target("127.0.0.1:9002").text == "127.0.0.1:9002"
    assert osc_target("[::1]:9003").family == socket.AF_INET6
    for text, says in (("", "give the UDP port"), ("0", "give the UDP port"),
                       ("127.0.0.1:70000", "give the UDP port"),
                       ("no-such-host.invalid:9000", "cannot resolve 'no-such-host.invalid'")):
        with pytest.raises(argparse.ArgumentTypeError, match=says):
            osc_target(text)
    assert osc_rate("20") == 20.0
    for text in ("0", "51", "fast", "nan"):
        with pytest.raises(argparse.ArgumentTypeError, match="at most 50"):
            osc_rate(text)


@pytest.mark.parametrize("rate_hz", [None, 200.0])
def test_the_loop_sends_each_servo_and_the_cursor_at_up_to_50_hz(tmp_path, rate_hz):
    with osc_receiver() as (port, got):
        out = OscOut(osc_target(str(port)))
        loop, result, _ = _run(tmp_path, rate_hz, [out])
        settle(got, "/spatialkey/state")
        time.sleep(0.2)  # the last frame's datagrams, handled after the state's
    assert result.event == "exit"
    frames = out.stats["frames"]
    # At --rate max every tick has its slack call; the frames keep to 50 a second.
    assert frames <= result.duration_s * MAX_RATE_HZ + 2 and frames < result.ticks / 2
    assert frames >= 5 and out.stats["dropped"] == 0
    by_address: dict = {}
    for _, address, args in got:
        by_address.setdefault(address, []).append(args)
    names = loop.names
    assert set(by_address) == ({f"/spatialkey/joint/{n}" for n in names}
                               | {"/spatialkey/cursor", "/spatialkey/state"})
    assert by_address["/spatialkey/state"] == [("running",), ("stopped",)]
    for spec in loop.profile.servos:
        angles = np.array(by_address[f"/spatialkey/joint/{spec.name}"])[:, 0]
        assert len(angles) == frames
        assert np.all(angles >= spec.min_deg - 1e-3) and np.all(angles <= spec.max_deg + 1e-3)
        # A last frame says where the run left the servo (float32 on the wire; the
        # threading server may hand the datagrams over out of order).
        left_deg = spec.ticks_to_angle(loop.command_ticks[names.index(spec.name)])
        assert np.isclose(angles, left_deg, atol=1e-3).any()
    cursors = np.array(by_address["/spatialkey/cursor"])
    assert cursors.shape == (frames, 3) and np.ptp(cursors[:, 0]) > 0  # the figure-eight's
    assert np.isclose(cursors, loop.cursors[0], atol=1e-6).all(axis=1).any()


def test_a_datagram_the_system_refuses_is_counted_said_once_and_the_run_goes_on(tmp_path):
    said: list[str] = []
    # Port 0: every sendto fails (EINVAL), as a target with no route would.
    out = OscOut(OscTarget("127.0.0.1:0", socket.AF_INET, ("127.0.0.1", 0)), 50.0,
                 say=said.append)
    _, result, _ = _run(tmp_path, 100.0, [out])
    assert result.event == "exit" and result.ticks > 5
    assert out.stats["sent"] == 0 and out.stats["dropped"] > 10
    assert said[0] == ("osc-out udp 127.0.0.1:0: a datagram not sent (Invalid argument); "
                       "more are counted, not shown")
    assert said[1:] == [f"osc-out udp 127.0.0.1:0: {out.stats['dropped']} of "
                        f"{out.stats['dropped']} datagram(s) not sent"]

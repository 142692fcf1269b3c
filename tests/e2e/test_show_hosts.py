"""A show across hosts, as processes on this machine over loopback Zenoh: the master
(`show --zenoh`) runs one figure, a follower (`show --follow --zenoh --figure`) the other;
a GO on the master starts the cue on both at one scheduled instant, and the skew of the
two figures' motion is measured from what each publishes."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from driver.show.run import read_log
from tests.driver.zenoh.loopback import config_file, free_port, session
from tests.e2e.test_hosts import finish, spawn
from tests.e2e.test_show import show_file, takes  # noqa: F401 - the takes fixture

pytestmark = pytest.mark.slow

TWO = """\
name = "duet"
ramp_s = 3.0

[[figure]]
name = "head"
profile = "figure.toml"
keys = ["keys.json"]

[[figure]]
name = "arm"
profile = "figure.toml"
keys = ["keys.json"]

[[cue]]
name = "hello"
takes_by_figure = { head = ["eight.jsonl"], arm = ["eight.jsonl"] }
"""


def events(log) -> list[tuple[str, str]]:
    try:
        return [(line["event"], line["what"]) for line in read_log(log) if "event" in line]
    except (FileNotFoundError, ValueError):
        return []


def wait(what, processes, timeout_s: float = 120.0, every=None):
    end = time.monotonic() + timeout_s
    while not what():
        for p in processes:
            assert p.poll() is None, p.communicate()
        assert time.monotonic() < end, "timed out"
        if every is not None:
            every()
        time.sleep(0.05)


def skew_s(a: list[dict], b: list[dict]) -> float:
    """How much later `b`'s cursor follows the same path as `a`'s: the shift (in 0.1 ms
    steps, ±30 ms) that best fits b's samples onto a's, interpolated, while a's moves.
    (The cursor is what the show schedules; the goals follow it through the same keys.)"""
    ta = np.array([j["time"] for j in a])
    ca = np.array([j["cursors"][0] for j in a])
    tb = np.array([j["time"] for j in b])
    cb = np.array([j["cursors"][0] for j in b])
    moving = np.abs(np.gradient(ca[:, 0])) > 1e-4
    lo, hi = ta[moving].min() + 0.05, ta[moving].max() - 0.05
    use = (tb > lo) & (tb < hi)
    shifts = np.arange(-0.03, 0.03, 0.0001)
    errors = [sum(np.mean((cb[use, k] - np.interp(tb[use] - d, ta, ca[:, k])) ** 2)
                  for k in range(3)) for d in shifts]
    return float(shifts[int(np.argmin(errors))])


def test_a_go_on_the_master_starts_the_cue_on_both_hosts_together(takes, tmp_path):  # noqa: F811
    path = show_file(takes, tmp_path, TWO)
    hub = free_port()
    peer = session(hub)
    joints: dict[str, list[dict]] = {"head": [], "arm": []}
    cues: list[dict] = []

    def heard(sample):
        key = str(sample.key_expr)
        got = json.loads(sample.payload.to_bytes())
        if key.endswith("/joints"):
            joints[key.split("/")[1]].append(got)
        elif key.endswith("/cue"):
            cues.append(got)
    peer.declare_subscriber("spatialkey/**", heard)
    logs = {"head": tmp_path / "head.jsonl", "arm": tmp_path / "arm.jsonl"}
    master = spawn("show", path, "--sim", "--figure", "head", "--input", "zenoh",
                   "--record", logs["head"], "--status", "off", "--priority", "normal",
                   "--zenoh", config_file(tmp_path, "master", None, (hub,)))
    follower = spawn("show", path, "--sim", "--figure", "arm", "--follow", "--record",
                     logs["arm"], "--status", "off", "--priority", "normal",
                     "--zenoh", config_file(tmp_path, "follower", None, (hub,)))
    both = (master, follower)
    try:
        wait(lambda: all(joints.values()), both)  # both running, heard
        # GO again until the master's cue is heard: one put before its subscription is
        # known to this peer is lost; one more after it, "no cue left to go".
        wait(lambda: cues, both, timeout_s=30,
             every=lambda: cues or peer.put("spatialkey/dxl_figure/action/go", b"{}"))
        for log in logs.values():
            wait(lambda log=log: ("end", "cue 1 'hello'") in events(log), both)
        for p in both:
            p.communicate(timeout=120)
    finally:
        finish(*both)
        peer.close()
    assert master.returncode == 0 and follower.returncode == 0
    assert len(cues) == 1 and cues[0]["name"] == "hello"
    at = cues[0]["at"]
    for name, log in logs.items():
        seen = events(log)
        assert ("cue", "cue 1 'hello' at 0.00 s") in seen or ("go", "cue 1 'hello'") in seen, \
            (name, seen)
    # Both figures' goals leave the first pose after the scheduled instant, not before.
    servo = "body:3"
    for name in joints:
        first = next(j for j in joints[name] if j["time"] > at - 0.3)
        before = [j for j in joints[name] if at - 0.3 < j["time"] < at - 0.02]
        assert all(j["goal"][servo] == first["goal"][servo] for j in before), name
    skew = skew_s(joints["head"], joints["arm"])
    print(f"cue start skew, arm after head: {skew * 1000:+.1f} ms")
    assert abs(skew) < 0.005  # on one machine: one clock; a late ramp would be 10 ms+


def two_hosts(takes, tmp_path, hub):  # noqa: F811
    path = show_file(takes, tmp_path, TWO)
    master = spawn("show", path, "--sim", "--figure", "head", "--input", "zenoh",
                   "--status", "off", "--priority", "normal",
                   "--zenoh", config_file(tmp_path, "master", None, (hub,)))
    follower = spawn("show", path, "--sim", "--figure", "arm", "--follow", "--status", "off",
                     "--priority", "normal",
                     "--zenoh", config_file(tmp_path, "follower", None, (hub,)))
    return master, follower


def test_an_estop_from_a_third_process_stops_both_hosts(takes, tmp_path):  # noqa: F811
    hub = free_port()
    peer = session(hub)
    running: set[str] = set()
    peer.declare_subscriber("spatialkey/*/status",
                            lambda s: running.add(str(s.key_expr).split("/")[1]))
    both = two_hosts(takes, tmp_path, hub)
    try:
        wait(lambda: running >= {"head", "arm"}, both)
        peer.put("spatialkey/estop", b'{"from": "stage manager"}')
        errs = [p.communicate(timeout=60)[1] for p in both]
    finally:
        finish(*both)
        peer.close()
    heard_first = []
    for p, err in zip(both, errs, strict=True):
        assert p.returncode == 1, err
        # Each stops on the e-stop: the stage manager's as it came, or (a busy machine
        # delaying it) as the other host, stopped by it first, passed it on to the show.
        assert ("estop: e-stop pressed on Zenoh spatialkey/estop" in err
                or "estop: e-stop pressed on show 'duet'" in err), err
        heard_first.append("estop: e-stop pressed on Zenoh spatialkey/estop" in err)
        assert "Traceback" not in err
    assert any(heard_first), errs  # the third process's e-stop itself reached a host


def test_killing_the_master_leaves_the_follower_under_its_policy(takes, tmp_path):  # noqa: F811
    import signal

    hub = free_port()
    peer = session(hub)
    running: set[str] = set()
    peer.declare_subscriber("spatialkey/*/status",
                            lambda s: running.add(str(s.key_expr).split("/")[1]))
    master, follower = both = two_hosts(takes, tmp_path, hub)
    try:
        wait(lambda: running >= {"head", "arm"}, both)
        master.send_signal(signal.SIGKILL)
        master.wait(timeout=30)
        time.sleep(1.0)
        assert follower.poll() is None  # still holding where it is, its loop running
        follower.send_signal(signal.SIGTERM)
        err = follower.communicate(timeout=60)[1]
    finally:
        finish(*both)
        peer.close()
    assert follower.returncode == 143, err
    assert "interrupt" in err and "Traceback" not in err

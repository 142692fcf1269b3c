"""The ``osc`` input source, driven by an outside OSC client (python-osc's own
`SimpleUDPClient` and bundle builder) over loopback UDP."""

from __future__ import annotations

import math
import random
import socket
import struct
import time

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.udp_client import SimpleUDPClient

from driver.errors import InputError, ProfileError
from driver.input import open_source
from driver.input.config import InputConfig, parse_input_config
from driver.input.sources import _osc

BOX = dict(box_min=(-1.0, -2.0, 0.0), box_max=(1.0, 2.0, 1.0))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(source, key: str, n: int, timeout_s: float = 10.0) -> None:
    """Until the receiver's thread has counted `n` of `key` (it runs beside the test)."""
    end = time.monotonic() + timeout_s
    while source.stats[key] < n:
        assert time.monotonic() < end, f"{key}: {source.stats[key]} of {n} after {timeout_s} s"
        time.sleep(0.002)


def settle(source, polls: int = 200, dt_s: float = 0.01):
    """Poll as a loop would, `dt_s` apart in the source's time; the last state."""
    state = None
    for _ in range(polls):
        source.now_s += dt_s
        state = source.poll(source.now_s)
    return state


def osc(spec: str = "osc:0", said: list | None = None, **config):
    tables = config.pop("tables", {})
    src = open_source(spec, InputConfig(**{**BOX, **config}, tables=tables), lambda: 0.0)
    src.now_s = 0.0
    if said is not None:
        src.say = said.append
    return src


def message(address: str, *args) -> bytes:
    """A message built by python-osc (a float past float32's range goes as a double)."""
    builder = OscMessageBuilder(address)
    for a in args:
        big = isinstance(a, float) and math.isfinite(a) and abs(a) > 3.4e38
        builder.add_arg(a, "d" if big else None)
    return builder.build().dgram


def bundle(at_s, *dgrams: bytes) -> bytes:
    """A bundle of built messages or bundles, timed `at_s` (python-osc's builder)."""
    b = OscBundleBuilder(at_s)
    for d in dgrams:
        b.add_content(OscBundle(d) if OscBundle.dgram_is_bundle(d) else OscMessage(d))
    return b.build().dgram


def test_an_outside_client_moves_the_cursor_in_cursor_units():
    with osc(layers=("body",)) as src:
        client = SimpleUDPClient("127.0.0.1", src.port)
        client.send_message("/spatialkey/cursor", [0.5, -1.5, 0.25])
        wait_for(src, "reports", 1)
        np.testing.assert_allclose(settle(src).cursor, [0.5, -1.5, 0.25])
        # The layer's own name reaches it too; a far jump is clamped to the box.
        client.send_message("/spatialkey/body/cursor", [9.0, -9.0, 0.5])
        wait_for(src, "reports", 2)
        np.testing.assert_allclose(settle(src).cursor, [1.0, -2.0, 0.5])
        assert src.estop == "/spatialkey/estop" and src.kind == "osc"


def test_a_jump_is_speed_limited_as_the_servos_are():
    with osc(tables={"osc": {"speed_box_per_s": 1.0}}) as src:
        start = settle(src, 1).cursor.copy()
        SimpleUDPClient("127.0.0.1", src.port).send_message("/spatialkey/cursor", [1.0, 2.0, 1.0])
        wait_for(src, "reports", 1)
        path = [settle(src, 1, dt_s=0.01).cursor.copy() for _ in range(150)]
        steps = np.abs(np.diff(np.vstack([start, *path]), axis=0))
        # One box width a second: x spans 2 units, so 0.02 per 10 ms poll at most.
        assert np.all(steps <= np.array([2.0, 4.0, 1.0]) * 0.01 + 1e-9)
        np.testing.assert_allclose(path[-1], [1.0, 2.0, 1.0])


def test_faders_move_one_axis_each_across_the_box():
    with osc(layers=("jaw",)) as src:
        client = SimpleUDPClient("127.0.0.1", src.port)
        client.send_message("/spatialkey/axis/x", 1.0)
        client.send_message("/spatialkey/jaw/axis/y", 0.25)
        client.send_message("/spatialkey/axis/z", 7.0)  # past the end: the box's end
        wait_for(src, "reports", 3)
        np.testing.assert_allclose(settle(src).cursor, [1.0, -1.0, 1.0])


def test_two_layers_share_one_port_each_on_its_own_address():
    port = free_port()
    with osc(f"osc:{port}", layers=("body",)) as body, osc(f"osc:{port}", layers=("jaw",)) as jaw:
        client = SimpleUDPClient("127.0.0.1", port)
        client.send_message("/spatialkey/cursor", [0.5, 0.5, 0.5])  # the first layer's
        client.send_message("/spatialkey/jaw/cursor", [-0.5, 1.0, 0.75])
        client.send_message("/spatialkey/body/axis/z", 0.0)
        wait_for(body, "reports", 3)
        np.testing.assert_allclose(settle(body).cursor, [0.5, 0.5, 0.0])
        np.testing.assert_allclose(settle(jaw).cursor, [-0.5, 1.0, 0.75])
        assert body.stats is jaw.stats  # one socket, one count


def test_a_port_taken_by_another_program_is_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.bind(("127.0.0.1", 0))
        port = other.getsockname()[1]
        with pytest.raises(InputError, match=rf"cannot listen on udp 127.0.0.1:{port}.*another"):
            osc(f"osc:{port}")


@pytest.mark.parametrize(("arg", "expected"), [
    ("", ("127.0.0.1", 9000)), ("9001", ("127.0.0.1", 9001)),
    ("0.0.0.0:9002", ("0.0.0.0", 9002)), ("[::1]:9003", ("::1", 9003)),
    ("::1:9004", ("::1", 9004)),
])
def test_the_spec_gives_port_and_host_loopback_unless_told(arg, expected):
    from driver.input.sources.osc import parse_address

    assert parse_address(arg) == expected


@pytest.mark.parametrize("spec", ["osc:http", "osc:70000", "osc:example.org:9000"])
def test_a_bad_spec_says_how_to_write_one(spec):
    with pytest.raises(InputError, match=r"osc:.*(UDP port|IP address)"):
        osc(spec)


def test_actions_fire_on_a_press_not_on_its_release():
    with osc() as src:
        client = SimpleUDPClient("127.0.0.1", src.port)
        client.send_message("/spatialkey/action/set_key", 1.0)
        client.send_message("/spatialkey/action/set_key", 0.0)  # the pad let go
        client.send_message("/spatialkey/action/record", [])
        client.send_message("/spatialkey/action/teach", 1)
        wait_for(src, "reports", 3)
        assert src.poll(1.0).actions == ("set_key", "record", "teach")
        assert src.poll(1.01).actions == ()  # each once


def test_recenter_brings_the_cursor_home_and_it_stays_there():
    with osc() as src:
        client = SimpleUDPClient("127.0.0.1", src.port)
        client.send_message("/spatialkey/cursor", [1.0, 1.0, 1.0])
        wait_for(src, "reports", 1)
        settle(src)
        client.send_message("/spatialkey/action/recenter", [])
        wait_for(src, "reports", 2)
        np.testing.assert_allclose(settle(src).cursor, [0.0, 0.0, 0.5])


def test_the_estop_is_honoured_whatever_its_arguments_or_time():
    with osc() as src:
        client = SimpleUDPClient("127.0.0.1", src.port)
        client.send_message("/spatialkey/estop", ["not", b"numbers"])
        wait_for(src, "estops", 1)
        assert "estop" in src.poll(1.0).actions
        assert "estop" not in src.poll(1.01).actions
        # In a bundle timed an hour ahead: at once (and the bundle's cursor is dropped).
        client.send(_Bundle(bundle(time.time() + 3600, message("/spatialkey/estop"))))
        wait_for(src, "estops", 2)
        assert "estop" in src.poll(1.02).actions
        client.send_message("/spatialkey/action/estop", 1.0)
        wait_for(src, "reports", 1)
        assert "estop" in src.poll(1.03).actions


class _Bundle:
    """Raw bytes as `SimpleUDPClient.send` takes a built packet."""

    def __init__(self, dgram: bytes):
        self.dgram = dgram


def test_a_future_bundle_runs_at_its_time_a_past_one_at_once():
    with osc() as src:
        client = SimpleUDPClient("127.0.0.1", src.port)
        client.send(_Bundle(bundle(time.time() - 5.0, message("/spatialkey/axis/x", 1.0))))
        wait_for(src, "reports", 1)
        assert settle(src).cursor[0] == pytest.approx(1.0)
        due_s = time.time() + 1.0
        client.send(_Bundle(bundle(due_s, message("/spatialkey/axis/x", 0.0),
                                   message("/spatialkey/action/set_key"))))
        wait_for(src, "datagrams", 2)
        state = settle(src, 10)
        if time.time() < due_s - 0.05:  # a loaded machine may have slept past it
            assert state.cursor[0] == pytest.approx(1.0) and state.actions == ()
        while time.time() < due_s + 0.05:
            time.sleep(0.01)
        state = src.poll(src.now_s + 0.01)
        assert state.actions == ("set_key",)
        assert settle(src).cursor[0] == pytest.approx(-1.0)
        # Nested: the inner bundle's own time; immediately inside a past one: at once.
        client.send(_Bundle(bundle(IMMEDIATELY, bundle(time.time() - 1,
                                                       message("/spatialkey/axis/x", 0.5)))))
        wait_for(src, "reports", 4)
        assert settle(src).cursor[0] == pytest.approx(0.0)


def test_the_allow_list_drops_everyone_else_and_counts_them():
    said: list[str] = []
    with osc(tables={"osc": {"allow": ["10.9.8.7"]}}, said=said) as src:
        client = SimpleUDPClient("127.0.0.1", src.port)
        client.send_message("/spatialkey/cursor", [1.0, 1.0, 1.0])
        client.send_message("/spatialkey/estop", [])
        wait_for(src, "denied", 2)
        state = settle(src)
        assert "estop" not in state.actions and src.stats["reports"] == 0
        np.testing.assert_allclose(state.cursor, [0.0, 0.0, 0.5])
        assert said == [f"osc udp 127.0.0.1:{src.port}: dropped a datagram from a sender "
                        "not in [input.osc] allow (from 127.0.0.1); more are counted, not shown"]
    with osc(tables={"osc": {"allow": ["::1", "127.0.0.1"]}}) as src:
        SimpleUDPClient("127.0.0.1", src.port).send_message("/spatialkey/axis/x", 1.0)
        wait_for(src, "reports", 1)


@pytest.mark.parametrize(("table", "key", "match"), [
    ({"allow": "127.0.0.1"}, "input.osc.allow", "a list of IP addresses"),
    ({"allow": ["studio.local"]}, "input.osc.allow", "no IP address"),
    ({"alow": []}, "input.osc.alow", "unknown key 'alow'"),
    ({"speed_box_per_s": 0}, "input.osc.speed_box_per_s", "above 0"),
])
def test_a_bad_osc_table_names_the_file_and_key(tmp_path, table, key, match):
    config = parse_input_config({"osc": table}, tmp_path / "rig.toml")
    with pytest.raises(ProfileError, match=match) as err:
        open_source("osc:0", config)
    assert err.value.key == key and "rig.toml" in str(err.value)


def test_an_input_table_for_no_source_kind_is_refused(tmp_path):
    with pytest.raises(ProfileError, match="unknown key 'osk'"):
        parse_input_config({"osk": {"allow": []}}, tmp_path / "rig.toml")
    with pytest.raises(ProfileError, match=r"expected a table \[input.osc\]"):
        parse_input_config({"osc": 3}, tmp_path / "rig.toml")


#: One of each kind of bad input, and the kind it is counted as.
BAD = [
    (message("/spatialkey/cursor", 1.0, 2.0), "type"),
    (message("/spatialkey/cursor", 1.0, 2.0, "three"), "type"),
    (message("/spatialkey/cursor", 1.0, math.nan, 0.0), "nonfinite"),
    (message("/spatialkey/axis/y", math.inf), "nonfinite"),
    (message("/spatialkey/action/set_key", 1.0, 2.0), "type"),
    (message("/spatialkey/nothing", 1.0), "unknown"),
    (message("/spatialkey/action/dance"), "unknown"),
    (b"\x00" * 12, "malformed"),
    (b"/spatialkey/cursor\x00\x00,fff\x00\x00\x00\x00", "malformed"),  # arguments cut off
    (b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", 400) + b"/a\x00\x00", "malformed"),
    (b"#bundle\x00\x00\x00", "malformed"),  # no room for its time tag
    (message("/spatialkey/axis/x", 0.5) + b"\x00" * _osc.MAX_DATAGRAM, "oversized"),
    (bundle(time.time() + 3600, message("/spatialkey/axis/x", 1.0)), "too_far"),
]


def test_each_kind_of_bad_input_is_counted_and_first_reported_once():
    said: list[str] = []
    with osc(said=said) as src:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
            for data, _ in BAD * 2:
                out.sendto(data, ("127.0.0.1", src.port))
        wait_for(src, "datagrams", 2 * len(BAD))
        state = settle(src, 5)
        expected = {kind: 2 * sum(k == kind for _, k in BAD) for _, kind in BAD}
        assert {k: src.stats[k] for k in expected} == expected
        assert src.stats["reports"] == 0 and src.stats["skipped"] == 2 * len(BAD)
        np.testing.assert_allclose(state.cursor, [0.0, 0.0, 0.5])  # nothing moved it
        assert len(said) == len(expected)  # once per kind
        assert any("an address spatialkey does not have (/spatialkey/nothing)" in s
                   for s in said)
    assert said[-1].endswith(f"0 message(s) taken, {2 * len(BAD)} dropped "
                             "(2 oversized, 8 malformed, 4 unknown, 6 type, 4 nonfinite, "
                             "2 too_far)")


def fuzz_datagrams(n: int, seed: int = 21):
    """`n` datagrams meant to break a parser: random bytes, valid packets cut and
    flipped, wrong types and counts, NaN, infinities and huge numbers, bundles that lie
    about their sizes or nest deep, on the addresses that move the cursor."""
    rng = random.Random(seed)
    addresses = ["/spatialkey/cursor", "/spatialkey/axis/x", "/spatialkey/axis/z",
                 "/spatialkey/body/cursor", "/spatialkey/action/set_key", "/spatialkey/x"]
    numbers = [math.nan, math.inf, -math.inf, 1e308, -1e308, 3.4e38, 1e-320, 0.0, -0.0,
               2**31 - 1, -(2**31), 5.0, -5.0]

    def valid():
        address = rng.choice(addresses)
        args = [rng.choice([*numbers, rng.uniform(-10, 10), "s", True, b"blob"])
                for _ in range(rng.choice([0, 1, 2, 3, 3, 3, 4]))]
        return message(address, *args)

    for i in range(n):
        kind = i % 6
        if kind == 0:
            yield bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 64)))
        elif kind == 1:
            data = bytearray(valid())
            for _ in range(rng.randrange(1, 4)):
                data[rng.randrange(len(data))] = rng.getrandbits(8)
            yield bytes(data[:rng.randrange(1, len(data) + 1)])
        elif kind == 2:
            yield valid()
        elif kind == 3:
            inner = valid()
            size = rng.choice([len(inner), len(inner) + 4, -4, 0, 3, 2**31 - 1])
            yield (b"#bundle\x00" + struct.pack(">Q", rng.getrandbits(64)) +
                   struct.pack(">i", size) + inner)
        elif kind == 4:
            data = valid()
            for _ in range(rng.randrange(1, 12)):
                data = b"#bundle\x00" + b"\x00" * 7 + b"\x01" + struct.pack(">i", len(data)) + data
            yield data
        else:
            tags = "".join(rng.choice("ifdsbhtTFNrm[]c") for _ in range(rng.randrange(0, 6)))
            yield (b"/spatialkey/cursor\x00\x00," + tags.encode() + b"\x00" * (4 - len(tags) % 4)
                   + bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 24))))


def test_ten_thousand_malformed_datagrams_never_move_the_cursor_past_its_limits():
    said: list[str] = []
    with osc(layers=("body",), said=said, tables={"osc": {"speed_box_per_s": 2.0}}) as src:
        limit = np.array([2.0, 4.0, 1.0]) * 2.0 * 0.01 + 1e-9
        previous = settle(src, 1).cursor
        sent = 0
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
            for data in fuzz_datagrams(10_000):
                out.sendto(data, ("127.0.0.1", src.port))
                sent += 1
                if sent % 100 == 0:  # paced, so the socket's buffer drops none
                    wait_for(src, "datagrams", sent)
                    for _ in range(3):
                        state = settle(src, 1)
                        assert np.all(np.isfinite(state.cursor))
                        assert np.all(state.cursor >= BOX["box_min"])
                        assert np.all(state.cursor <= BOX["box_max"])
                        assert np.all(np.abs(state.cursor - previous) <= limit)
                        previous = state.cursor
        wait_for(src, "datagrams", 10_000)
        assert src.stats["skipped"] > 5_000 and src.stats["reports"] > 100
        assert len(said) == len({s.split(" (")[0] for s in said})  # each kind once
        # Still listening, and still right.
        reports = src.stats["reports"]
        SimpleUDPClient("127.0.0.1", src.port).send_message("/spatialkey/cursor",
                                                            [0.25, 0.5, 0.75])
        wait_for(src, "reports", reports + 1)
        np.testing.assert_allclose(settle(src, 300).cursor, [0.25, 0.5, 0.75])

def test_while_the_polls_keep_up_the_poll_takes_each_datagram_and_the_thread_stays_off():
    # The receiver's thread cannot parse while the loop holds the interpreter: one that had
    # taken a datagram off the socket kept it from the poll, a tick late. While polls empty
    # the socket, it is theirs; when they stop, the thread reads it again.
    with osc() as src:
        client = SimpleUDPClient("127.0.0.1", src.port)
        checked = 0
        for k in range(20):
            settle(src, 1)
            polled_s = time.monotonic()
            client.send_message("/spatialkey/cursor", [k / 20, 0.0, 0.5])
            time.sleep(0.003)  # the tick's bus wait: the thread is free to run
            before = src.stats["reports"]
            if time.monotonic() - polled_s < _osc.HANDOFF_S * 0.8:
                checked += 1
                assert before == k, "the thread took a datagram a steady poll would have"
                settle(src, 1)
                assert src.stats["reports"] == k + 1  # taken by the poll after it
            else:  # a busy machine kept the test past the handoff: the thread's by now
                wait_for(src, "reports", k + 1)
        assert checked >= 10
        client.send_message("/spatialkey/cursor", [0.0, 0.0, 0.0])  # no poll: the thread's
        wait_for(src, "reports", 21)


def test_a_message_head_seen_before_reads_as_the_first_did_and_a_misfit_is_refused():
    # The receiver remembers the layout of the heads (address, type tags) it has read, so
    # a sender's next message skips python-osc's string reader: every outcome, args and
    # refusals alike, is the same as reading each datagram afresh.
    learning, fresh = (_osc.OscReceiver("127.0.0.1", 0) for _ in range(2))
    try:
        for rx in (learning, fresh):
            rx.attach(("body",), (-1.0,) * 3, (1.0,) * 3)
        head = message("/spatialkey/cursor", 0.5, -0.25, 1.0)
        known = [head, head[:-4], head + b"\0" * 4, head[:-4] + b"\x7f\x80\0\0",
                 message("/spatialkey/cursor", 1, 2**40, 0.5)]
        datagrams = [d for d in (*known, *fuzz_datagrams(3000, seed=5), *known)
                     if d.startswith(b"/")]
        for d in datagrams:
            fresh._layouts.clear()
            got, want = learning._parse(d), fresh._parse(d)
            assert repr(got) == repr(want), d  # repr: NaN is NaN, -0.0 keeps its sign
        assert learning._layouts  # it did learn some
        assert learning.stats == fresh.stats and learning.stats["malformed"] > 0
        assert learning._parse(head[:-4]) == (None, ())  # cut short: still refused
    finally:
        learning.close()
        fresh.close()

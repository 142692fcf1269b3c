"""The ``zenoh`` input source, fed by a Zenoh peer of the test's own over loopback."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from driver.errors import InputError, ProfileError
from driver.input import open_source
from driver.input.config import InputConfig
from driver.zenoh import hosts
from tests.driver.zenoh.loopback import config_file, free_port, session

BOX = dict(box_min=(-1.0, -2.0, 0.0), box_max=(1.0, 2.0, 1.0))


@pytest.fixture
def peer(tmp_path):
    """(the test's peer, the config the sources use): two sessions on loopback."""
    hub = free_port()
    test_peer = session(hub)
    hosts.configure(config_file(tmp_path, "figure", None, (hub,)))
    try:
        yield test_peer
    finally:
        hosts.configure(None)
        test_peer.close()
    assert not hosts._open, "a source left its session open"


def zenoh_source(spec="zenoh", said=None, layers=("body",), figure="fig", **config):
    """A source on the peer's keys; never stale unless `stale_after_s` is given (the polls
    run in simulated time, the samples in real time)."""
    tables = config.pop("tables", {})
    config.setdefault("stale_after_s", 0.0)
    src = open_source(spec, InputConfig(**{**BOX, **config}, tables=tables, layers=layers,
                                        figure=figure), lambda: 0.0)
    src.now_s = 0.0
    src.said = said if said is not None else []
    src.say = src.said.append
    return src


def until(what, timeout_s: float = 20.0, send=None, src=None):
    """Until `what()`, sending (`send()`) every 20 ms; polling `src` meanwhile, 0.1 ms
    apart in its time (the poll takes what came)."""
    end = time.monotonic() + timeout_s
    while True:
        if src is not None:
            src.now_s += 1e-4
            src.last = src.poll(src.now_s)
        if what():
            return
        assert time.monotonic() < end, f"timed out; {src.stats if src is not None else ''}"
        if send is not None:
            send()
        time.sleep(0.02)


def taken(src, key: str, n: int, send=None):
    """Until the source's poll has counted `n` of `key` (sending with `send()`)."""
    until(lambda: src.stats[key] >= n, send=send, src=src)


def ready(src, peer, at=(0.0, 0.0, 0.5)):
    """A cursor sample sent until the source took it: the peer knows of its subscriptions
    (a put before that goes nowhere)."""
    taken(src, "samples", src.stats["samples"] + 1,
          send=lambda: peer.put("spatialkey/fig/cursor", cursor(*at)))


def settle(src, polls: int = 200, dt_s: float = 0.01):
    state = None
    for _ in range(polls):
        src.now_s += dt_s
        state = src.poll(src.now_s)
    return state


def cursor(x, y, z) -> bytes:
    return json.dumps({"cursor": [x, y, z]}).encode()


def test_a_peer_s_cursor_moves_it_and_the_newest_sample_wins(peer):
    with zenoh_source() as src:
        taken(src, "samples", 1,
              send=lambda: peer.put("spatialkey/fig/cursor", cursor(0.1, 0.1, 0.1)))
        for x in (0.2, -0.4, 0.5):
            peer.put("spatialkey/fig/cursor", cursor(x, 1.5, 0.75))
        time.sleep(0.5)  # all three there before the next poll: it takes the newest only
        got = src.stats["samples"]
        state = settle(src)
        assert src.stats["samples"] == got + 1
        np.testing.assert_allclose(state.cursor, [0.5, 1.5, 0.75])
        peer.put("spatialkey/fig/cursor", cursor(9.0, -9.0, 9.0))  # clamped to the box
        taken(src, "samples", got + 2)
        np.testing.assert_allclose(settle(src, 400).cursor, [1.0, -2.0, 1.0])
        assert src.said == []


def test_layers_have_their_own_keys_and_the_first_has_the_plain_one(peer):
    with zenoh_source(layers=("body",)) as body, zenoh_source(layers=("jaw",)) as jaw:
        assert body.keys == ("spatialkey/fig/cursor", "spatialkey/fig/body/cursor")
        assert jaw.keys == ("spatialkey/fig/jaw/cursor",)
        taken(jaw, "samples", 1,
              send=lambda: peer.put("spatialkey/fig/jaw/cursor", cursor(0.5, 0.0, 0.5)))
        taken(body, "unknown", 1,
              send=lambda: peer.put("spatialkey/fig/arm/cursor", cursor(0.5, 0.0, 0.5)))
        np.testing.assert_allclose(settle(jaw).cursor, [0.5, 0.0, 0.5])
        np.testing.assert_allclose(settle(body).cursor, [0.0, 0.0, 0.5])  # unmoved
        assert body.said == ["Zenoh spatialkey/fig/cursor (+1): dropped a sample on a key "
                             "spatialkey does not have (spatialkey/fig/arm/cursor: no layer "
                             "of this run is called 'arm'); more are counted, not shown"]


def test_bad_samples_are_counted_said_once_and_move_nothing(peer):
    bad = [b"not json", b"[1, 2, 3]", json.dumps({"cursor": [1, 2]}).encode(),
           b'{"cursor": [NaN, 0, 0]}', json.dumps({"cursor": ["a", 0, 0]}).encode()]
    with zenoh_source() as src:
        ready(src, peer)
        for _ in range(3):
            for data in bad:  # one at a time: the poll takes a key's newest only
                n = src.stats["skipped"]
                peer.put("spatialkey/fig/cursor", data)
                taken(src, "skipped", n + 1)
            n = src.stats["skipped"]
            peer.put("spatialkey/fig/action/fly", b"{}")
            taken(src, "skipped", n + 1)
        state = settle(src)
        np.testing.assert_allclose(state.cursor, [0.0, 0.0, 0.5])
        assert state.actions == () and src.last.actions == ()
        assert (src.stats["malformed"], src.stats["type"], src.stats["nonfinite"],
                src.stats["action"]) == (6, 6, 3, 3)
        assert len(src.said) == 4 and all("more are counted, not shown" in s for s in src.said)
        assert any("an action spatialkey does not have ('fly'" in s for s in src.said)
    assert src.said[-1].endswith(f"{src.stats['samples']} sample(s) taken, 18 dropped "
                                 "(6 malformed, 6 type, 3 nonfinite, 3 action)")


def test_actions_and_estops_reach_the_poll(peer):
    with zenoh_source() as src:
        ready(src, peer)
        peer.put("spatialkey/fig/action/set_key", b"{}")
        taken(src, "reports", src.stats["samples"] + 1)
        assert src.last.actions == ("set_key",)
        assert src.poll(1.0).actions == ()  # once
        assert src.description == "Zenoh spatialkey/fig/cursor (+1)"
        peer.put("spatialkey/estop", b"")
        until(lambda: src.estops.pressed)
        assert "estop" in src.poll(1.1).actions
        # The loop's stop names the key the e-stop came on, as a run's own watch does,
        # so the message is the same whichever of the two saw it first.
        assert src.description == "Zenoh spatialkey/estop"
    with zenoh_source() as src:
        until(lambda: src.estops.pressed,
              send=lambda: peer.put("spatialkey/fig/estop", b"anything"))
        assert "estop" in src.poll(0.01).actions
        assert src.description == "Zenoh spatialkey/fig/estop"


def test_a_silent_input_leaves_the_cursor_where_it_was(peer):
    with zenoh_source(stale_after_s=0.5, tables={"zenoh": {"speed_box_per_s": 0.5}}) as src:
        ready(src, peer, (1.0, 2.0, 1.0))
        moving = settle(src, 10).cursor.copy()  # 0.1 s: on its way, not there
        assert 0.0 < moving[0] < 1.0
        settle(src, 50)  # silent for 0.6 s: stale, held where it was then
        held = src.state.cursor.copy()
        assert src.stats["stale"] == 1 and held[0] < 1.0
        np.testing.assert_allclose(settle(src, 100).cursor, held)
        assert src.said == ["Zenoh spatialkey/fig/cursor (+1): no sample for 0.5 s; the "
                            "cursor stays where it was"]
        peer.put("spatialkey/fig/cursor", cursor(-1.0, 0.0, 0.5))
        taken(src, "samples", src.stats["samples"] + 1)
        assert settle(src, 40).cursor[0] < held[0] - 0.3  # on its way again
        assert src.said[-1].endswith("samples again")


def test_on_stale_fault_stops_the_run(peer):
    with zenoh_source(stale_after_s=0.2, tables={"zenoh": {"on_stale": "fault"}}) as src:
        ready(src, peer)
        with pytest.raises(InputError, match=r"no sample for 0.2 s .*on_stale = \"fault\""):
            settle(src, 40)
    with pytest.raises(ProfileError, match=r"input\.zenoh\.on_stale"):
        zenoh_source(tables={"zenoh": {"on_stale": "panic"}})
    with pytest.raises(ProfileError, match=r"input\.zenoh\.speed"):
        zenoh_source(tables={"zenoh": {"speed": 3}})


def test_an_input_host_that_goes_away_is_said_by_name(peer, tmp_path):
    with zenoh_source() as src:
        token = peer.liveliness().declare_token("spatialkey/fig/inputs/performer1")
        time.sleep(0.3)
        token.undeclare()
        until(lambda: src.stats["lost"] >= 1)
        src.poll(src.now_s + 0.01)
        assert src.said == ["Zenoh spatialkey/fig/cursor (+1): the input host performe went "
                            "away (its session closed or its link dropped); the cursor stays "
                            "where it was"]


def test_a_key_of_its_own_and_no_figure(peer):
    with zenoh_source("zenoh:studio/puck", figure="") as src:
        assert src.keys == ("studio/puck",)
        taken(src, "samples", 1, send=lambda: peer.put("studio/puck", cursor(-0.5, 0.5, 0.5)))
        np.testing.assert_allclose(settle(src).cursor, [-0.5, 0.5, 0.5])
    with pytest.raises(InputError, match="give the key to listen on"):
        zenoh_source(figure="")

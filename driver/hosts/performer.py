"""The performer's host: a local input source published for a figure elsewhere
(``spatialkey input publish``).

`publish(source, host, figure, ...)` polls the source at `rate_hz` and puts its cursor
on ``spatialkey/<figure>/cursor`` (or ``<layer>/cursor``) every poll, moved or not, so
the figure can tell a performer holding still from one gone silent; each action it
fires on ``action/<name>``, and its e-stop on ``spatialkey/<figure>/estop`` (``--all``:
``spatialkey/estop``, every figure). While it runs it holds a liveliness token,
``spatialkey/<figure>/inputs/<zid>``, so the figure knows when this host goes away.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from driver.zenoh import wire


@dataclass(frozen=True)
class Published:
    """What a `publish` sent: cursor samples, actions, e-stops; how it ended."""

    samples: int
    actions: int
    estops: int
    ended: str  # "duration", "end of input", "quit", "estop"


def publish(source, host, figure: str, *, layer: str | None = None, rate_hz: float = 100.0,
            duration_s: float | None = None, estop_all: bool = False,
            clock: Callable[[], float] = time.monotonic, sleep=time.sleep,
            wall: Callable[[], float] = time.time, stop=None) -> Published:
    """Publish `source` until its end, `duration_s`, its quit or e-stop, or `stop` (an
    Event) is set."""
    import zenoh

    session = host.session
    drop = zenoh.CongestionControl.DROP
    cursor_key = wire.key(figure, *((layer,) if layer else ()), wire.CURSOR)
    estop_key = wire.ALL_ESTOP if estop_all else wire.key(figure, wire.ESTOP)
    cursor_pub = session.declare_publisher(cursor_key, congestion_control=drop, express=True)
    # Actions and e-stops are few and must arrive: reliable, blocking if the link is full.
    action_pubs: dict[str, zenoh.Publisher] = {}
    token = session.liveliness().declare_token(wire.key(figure, wire.INPUTS, host.zid))
    period_s = 1.0 / rate_hz
    samples = actions = estops = 0
    ended = "duration"
    t0_s = next_s = clock()
    end_s = None if duration_s is None else t0_s + duration_s
    source_end_s = getattr(source, "duration_s", None)
    try:
        while stop is None or not stop.is_set():
            now_s = clock()
            if end_s is not None and now_s >= end_s:
                break
            if source_end_s is not None and now_s - t0_s > source_end_s:
                ended = "end of input"
                break
            state = source.poll(now_s)
            cursor_pub.put(wire.encode({"cursor": [float(v) for v in state.cursor],
                                        "seq": samples, "time": wall()}))
            samples += 1
            for action in state.actions:
                if action == "estop":
                    session.put(estop_key, wire.encode({"from": host.zid, "time": wall()}),
                                congestion_control=zenoh.CongestionControl.BLOCK,
                                priority=zenoh.Priority.REAL_TIME)
                    estops += 1
                elif action == "quit":
                    ended = "quit"
                else:
                    pub = action_pubs.get(action)
                    if pub is None:
                        pub = action_pubs[action] = session.declare_publisher(
                            wire.key(figure, wire.ACTION, action),
                            congestion_control=zenoh.CongestionControl.BLOCK)
                    pub.put(wire.encode({"from": host.zid, "time": wall()}))
                    actions += 1
            if estops:
                ended = "estop"
            if ended in ("quit", "estop"):
                break
            next_s += period_s
            left_s = next_s - clock()
            if left_s > 0:
                sleep(left_s)
            else:
                next_s = clock()  # late: no burst to catch up
    finally:
        token.undeclare()
        cursor_pub.undeclare()
        for pub in action_pubs.values():
            pub.undeclare()
    return Published(samples, actions, estops, ended)

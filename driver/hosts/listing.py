"""The figures a host can hear (``spatialkey status --zenoh``): each figure's newest
``status`` sample, gathered for a while, and how far its host's clock is from this one's.

A figure publishes its status once a second (`driver.hosts.publisher`), so listening a
little over a second hears every running figure. The offset is the figure's wall clock in
its sample minus this host's when it arrived: the clocks' difference, late by the
sample's trip (well under a millisecond on one machine, more across a network).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from driver.zenoh import wire


@dataclass(frozen=True)
class Heard:
    figure: str
    status: dict
    offset_s: float  # its clock minus this host's, the trip included
    age_s: float  # since its newest status arrived


def listen(host, wait_s: float = 1.5, wall=time.time) -> list[Heard]:
    """Every figure heard on `host`'s session within `wait_s`, by name."""
    got: dict[str, tuple[dict, float]] = {}
    lock = threading.Lock()

    def on_status(sample) -> None:
        try:
            status = wire.decode(sample.payload.to_bytes())
        except wire.BadSample:
            return
        figure = str(sample.key_expr).split("/")[1]
        with lock:
            got[figure] = (status, wall())

    sub = host.session.declare_subscriber(f"{wire.ROOT}/*/{wire.STATUS}", on_status)
    try:
        time.sleep(wait_s)
    finally:
        sub.undeclare()
    now = wall()
    with lock:
        items = sorted(got.items())
    return [Heard(figure, status, _offset(status, at), now - at)
            for figure, (status, at) in items]


def _offset(status: dict, at: float) -> float:
    sent = status.get("time")
    return float(sent) - at if isinstance(sent, int | float) else float("nan")


def render(heard: list[Heard]) -> str:
    if not heard:
        return "no figure heard (is one running with --zenoh, on this config's network?)"
    rows = [("FIGURE", "STATE", "HOST", "RATE", "LAYERS", "TIME", "OFFSET", "STOP")]
    for h in heard:
        s = h.status
        rate = s.get("rate_hz")
        stop = s.get("stop", "")
        if stop and s.get("message"):
            stop = f"{stop}: {s['message']}"
        rows.append((h.figure, str(s.get("state", "?")), str(s.get("host", "?"))[:8],
                     "max" if rate is None else f"{rate:g} Hz",
                     ",".join(s.get("layers", [])) or "-", f"{s.get('t_s', 0):.1f} s",
                     f"{h.offset_s * 1000:+.1f} ms", stop[:60]))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in rows)

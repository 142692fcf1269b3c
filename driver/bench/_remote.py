"""A remote input on the live loop, for the sections that time one beside HID (`osc`,
`hosts`): one ``--rate max`` run of `driver.bench.loop`'s rig (six XL430 on the
wiretapped simulator, a feedback read every 4th tick) with an open source as its layer's
input and a client process feeding it, and the figures those runs reduce to.

The client is started while the simulator starts; it prints ``ready`` once it can send,
then waits for a line on its stdin, put there at the loop's first poll; ``delay_s`` after
that line it sends for ``span_s`` and prints the monotonic time of each send as JSON. The
loop's rate is counted over the same span (from ``delay_s`` after its first poll), with
or without a client.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from driver.profile import Profile

DELAY_S = 0.2  # from the loop's first poll to the client's first send: the loop warmed up


class Polled:
    """A source, and when the loop polled it with how many messages (its `counter` stat;
    None: none kept) it had taken by then; `on_first()` is called at the first poll."""

    def __init__(self, source, counter: str | None, on_first=None):
        self.source, self.kind, self.description = source, source.kind, source.description
        self.counter, self.on_first = counter, on_first
        self.duration_s: float | None = None
        self.polls: list[tuple[float, int]] = []

    def poll(self, now_s):
        if self.on_first is not None:  # the first poll: the loop runs
            self.on_first, on_first = None, self.on_first
            on_first()
        state = self.source.poll(now_s)
        if self.counter is not None:
            self.polls.append((now_s, self.source.stats[self.counter]))
        return state

    def close(self) -> None:
        self.source.close()


def remote_run(profile: Profile, keys, opened, counter: str, client: Sequence[str] | None,
               span_s: float, delay_s: float = DELAY_S, sim=None) -> dict:
    """One run with the open source `opened` as the input, and the `client` command (None:
    no client) started beside it: the loop rate over the client's span, the tick jitter,
    and with a client each message's latency to the wire, sent, received and dropped. On
    the wiretapped simulator `sim` (a `TappedBus` of the profile's servos), or one of its own."""
    process = None if client is None else subprocess.Popen(
        list(client), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        return _run(profile, keys, opened, counter, process, span_s, delay_s, sim)
    finally:
        if process is not None and process.poll() is None:
            process.kill()
            process.communicate()


def _run(profile: Profile, keys, opened, counter: str, process: subprocess.Popen | None,
         span_s: float, delay_s: float, sim) -> dict:
    from driver.bench.loop import (
        INST_SYNC_WRITE,
        _latencies_ms,
        new_goals,
        recorded_run,
        tapped_rig,
    )

    with tapped_rig(profile, sim) as (sim, bus):
        go = None
        if process is not None:
            assert process.stdin is not None and process.stdout is not None
            if process.stdout.readline().strip() != "ready":
                raise RuntimeError(f"the client exited ({process.wait()}) before it was ready")

            def go(stdin=process.stdin) -> None:
                stdin.write("go\n")
                stdin.flush()

        source = Polled(opened, counter, go)
        sim.requests()
        result, goals, cursors = recorded_run(profile, bus, keys, source, opened.kind,
                                              delay_s + span_s + 0.3)
        requests = sim.requests()
        sent_s = (np.array(json.loads(process.communicate(timeout=60)[0])) if process
                  else None)
        stats = dict(opened.stats)
    polls_s = np.array([t for t, _ in source.polls])
    t0_s = polls_s[0] + delay_s
    span = (polls_s >= t0_s) & (polls_s < t0_s + span_s - 0.05)
    out = {"rate_hz": float(np.sum(span) / (span_s - 0.05)), "event": result.event,
           "jitter_p99_ms": result.timing.jitter_p99_ms}
    if sent_s is not None:
        writes_s = np.array([t for inst, t, _ in requests if inst == INST_SYNC_WRITE])
        writes_s = writes_s[writes_s >= polls_s[0]]
        out["latency_ms"] = _latencies_ms(sent_s, source.polls, new_goals(goals, cursors),
                                          writes_s)
        out["sent"], out["received"] = len(sent_s), stats[counter]
        out["dropped"] = stats["skipped"]
    return out


def beside_hid(out: dict, runs: dict[str, list[dict]], name: str, count: str) -> None:
    """Into `out`: the latency p50/p90/p99 of the best (lowest p99) of the `hid` runs and of
    the `name` runs, with their counts (`hid_reports`, `count`), and `p99_over_hid_ms`."""
    from driver.bench.loop import _percentiles

    for which, counted in (("hid", "hid_reports"), (name, count)):
        best = min(runs[which], key=lambda r: _percentiles(r["latency_ms"])[2])
        out[counted] = len(best["latency_ms"])
        for q, value in zip(("p50", "p90", "p99"), _percentiles(best["latency_ms"]),
                            strict=True):
            out[f"{which}_{q}_ms"] = value
    out["p99_over_hid_ms"] = out[f"{name}_p99_ms"] - out["hid_p99_ms"]


def sustained(out: dict, runs: dict[str, list[dict]], lost: str) -> None:
    """Into `out`: the fastest of the `idle` runs and of the `busy` runs (a client sending
    fast), their ratio, and the busy runs' messages sent, not received (`lost`) and dropped
    as bad."""
    idle = max(runs["idle"], key=lambda r: r["rate_hz"])
    out["idle_rate_hz"], out["idle_jitter_p99_ms"] = idle["rate_hz"], idle["jitter_p99_ms"]
    best = max(runs["busy"], key=lambda r: r["rate_hz"])
    out["sustained_rate_hz"] = best["rate_hz"]
    out["sustained_jitter_p99_ms"] = best["jitter_p99_ms"]
    out["sustained_sent"] = sum(r["sent"] for r in runs["busy"])
    out[lost] = sum(r["sent"] - r["received"] for r in runs["busy"])
    out["sustained_dropped"] = sum(r["dropped"] for r in runs["busy"])
    out["ratio"] = out["sustained_rate_hz"] / out["idle_rate_hz"] if out["idle_rate_hz"] else 0.0


def latency_details(f: dict, name: str, label: str, count: str, unit: str) -> list:
    """The p50 / p90 / p99 detail lines of `name` (shown as `label`, `count` of `unit`)
    and of HID, for a headline."""
    from driver.bench import detail

    return [detail(f"p50 / p90 / p99, {label}",
                   f"{f[f'{name}_p50_ms']:.2f} / {f[f'{name}_p90_ms']:.2f} / "
                   f"{f[f'{name}_p99_ms']:.2f} ms ({f[count]} {unit})"),
            detail("p50 / p90 / p99, HID",
                   f"{f['hid_p50_ms']:.2f} / {f['hid_p90_ms']:.2f} / "
                   f"{f['hid_p99_ms']:.2f} ms ({f['hid_reports']} reports)")]

"""OSC input on the live loop: a datagram leaving a client → the first byte of the
SYNC_WRITE computed from it, beside a HID report's (`driver.bench.loop`) in the same run;
and a client sending 1000 datagrams a second: loss, and the loop's rate with and without.

The rig is `driver.bench.loop`'s: six XL430 on a simulated 1 Mbps bus (the wiretapped
simulator logs each request's wire start), ``--rate max``, a feedback read every 4th
tick. The client is another process (python-osc's `SimpleUDPClient`) that stamps each
datagram with ``time.monotonic`` just before it sends it, on the clock the simulator's
wire log and the loop keep (CLOCK_MONOTONIC). Each datagram is a cursor far from the
last, and the source's speed limit is lifted, so the tick whose poll took it writes
goals computed from it (checked: its cursor and goals differ from the tick before).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from driver.profile import Profile

NAME = "osc"
TITLE = "OSC input: datagram → SYNC_WRITE on the wire, beside HID; 1000 datagrams a second"

LATENCY_EVERY_S = 0.0137  # as the HID reports of driver.bench.loop: unrelated to any tick
SUSTAINED_EVERY_S = 0.001
#: The client: after a start delay, sends a far cursor every PERIOD for SPAN seconds,
#: then prints the monotonic time of each send as JSON.
_CLIENT = """
import json, sys, time
from pythonosc.udp_client import SimpleUDPClient
port, delay_s, period_s, span_s = int(sys.argv[1]), *map(float, sys.argv[2:5])
client = SimpleUDPClient("127.0.0.1", port)
time.sleep(delay_s)
sent, start = [], time.monotonic()
for k in range(int(span_s / period_s)):
    due = start + k * period_s
    while (left := due - time.monotonic()) > 0:
        if left > 0.0005:
            time.sleep(0.0002)
    v = 0.8 if k % 2 else -0.8
    sent.append(time.monotonic())
    client.send_message("/spatialkey/cursor", [v, -v, v / 2])
print(json.dumps(sent))
"""


class _Polled:
    """The OSC source, and when the loop polled it with how many messages taken."""

    def __init__(self, source):
        self.source, self.kind, self.description = source, source.kind, source.description
        self.duration_s: float | None = None
        self.polls: list[tuple[float, int]] = []

    def poll(self, now_s):
        state = self.source.poll(now_s)
        self.polls.append((now_s, self.source.stats["reports"]))
        return state

    def close(self) -> None:
        self.source.close()


def _osc_run(profile: Profile, keys, span_s: float, period_s: float | None) -> dict:
    """One --rate max run with the OSC source; a client sends every `period_s` (None:
    no client). The loop rate, and with a client its datagrams' latencies and loss."""
    from driver.bench._wiretap import TappedBus
    from driver.bench.loop import INST_SYNC_WRITE, _latencies_ms
    from driver.bus import RigBus
    from driver.input import open_source
    from driver.live import Layer, LiveLoop
    from driver.recorders import Recorder
    from driver.session import input_config
    from spatialkey.performance import (
        PerformanceWriter,
        RecordedLayer,
        new_header,
        read_performance,
    )

    delay_s = 1.0  # the client's start: the loop is running by then
    servos = {s.id: s.model for s in profile.servos}
    config = dataclasses.replace(input_config(profile),
                                 tables={"osc": {"speed_box_per_s": 100.0}})
    with TappedBus("dynamixel2", servos, baudrate=1_000_000, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus, \
            tempfile.TemporaryDirectory() as tmp, \
            open_source("osc:0", config) as osc:
        source = _Polled(osc)
        client = None
        if period_s is not None:
            client = subprocess.Popen(
                [sys.executable, "-c", _CLIENT, str(osc.port), str(delay_s), str(period_s),
                 str(span_s)], stdout=subprocess.PIPE, text=True)
        record = Path(tmp) / "run.jsonl"
        header = new_header(profile=profile.name, rate_hz=None,
                            servos=[f"body:{s.id}" for s in profile.servos],
                            layers=[RecordedLayer("bench", "bench", "0" * 64, keys.joints, "")])
        loop = LiveLoop(profile, bus, [Layer("bench", keys, "bench", source, "osc")],
                        rate_hz=None, duration_s=delay_s + span_s + 0.3, feedback_every=4,
                        observers=[Recorder(PerformanceWriter(record, header))])
        sim.requests()
        result = loop.run()
        requests = sim.requests()
        sent_s = np.array(json.loads(client.communicate(timeout=60)[0])) if client else None
        perf = read_performance(record)
        goals, cursors = perf.goal_ticks(), perf.cursor_path()
        stats = dict(osc.stats)
    # The rate over the client's span only (or the same span of a run without one).
    polls_s = np.array([t for t, _ in source.polls])
    t0_s = polls_s[0] + delay_s
    span = (polls_s >= t0_s) & (polls_s < t0_s + span_s - 0.05)
    out = {"rate_hz": float(np.sum(span) / (span_s - 0.05)), "event": result.event}
    if sent_s is not None:
        writes_s = np.array([t for inst, t, _ in requests if inst == INST_SYNC_WRITE])
        writes_s = writes_s[writes_s >= polls_s[0]]
        changed = np.r_[True, np.any(np.diff(goals, axis=0) != 0, axis=1)
                        & np.any(np.diff(cursors, axis=0) != 0, axis=1)]
        out["latency_ms"] = _latencies_ms(sent_s, source.polls, changed, writes_s)
        out["sent"], out["received"] = len(sent_s), stats["reports"]
        out["dropped"] = stats["skipped"]
    return out


def run(quick: bool = False) -> dict:
    from driver.bench.loop import _keys, _percentiles, _profile, _run_max

    span_s, repeats = (1.0, 1) if quick else (2.0, 3)
    load_before = os.getloadavg()[0]
    runs: dict[str, list[dict]] = {"hid": [], "osc": [], "idle": [], "busy": []}
    with tempfile.TemporaryDirectory() as tmp:
        six = _profile(Path(tmp), 6)
        keys = _keys(six)
        for _ in range(repeats):  # interleaved: a busy spell hits every configuration
            runs["hid"].append(_run_max(six, keys, span_s, with_input=True))
            runs["osc"].append(_osc_run(six, keys, span_s, LATENCY_EVERY_S))
            runs["idle"].append(_osc_run(six, keys, span_s, None))
            runs["busy"].append(_osc_run(six, keys, span_s, SUSTAINED_EVERY_S))
    out: dict = {"repeats": repeats, "load_avg_before": load_before,
                 "load_avg_after": os.getloadavg()[0]}
    for name in ("hid", "osc"):
        best = min(runs[name], key=lambda r: _percentiles(r["latency_ms"])[2])
        out[f"{name}_datagrams" if name == "osc" else "hid_reports"] = len(best["latency_ms"])
        for q, value in zip(("p50", "p90", "p99"), _percentiles(best["latency_ms"]),
                            strict=True):
            out[f"{name}_{q}_ms"] = value
    out["p99_over_hid_ms"] = out["osc_p99_ms"] - out["hid_p99_ms"]
    out["idle_rate_hz"] = max(r["rate_hz"] for r in runs["idle"])
    best = max(runs["busy"], key=lambda r: r["rate_hz"])
    out["sustained_rate_hz"] = best["rate_hz"]
    out["sustained_sent"] = sum(r["sent"] for r in runs["busy"])
    out["sustained_lost"] = sum(r["sent"] - r["received"] for r in runs["busy"])
    out["sustained_dropped"] = sum(r["dropped"] for r in runs["busy"])
    out["ratio"] = out["sustained_rate_hz"] / out["idle_rate_hz"] if out["idle_rate_hz"] else 0.0
    return out


def headline(f: dict):
    from driver.bench import Headline, at_least, at_most, detail

    return [
        Headline("OSC datagram → its SYNC_WRITE on the wire, p99, --rate max",
                 f["osc_p99_ms"], "ms", baseline=f["hid_p99_ms"],
                 baseline_name="a HID report's", ratio=f["p99_over_hid_ms"],
                 ratio_name="ms over HID's",
                 goal=at_most(0.5, on="ratio", source="a remote control as quick as a "
                                                      "device on the host"),
                 details=[detail("p50 / p90 / p99, OSC",
                                 f"{f['osc_p50_ms']:.2f} / {f['osc_p90_ms']:.2f} / "
                                 f"{f['osc_p99_ms']:.2f} ms ({f['osc_datagrams']} datagrams)"),
                          detail("p50 / p90 / p99, HID",
                                 f"{f['hid_p50_ms']:.2f} / {f['hid_p90_ms']:.2f} / "
                                 f"{f['hid_p99_ms']:.2f} ms ({f['hid_reports']} reports)")]),
        Headline("OSC datagram → its SYNC_WRITE, p99 against 2 ms", f["osc_p99_ms"], "ms",
                 goal=at_most(2.0, source="under a 500 Hz tick")),
        Headline("loop rate with 1000 OSC datagrams a second", f["sustained_rate_hz"], "Hz",
                 baseline=f["idle_rate_hz"], baseline_name="with none",
                 ratio=f["ratio"], ratio_name="of it",
                 goal=at_least(0.95, on="ratio", source="a busy client does not slow the loop"),
                 details=[detail("datagrams sent / lost / dropped as bad",
                                 f"{f['sustained_sent']} / {f['sustained_lost']} / "
                                 f"{f['sustained_dropped']}"),
                          detail("load average, before / after",
                                 f"{f['load_avg_before']:.1f} / {f['load_avg_after']:.1f}")]),
        Headline("OSC datagrams lost at 1000 a second", f["sustained_lost"], "",
                 goal=at_most(0, source="none lost")),
    ]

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
import os
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from driver.profile import Profile

NAME = "osc"
TITLE = "OSC input: datagram → SYNC_WRITE on the wire, beside HID; 1000 datagrams a second"

LATENCY_EVERY_S = 0.0137  # as the HID reports of driver.bench.loop: unrelated to any tick
SUSTAINED_EVERY_S = 0.001
#: The client (`driver.bench._remote`'s): ready, then a line on stdin and a start delay,
#: sends a far cursor every PERIOD for SPAN seconds, then prints the monotonic time of each
#: send as JSON. The two datagrams are built before, so the time is the datagram's from
#: its send, not python-osc's building it (~0.15 ms when a send comes every 13.7 ms); it
#: sleeps to each send: one that spun for it would take a share of a core from the loop
#: and the simulator on a small machine, and time that, not the loop.
_CLIENT = """
import json, sys, time
from pythonosc.osc_message_builder import build_msg
from pythonosc.udp_client import SimpleUDPClient
port, delay_s, period_s, span_s = int(sys.argv[1]), *map(float, sys.argv[2:5])
client = SimpleUDPClient("127.0.0.1", port)
far = [build_msg("/spatialkey/cursor", [v, -v, v / 2]) for v in (-0.8, 0.8)]
print("ready", flush=True)
sys.stdin.readline()  # the loop's first poll
time.sleep(delay_s)
sent, start = [], time.monotonic()
for k in range(int(span_s / period_s)):
    if (left := start + k * period_s - time.monotonic()) > 0:
        time.sleep(left)
    sent.append(time.monotonic())
    client.send(far[k % 2])
print(json.dumps(sent))
"""


def _osc_run(profile: Profile, keys, span_s: float, period_s: float | None, sim=None) -> dict:
    """One --rate max run with the OSC source (on the wiretapped simulator `sim`, if given);
    a client sends every `period_s` (None: no client). The loop rate, and with a client its
    datagrams' latencies and loss."""
    from driver.bench._remote import DELAY_S, remote_run
    from driver.input import open_source
    from driver.session import input_config

    config = dataclasses.replace(input_config(profile),
                                 tables={"osc": {"speed_box_per_s": 100.0}})
    with open_source("osc:0", config) as osc:
        client = None if period_s is None else [
            sys.executable, "-c", _CLIENT, str(osc.port), str(DELAY_S), str(period_s),
            str(span_s)]
        return remote_run(profile, keys, osc, "reports", client, span_s, sim=sim)


def run(quick: bool = False) -> dict:
    from driver.bench._remote import beside_hid, sustained
    from driver.bench._wiretap import TappedBus
    from driver.bench.loop import _keys, _profile, _run_max

    span_s, repeats = (1.0, 1) if quick else (2.0, 3)
    load_before = os.getloadavg()[0]
    runs: dict[str, list[dict]] = {"hid": [], "osc": [], "idle": [], "busy": []}
    with tempfile.TemporaryDirectory() as tmp:
        six = _profile(Path(tmp), 6)
        keys = _keys(six)
        with TappedBus("dynamixel2", {s.id: s.model for s in six.servos},
                       baudrate=1_000_000, name="body") as sim:  # one simulator for every run
            for _ in range(repeats):  # interleaved: a busy spell hits every configuration
                runs["hid"].append(_run_max(six, keys, span_s, with_input=True, sim=sim))
                runs["osc"].append(_osc_run(six, keys, span_s, LATENCY_EVERY_S, sim))
                runs["idle"].append(_osc_run(six, keys, span_s, None, sim))
                runs["busy"].append(_osc_run(six, keys, span_s, SUSTAINED_EVERY_S, sim))
    out: dict = {"repeats": repeats, "load_avg_before": load_before,
                 "load_avg_after": os.getloadavg()[0]}
    beside_hid(out, runs, "osc", "osc_datagrams")
    sustained(out, runs, "sustained_lost")
    return out


def headline(f: dict):
    from driver.bench import Headline, at_least, at_most, detail
    from driver.bench._remote import latency_details

    return [
        Headline("OSC datagram → its SYNC_WRITE on the wire, p99, --rate max",
                 f["osc_p99_ms"], "ms", baseline=f["hid_p99_ms"],
                 baseline_name="a HID report's", ratio=f["p99_over_hid_ms"],
                 ratio_name="ms over HID's",
                 goal=at_most(0.5, on="ratio", source="a remote control as quick as a "
                                                      "device on the host"),
                 details=latency_details(f, "osc", "OSC", "osc_datagrams", "datagrams")),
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

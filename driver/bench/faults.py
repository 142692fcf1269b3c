"""How soon a servo that stops answering mid-run has the figure stopped.

The shipped figure (9 Dynamixel servos at 1 Mbps, ``stall_timeout_ms`` 250,
``on_fault = "hold"``) performs figure8 at 100 Hz in this process, against a
simulator with the product's own reply timeouts; 0.3 s after the run's first tick servo 1
is made ``absent`` (no replies) or ``delay_reply`` 0.1 s (every reply past its timeout).
``*_stop_ms`` is the worst, over the runs, of the time from that moment to the end
of the run (the hold policy sends nothing, so this is the stop itself); against it
the figure the README promises (Safety, Watchdog): the stall timeout plus one read
interval (the first read the servo misses comes at most that long after the fault:
``feedback_every`` ticks) plus one tick. Three runs per fault (``--quick``: one).
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

NAME = "faults"
TITLE = "A servo gone silent or late mid-run: fault to the figure stopped, against the stall timeout"

ROOT = Path(__file__).resolve().parents[2]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
RATE_HZ = 100.0
FAULT_AT_S = 0.3  # after the run's first tick
FAULTS = {"absent": {}, "late": {"delay_s": 0.1}}  # kind -> the simulator's fault params


def _stop_once(kind: str) -> tuple[float, str]:
    """(ms from the fault to the end of the run, the stop event)."""
    from importlib.resources import files

    from driver.bench._remote import Polled
    from driver.bus import RigBus
    from driver.input import open_source
    from driver.live import Layer, LiveLoop
    from driver.profile import load_profile
    from driver.session import input_config
    from sim import SimulatedBus
    from spatialkey import KeyframeSet

    profile = load_profile(FIGURE)
    (bus,) = profile.buses
    keys_path = Path(str(files("spatialkey") / "examples" / "figure_keys.json"))
    keys = KeyframeSet.load(keys_path)
    fault = "absent" if kind == "absent" else "delay_reply"
    with SimulatedBus(bus.protocol, {s.id: s.model for s in profile.servos},
                      baudrate=bus.baudrate, name=bus.name) as sim, \
            RigBus(profile.with_ports({bus.name: sim.port})) as rig, \
            open_source("figure8", input_config(profile)) as src:
        faulted_s: list[float] = []

        def inject() -> None:
            faulted_s.append(time.monotonic())
            sim.inject(fault, servo_id=1, **FAULTS[kind])

        timer = threading.Timer(FAULT_AT_S, inject)
        polled = Polled(src, None, timer.start)  # timed from the run's first tick
        loop = LiveLoop(profile, rig, [Layer("keys", keys, str(keys_path), polled, src.kind)],
                        rate_hz=RATE_HZ, duration_s=FAULT_AT_S + 10.0)
        try:
            result = loop.run()
        finally:
            timer.cancel()
            if timer.is_alive():  # an injection under way ends before the bus stops
                timer.join(30)
        stopped_s = time.monotonic()
    if not faulted_s:
        raise RuntimeError(f"bench faults: the run stopped before the fault ({result.event}: "
                           f"{result.message})")
    return (stopped_s - faulted_s[0]) * 1e3, result.event


def run(quick: bool = False) -> dict:
    import warnings

    from driver.bus.servoconfig import ServoConfigWarning
    from driver.profile import load_profile

    profile = load_profile(FIGURE)
    stall_ms = profile.safety.stall_timeout_s * 1e3
    read_ms = min(b.feedback_every for b in profile.buses) * 1e3 / RATE_HZ
    out: dict = {"load_avg_1min": os.getloadavg()[0], "stall_timeout_ms": stall_ms,
                 "read_interval_ms": read_ms, "tick_ms": 1e3 / RATE_HZ}
    out["promised_ms"] = stall_ms + read_ms + out["tick_ms"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ServoConfigWarning)  # the shipped servos' wide limits
        for kind in FAULTS:
            runs = [_stop_once(kind) for _ in range(1 if quick else 3)]
            out[f"{kind}_runs_ms"] = [round(ms, 1) for ms, _ in runs]
            out[f"{kind}_events"] = sorted({event for _, event in runs})
            out[f"{kind}_stop_ms"] = max(ms for ms, _ in runs)
    out["ratio"] = max(out[f"{k}_stop_ms"] for k in FAULTS) / out["promised_ms"]
    return out


def headline(f: dict):
    from driver.bench import Headline, at_most, detail

    rows = [detail(f"servo 1 {kind}: {', '.join(f[f'{kind}_events'])}, runs",
                   ", ".join(f"{ms:.0f}" for ms in f[f"{kind}_runs_ms"]) + " ms")
            for kind in FAULTS]
    rows.append(detail("load average", f["load_avg_1min"], ""))
    worst = max(f[f"{k}_stop_ms"] for k in FAULTS)
    return Headline("a servo gone silent or late → the figure stopped (worst)", worst, "ms",
                    baseline=f["promised_ms"],
                    baseline_name="stall_timeout_ms + a read interval + a tick",
                    ratio=f["ratio"], ratio_name="of it",
                    goal=at_most(1.0, on="ratio", source="the stall timeout holds, retries or not"),
                    details=rows)

"""Several buses worked at once: a RigBus tick against its busiest bus alone, on
simulated Dynamixel buses of XL430s at 1 Mbps (the simulator paces its replies at
the wire's speed), all measured in the same run, round by round in turn.

- Four buses of 5 servos each, and an uneven four (10 + 4 + 3 + 3) whose busiest
  bus sets the pace: a whole tick (the goal SYNC_WRITE on every bus, then the
  feedback read) against that busiest bus's own tick alone. Ideally the ratio is 1:
  a figure with four buses ticks as fast as its busiest bus.
- The even four at 115 200 baud, where a tick is ~10x longer and the simulators' CPU a
  small share of it.
- Two buses of 10: the feedback read alone, against one bus and against the two one
  after the other (`ratio` near 2 is ideal).
- The same four-bus read with a worker thread per bus, for comparison in the same run.
- The live loop itself (`driver.live.LiveLoop`) at ``--rate max`` on the even four, a
  feedback read of every servo every tick, against the same loop on their busiest bus
  alone.

The simulated buses are served by one process, as `sim serve PROFILE` serves a figure's
(`SimulatedBus.start_together`); the even four are timed with a process per bus too, for
comparison in the same run. The ticks run at the live loop's priority (``auto``). The
``cpu_*`` figures give the host's and the simulators' CPU per tick (``cpu_share``: what
the two ask of the cores within the busiest bus's own tick), ``sims_late_us`` how late
the slowest simulator's last reply of a tick came against the wire's schedule. Where the
time goes: docs/design/buses.md.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

NAME = "buses"
TITLE = "Buses in parallel: a RigBus tick on 2 and 4 buses vs the busiest bus alone"
SERVOS_PER_BUS = 10
EVEN = {"a": 5, "b": 5, "c": 5, "d": 5}
UNEVEN = {"a": 10, "b": 4, "c": 3, "d": 3}
TWO = {"a": SERVOS_PER_BUS, "b": SERVOS_PER_BUS}
BAUDRATE = 1_000_000
# The same even four at a slower rate, where the simulators' CPU is a small share of a
# tick: what the driver's parallelism gives when the far ends keep up.
SLOW_BAUDRATE = 115_200
# Reply timeouts with room for a loaded machine: a simulator descheduled for 100 ms then
# makes a slow round, not a failed section (the figures are medians of rounds).
SLACK_MS = 250.0
_SERVO = """
[servos.{bus}_{id}]
bus = "{bus}"
id = {id}
model = "XL430-W250"
zero = 2048
direction = 1
min_deg = -90.0
max_deg = 90.0
max_speed_dps = 200.0

[joints.{bus}_{id}]
axes = "z"
servos = ["{bus}_{id}"]
"""


@contextlib.contextmanager
def _rig(layout: dict[str, int], tmp: Path, baudrate: int = BAUDRATE, together: bool = True,
         head: str = ""):
    """A connected RigBus over simulated buses of `layout` {bus: servos}, and the sims:
    served by one process, as `sim serve PROFILE` serves a figure's, or (`together`
    False) a process each, as before. `head`: more profile text (a ``[safety]`` table)."""
    from driver.bus import RigBus
    from driver.profile import load_profile
    from sim import SimulatedBus

    name = f"bench_buses_{baudrate}_" + "_".join(map(str, layout.values()))
    text = f'name = "{name}"\n{head}' + "".join(
        f'[buses.{b}]\nprotocol = "dynamixel2"\nport = "unset-{b}"\nbaudrate = {baudrate}\n'
        for b in layout) + "".join(
        _SERVO.format(bus=b, id=i) for b, n in layout.items() for i in range(1, n + 1))
    path = tmp / f"{name}.toml"
    path.write_text(text)
    sims = [SimulatedBus("dynamixel2", {i: "XL430-W250" for i in range(1, n + 1)}, baudrate,
                         name=b) for b, n in layout.items()]
    try:
        if together:  # one process for the figure's buses, as `sim serve PROFILE` runs them
            SimulatedBus.start_together(sims)
        else:  # a process each, started together
            with ThreadPoolExecutor(len(sims)) as pool:
                list(pool.map(SimulatedBus.start, sims))
        profile = load_profile(path).with_ports({s.name: s.port for s in sims})
        with RigBus(profile, timeout_slack_ms=SLACK_MS) as rig:
            yield rig, sims
    finally:
        for sim in sims:
            sim.stop()


#: Each timed figure runs in this many blocks of its rounds, one after another; a block's
#: figure is its median, the section's the median of the blocks', and the spread of the
#: blocks' ratios (``*_min`` / ``*_max``) says how far one block's could swing.
BLOCKS = 5


def _blocks(calls, rounds: int) -> list[list[float]]:
    """`BLOCKS` blocks of `rounds` / `BLOCKS` interleaved rounds of `calls` (`per_call_us`):
    per block, each call's median µs."""
    from driver.bench._timing import per_call_us

    return [per_call_us(calls, [None], max(rounds // BLOCKS, 3)) for _ in range(BLOCKS)]


def _medians(blocks: list[list[float]]) -> list[float]:
    return [statistics.median(column) for column in zip(*blocks, strict=True)]


def _spread(key: str, ratios: list[float]) -> dict:
    return {f"{key}_min": min(ratios), f"{key}_max": max(ratios)}


def _ticks(rig):
    """(the rig's tick, its busiest bus's tick alone): goals (where the servos are, so
    nothing moves) written to every bus, then a feedback read."""
    busiest = max(rig.buses.values(), key=lambda b: len(b.ids))
    present = rig.read_positions()
    goals = dict(present)
    alone_goals = {i: present[busiest.servo_name(i)] for i in busiest.ids}

    def tick(_):
        rig.write_goals(goals)
        rig.read_feedback()

    def alone(_):
        busiest.write_goals(alone_goals)
        busiest.read_feedback()

    return tick, alone, busiest


def _cpu(sims, tick, alone, busiest_sim, n: int) -> dict:
    """Over `n` ticks: host and simulator CPU per tick, and how late the simulators' last
    replies of a tick came against the wire's schedule (the slowest simulator's mean;
    its own clock, `end_late_total_s`), for the rig's tick and the busiest bus's alone."""

    def late_s(sim) -> float:
        return sim.stats()["end_late_total_s"]

    def cpu_s() -> float:  # each process once (buses started together share one)
        return sum({s.pid: s.stats()["cpu_s"] for s in sims}.values())

    late_before = [late_s(s) for s in sims]
    sims_before = cpu_s()
    host_before = time.process_time()
    for _ in range(n):
        tick(None)
    host_s = time.process_time() - host_before
    sims_s = cpu_s() - sims_before
    late = max(late_s(s) - b for s, b in zip(sims, late_before, strict=True)) / n
    alone_before = late_s(busiest_sim)
    host_before = time.process_time()
    for _ in range(n):
        alone(None)
    alone_host_s = time.process_time() - host_before
    alone_late = (late_s(busiest_sim) - alone_before) / n
    return {"host_ms": host_s / n * 1e3, "sims_ms": sims_s / n * 1e3,
            "alone_host_ms": alone_host_s / n * 1e3,
            "late_us": late * 1e6, "alone_late_us": alone_late * 1e6}


def _four(layout: dict[str, int], tmp: Path, rounds: int, prefix: str,
          baudrate: int = BAUDRATE) -> dict:
    with (_rig(layout, tmp, baudrate) as (rig, sims),
          ThreadPoolExecutor(len(layout)) as pool):
        tick, alone, busiest = _ticks(rig)
        buses = list(rig.buses.values())

        def threads(_):  # a worker thread per bus, as RigBus worked before
            for future in [pool.submit(b.read_feedback) for b in buses]:
                future.result()

        blocks = _blocks([tick, alone, lambda _: rig.read_feedback(),
                          lambda _: busiest.read_feedback(), threads], rounds)
        tick_us, alone_us, read_us, read_alone_us, threads_us = _medians(blocks)
        busiest_sim = next(s for s in sims if s.name == busiest.name)
        cpu = _cpu(sims, tick, alone, busiest_sim, max(rounds // 3, 10))
        wire_ms = busiest.feedback_wire_s(len(busiest.ids)) * 1e3
    return {
        f"{prefix}_tick_ms": tick_us / 1000, f"{prefix}_busiest_tick_ms": alone_us / 1000,
        f"{prefix}_tick_vs_busiest": tick_us / alone_us,
        **_spread(f"{prefix}_tick_vs_busiest", [b[0] / b[1] for b in blocks]),
        f"{prefix}_read_ms": read_us / 1000, f"{prefix}_busiest_read_ms": read_alone_us / 1000,
        f"{prefix}_read_vs_busiest": read_us / read_alone_us,
        **_spread(f"{prefix}_read_vs_busiest", [b[2] / b[3] for b in blocks]),
        f"{prefix}_threads_read_ms": threads_us / 1000,
        f"{prefix}_read_wire_ms": wire_ms,
        f"{prefix}_cpu_host_ms": cpu["host_ms"], f"{prefix}_cpu_sims_ms": cpu["sims_ms"],
        f"{prefix}_busiest_cpu_host_ms": cpu["alone_host_ms"],
        f"{prefix}_sims_late_us": cpu["late_us"], f"{prefix}_busiest_sim_late_us": cpu["alone_late_us"],
        # The CPU a tick asks of the machine's cores within the busiest bus's own tick:
        # near 1, four simulators and the host cannot all be on time.
        f"{prefix}_cpu_share": (cpu["host_ms"] + cpu["sims_ms"])
        / ((os.cpu_count() or 1) * alone_us / 1000),
    }


def _loop_rate(layout: dict[str, int], tmp: Path, duration_s: float) -> float:
    """Ticks a second of the live loop at ``--rate max`` on simulated buses of `layout`,
    a feedback read of every servo every tick, figure-8 input, default priority."""
    from driver.bench.loop import _keys
    from driver.input import open_source
    from driver.live import Layer, LiveLoop
    from driver.session import input_config

    with _rig(layout, tmp, head="[safety]\nstall_timeout_ms = 1000\n") as (rig, _):
        profile = rig.profile
        keys = _keys(profile)
        source = open_source("figure8", input_config(profile), time.monotonic)
        loop = LiveLoop(profile, rig, [Layer("bench", keys, "bench", source, source.kind)],
                        rate_hz=None, duration_s=duration_s, feedback_every=1)
        result = loop.run()
        source.close()
    if result.event != "exit":
        raise RuntimeError(f"the live loop on buses {layout} stopped: {result.event}: "
                           f"{result.message}")
    return result.timing.rate_hz


def run(quick: bool = False) -> dict:
    from driver.realtime import loop_priority

    rounds = 30 if quick else 300
    figures: dict = {"servos_per_bus": SERVOS_PER_BUS, "baudrate": BAUDRATE,
                     "slow_baudrate": SLOW_BAUDRATE,
                     "load_average": os.getloadavg()[0], "cores": os.cpu_count()}
    # The ticks run at the live loop's priority, as `perform` runs a figure's (`--priority
    # auto`: real-time where permitted).
    with tempfile.TemporaryDirectory() as tmp, loop_priority("auto") as priority:
        figures["priority"] = priority.text
        with _rig(TWO, Path(tmp)) as (rig, _):
            a, b = rig.buses["a"], rig.buses["b"]
            blocks = _blocks([lambda _: a.read_feedback(),
                              lambda _: (a.read_feedback(), b.read_feedback()),
                              lambda _: rig.read_feedback()], rounds)
            one_ms, sequential_ms, parallel_ms = (us / 1000 for us in _medians(blocks))
        figures.update(_spread("parallel_vs_one", [blk[2] / blk[0] for blk in blocks]))
        figures.update({
            "one_bus_ms": one_ms,
            "two_buses_sequential_ms": sequential_ms,
            "two_buses_parallel_ms": parallel_ms,
            "ratio": sequential_ms / parallel_ms,
            "parallel_vs_one": parallel_ms / one_ms,
        })
        figures.update(_four(EVEN, Path(tmp), rounds, "even"))
        with _rig(EVEN, Path(tmp), together=False) as (rig, _):
            tick, alone, _ = _ticks(rig)
            tick_us, alone_us = _medians(_blocks([tick, alone], rounds))
        figures["even_procs_tick_vs_busiest"] = tick_us / alone_us
        figures.update(_four(UNEVEN, Path(tmp), rounds, "uneven"))
        figures.update(_four(EVEN, Path(tmp), max(rounds // 6, 5), "slow", SLOW_BAUDRATE))
    # The live loop itself, --rate max, on the even four and on their busiest bus alone:
    # rounds in turn, the best of each (the machine is shared).
    with tempfile.TemporaryDirectory() as tmp:
        rates: dict[str, list[float]] = {"four": [], "alone": []}
        for _ in range(1 if quick else 3):
            rates["four"].append(_loop_rate(EVEN, Path(tmp), 1.0 if quick else 2.0))
            rates["alone"].append(_loop_rate({"a": EVEN["a"]}, Path(tmp), 1.0 if quick else 2.0))
        figures["loop_four_hz"], figures["loop_alone_hz"] = max(rates["four"]), max(rates["alone"])
        figures["loop_alone_vs_four"] = figures["loop_alone_hz"] / figures["loop_four_hz"]
        figures.update(_spread("loop_alone_vs_four", [alone / four for four, alone in zip(
            rates["four"], rates["alone"], strict=True)]))
    return figures


def headline(f: dict):
    from driver.bench import Headline, at_most, detail

    goal = "a figure ticks as fast as its busiest bus"

    def spread(key: str, what: str = f"the ratio over its {BLOCKS} blocks of rounds"):
        return detail(f"{what}, min – max", f"{f[key + '_min']:.3g} – {f[key + '_max']:.3g}")

    def four(prefix: str, what: str) -> Headline:
        return Headline(
            f"a tick (goal write + feedback read) of {what}", f[f"{prefix}_tick_ms"], "ms",
            baseline=f[f"{prefix}_busiest_tick_ms"], baseline_name="the busiest bus alone",
            ratio=f[f"{prefix}_tick_vs_busiest"], ratio_name="× the busiest bus",
            goal=at_most(1.1, on="ratio", source=goal),
            details=[
                spread(f"{prefix}_tick_vs_busiest"),
                detail("feedback read alone", f"{f[f'{prefix}_read_ms']:.3g} ms, "
                       f"{f[f'{prefix}_read_vs_busiest']:.3g}× the busiest bus's "
                       f"{f[f'{prefix}_busiest_read_ms']:.3g} ms (wire "
                       f"{f[f'{prefix}_read_wire_ms']:.3g} ms)"),
                detail("the same read with a thread per bus",
                       f[f"{prefix}_threads_read_ms"], "ms"),
                detail("CPU a tick: host (the busiest bus alone), simulators",
                       f"{f[f'{prefix}_cpu_host_ms']:.3g} ms "
                       f"({f[f'{prefix}_busiest_cpu_host_ms']:.3g} ms), "
                       f"{f[f'{prefix}_cpu_sims_ms']:.3g} ms = "
                       f"{f[f'{prefix}_cpu_share']:.0%} of {f['cores']} cores over the "
                       "busiest bus's tick"),
                detail("simulators' last replies late (slowest), alone",
                       f"{f[f'{prefix}_sims_late_us']:.0f} µs, "
                       f"{f[f'{prefix}_busiest_sim_late_us']:.0f} µs"),
                detail("the ticks ran at", f.get("priority", "the bench's priority")),
                *([detail("the same with a simulator process per bus",
                          f[f"{prefix}_procs_tick_vs_busiest"], "× the busiest bus")]
                  if f"{prefix}_procs_tick_vs_busiest" in f else []),
            ])

    return [
        four("even", "4 buses × 5 servos"),
        four("uneven", "4 buses of 10 + 4 + 3 + 3 servos"),
        four("slow", f"4 buses × 5 servos at {f['slow_baudrate']} baud"),
        *([Headline(
            "the live loop at --rate max on 4 buses × 5 servos (a read of all every tick)",
            f["loop_four_hz"], "Hz", baseline=f["loop_alone_hz"],
            baseline_name="the same loop on the busiest bus alone",
            ratio=f["loop_alone_vs_four"], ratio_name="× the busiest bus alone's tick",
            goal=at_most(1.1, on="ratio", source=goal),
            details=[spread("loop_alone_vs_four", "the ratio round by round")])]
          if "loop_four_hz" in f else []),
        Headline(
            f"feedback read of 2 buses × {f['servos_per_bus']} servos in parallel",
            f["two_buses_parallel_ms"], "ms",
            baseline=f["one_bus_ms"], baseline_name="one bus alone",
            ratio=f["parallel_vs_one"], ratio_name="× one bus",
            goal=at_most(1.1, on="ratio", source=goal),
            details=[
                spread("parallel_vs_one"),
                detail("the two one after the other", f["two_buses_sequential_ms"], "ms"),
                detail("sequential / parallel (2 is ideal)", f["ratio"], "×"),
            ]),
    ]

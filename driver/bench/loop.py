"""The live loop on the simulated bus at 1 Mbps: rate against the wire, and input latency.

Each figure is the best of 3 interleaved runs (the machine is shared and noisy).

- ``--rate max`` with 6 and with 20 servos (write every tick, read every 4th):
  the loop rate achieved against the wire-limited rate, which is the ticks run
  divided by the simulator's own wire time for them (every byte at 10 bits,
  replies, return delays), so ``ratio`` is the share of the run the wire was
  busy. Also the p99 tick jitter (`driver.tickstats.TickStats`).
  The wire-limited rate is what a host that left the line idle for no time at
  all would reach with this traffic: every goal write, every feedback read
  (request, Return Delay Time, replies) back to back, as the simulator's wire
  model timed them. It is not computed from formulas here, so it cannot flatter
  the loop; nothing is skipped (a read every 4th tick, of every servo).
- Latency from a HID report (fake backend, real clock) to the first byte of
  the SYNC_WRITE that carries its effect on the wire, p50/p90/p99: the report's
  arrival time against the wire start the simulator logged for that write
  (`driver.bench._wiretap`). The write is that of the tick whose input poll took
  the report: its goals were computed from the new cursor (checked: the recorded
  cursor moved on that tick, and its goals differ from the tick before).
  The wire sets a floor: a report that comes just after a tick's input poll
  waits for that tick's write and then the feedback read behind it, however
  fast the host (docs/benchmarks.md gives the floors).
- The latency again with each feedback read taking two of the six servos in turn
  (``feedback_group``): a read holds the bus, and a shorter hold is a shorter wait.
- Jitter at a fixed 200 Hz (goal: p99 < 0.5 ms), 6 servos (every read
  of all six) and 20 servos (each read of 5 in turn: a read of all 20 with the
  write does not fit a 5 ms period at 1 Mbps), each
  with the loop at its default priority (``auto``: real-time where permitted,
  `driver.realtime`) and, in the same rounds, at ``normal``. The jitter is
  `driver.tickstats.TickStats`'s write jitter: each tick's SYNC_WRITE handed to the
  port, against the tick's slot on the 200 Hz grid, |(write − slot) − median|
  at p99 (the median is the steady compute before the write, not jitter). It
  holds all the loop does: its wake-up, its input poll and compute, and on a
  tick that collects a read, the wait for the read's last reply (the line is
  the servos' until then). Also, as a detail, the same against the write's
  start on the simulator's wire log (`driver.bench._wiretap`), which adds the
  pty's kernel worker and the simulator's own wake-up: what a servo would see
  if the simulator were the bus. The best of the rounds, as for the rates.
- ``--rate max`` at ``normal`` priority too, for the ratio without real-time.
- The 1-minute load average before and after: the machine is shared, and the
  figures only compare within a run.
- The same rig driven the LeRobot teleoperation way, in the same run: a fixed
  60 Hz loop, sync read of present positions then sync write, every tick.
"""

from __future__ import annotations

import contextlib
import os
import struct
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from driver.profile import Profile

NAME = "loop"
TITLE = ("Live loop: --rate max vs the wire at 1 Mbps; jitter at 200 Hz; input report → "
         "SYNC_WRITE on the wire")

BAUDRATE = 1_000_000
INST_SYNC_WRITE = 0x83
LEROBOT_HZ = 60.0
REPORT_EVERY_S = 0.0137  # input reports at a rate unrelated to any loop period
FIXED_HZ = 200.0
#: Servos per feedback read at FIXED_HZ: all six; five of twenty in turn (see above).
FIXED_GROUP = {6: None, 20: 5}


def _profile(folder: Path, n_servos: int):
    """A 1 Mbps Dynamixel rig of `n_servos` single-axis joints (port set later)."""
    from driver.profile import load_profile

    lines = [f'name = "bench{n_servos}"', "[safety]", "stall_timeout_ms = 1000",
             "[buses.body]", 'protocol = "dynamixel2"', 'port = "unset"',
             f"baudrate = {BAUDRATE}", "feedback_every = 4"]
    for i in range(1, n_servos + 1):
        lines += [f"[servos.s{i}]", 'bus = "body"', f"id = {i}", 'model = "XL430-W250"',
                  "zero = 2048", "direction = 1", "min_deg = -90.0", "max_deg = 90.0",
                  "max_speed_dps = 300.0",
                  f"[joints.j{i}]", 'axes = "z"', f'servos = ["s{i}"]']
    path = folder / f"bench{n_servos}.toml"
    path.write_text("\n".join(lines) + "\n")
    return load_profile(path)


def _keys(profile: Profile):
    """Six keys at the corners and centre of the cursor box, each joint at its own angles."""
    from driver.kinematics import joint_rotation
    from spatialkey import KeyframeSet

    rng = np.random.default_rng(6)
    cursors = [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]
    keys = KeyframeSet(tuple(j.name for j in profile.joints))
    for k, cursor in enumerate(cursors):
        keys = keys.add(f"k{k}", cursor, {j.name: joint_rotation("z", [rng.uniform(-60, 60)])
                                          for j in profile.joints})
    return keys


class _Timed:
    """An input source that remembers when the loop polled it (one poll per tick), and
    at its first poll queues the device's reports in real time from then on."""

    def __init__(self, source, device, duration_s: float):
        self.source, self.kind, self.description = source, source.kind, source.description
        self.device, self.span_s = device, duration_s
        self.duration_s = None
        self.polls: list[tuple[float, int]] = []
        self.report_s = np.zeros(0)
        self._base = 0

    def poll(self, now_s):
        if not self.polls:
            self._base = self.source.stats["reports"]
            self.report_s = now_s + np.arange(REPORT_EVERY_S, self.span_s - 0.05, REPORT_EVERY_S)
            for k, at_s in enumerate(self.report_s):
                v = 320 if k % 2 else -320  # a big step each report: the goals must move
                self.device.send(bytes([1]) + struct.pack("<6h", v, -v, v, 0, 0, 0),
                                 at_s=float(at_s))
        state = self.source.poll(now_s)
        self.polls.append((now_s, self.source.stats["reports"] - self._base))
        return state

    def close(self):
        self.source.close()


def _fake_joystick(clock, duration_s: float) -> _Timed:
    """A SpaceMouse-descriptor joystick (position mode) on the fake HID backend."""
    from driver.bench.input import SPACEMOUSE_WIRELESS
    from driver.input import open_source
    from driver.input.devices import DeviceInfo, FakeBackend, FakeDevice

    device = FakeDevice(DeviceInfo(b"bench", 0x256F, 0xC62E), SPACEMOUSE_WIRELESS, clock)
    source = open_source("joystick:256f:c62e", None, clock, backend=FakeBackend([device]))
    # One report through the whole decode path first: its first use costs tens of ms.
    device.send(bytes([1]) + struct.pack("<6h", 0, 0, 0, 0, 0, 0), at_s=clock())
    source.poll(clock())
    return _Timed(source, device, duration_s)


def _latencies_ms(report_s, polls, changed, writes_s) -> np.ndarray:
    """Report arrival → wire start of its tick's SYNC_WRITE (``writes_s[i]`` is tick i's:
    one write per tick), for the reports whose tick's cursor and goals changed."""
    seen = np.array([n for _, n in polls])
    out = []
    for k, at_s in enumerate(report_s):
        tick = int(np.searchsorted(seen, k + 1))  # first poll that had read report k
        if tick < min(len(writes_s), len(changed)) and changed[tick]:
            out.append(writes_s[tick] - at_s)
    return np.array(out) * 1e3


def _run_fixed(profile: Profile, keys, duration_s: float, priority: str) -> dict:
    """A FIXED_HZ run: its write jitter, on the host and on the simulator's wire."""
    from driver.bench._wiretap import TappedBus
    from driver.bus import RigBus
    from driver.input import open_source
    from driver.live import Layer, LiveLoop
    from driver.session import input_config
    from driver.tickstats import write_jitter_ms

    servos = {s.id: s.model for s in profile.servos}
    with TappedBus("dynamixel2", servos, baudrate=BAUDRATE, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus:
        source = open_source("figure8", input_config(profile), time.monotonic)
        loop = LiveLoop(profile, bus, [Layer("bench", keys, "bench", source, source.kind)],
                        rate_hz=FIXED_HZ, duration_s=duration_s, feedback_every=4,
                        feedback_group=FIXED_GROUP[len(servos)], priority=priority)
        sim.requests()
        result = loop.run()
        requests = sim.requests()
        source.close()
    if result.ticks < 2:  # no schedule to judge: not a perfect figure
        raise RuntimeError(f"the {len(servos)}-servo {FIXED_HZ:g} Hz run stopped after "
                           f"{result.ticks} ticks: {result.event}: {result.message}")
    due_s, write_s = loop.stats.schedule()
    wire_s = np.array([t for inst, t, _ in requests if inst == INST_SYNC_WRITE])
    # Each tick's write on the wire: the first SYNC_WRITE to start after it was handed
    # over (one clock, CLOCK_MONOTONIC, in both processes).
    at = np.searchsorted(wire_s, write_s)
    ok = at < len(wire_s)
    period_s = 1.0 / FIXED_HZ
    return {"rate_hz": result.timing.rate_hz, "priority": result.priority,
            "write_jitter_p99_ms": result.timing.write_jitter_p99_ms,
            "wire_jitter_p99_ms": write_jitter_ms(due_s[ok], wire_s[at[ok]]),
            "dropped": int(np.sum(np.round(np.diff(due_s) / period_s) > 1)),
            "event": result.event}


@contextlib.contextmanager
def tapped_rig(profile: Profile, sim=None):
    """`profile`'s one bus ("body") on a wiretapped simulator: `sim` (a `TappedBus` of its
    servos) if given, else one of its own; yields (sim, the open `RigBus`)."""
    from driver.bench._wiretap import TappedBus
    from driver.bus import RigBus

    servos = {s.id: s.model for s in profile.servos}
    with (contextlib.nullcontext(sim) if sim is not None
          else TappedBus("dynamixel2", servos, baudrate=BAUDRATE, name="body")) as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus:
        yield sim, bus


def recorded_run(profile: Profile, bus, keys, source, kind: str, duration_s: float,
                 **loop_args):
    """One --rate max run with `source` (of `kind`) driving the bench layer, a feedback
    read every 4th tick, recorded as perform records: (its result, each tick's goal ticks,
    each tick's cursor)."""
    from driver.live import Layer, LiveLoop
    from driver.recorders import Recorder
    from spatialkey.performance import (
        PerformanceWriter,
        RecordedLayer,
        new_header,
        read_performance,
    )

    header = new_header(profile=profile.name, rate_hz=None,
                        servos=[f"body:{s.id}" for s in profile.servos],
                        layers=[RecordedLayer("bench", "bench", "0" * 64, keys.joints, "")])
    with tempfile.TemporaryDirectory() as tmp:
        record = Path(tmp) / "run.jsonl"
        loop = LiveLoop(profile, bus, [Layer("bench", keys, "bench", source, kind)],
                        rate_hz=None, duration_s=duration_s, feedback_every=4,
                        observers=[Recorder(PerformanceWriter(record, header))], **loop_args)
        result = loop.run()
        perf = read_performance(record)
    return result, perf.goal_ticks(), perf.cursor_path()


def new_goals(goals: np.ndarray, cursors: np.ndarray) -> np.ndarray:
    """Per tick: its cursor and goals differ from the tick before's. Each message a bench
    client sends is far from the last, so such a tick is the one whose poll took it."""
    return np.r_[True, np.any(np.diff(goals, axis=0) != 0, axis=1)
                 & np.any(np.diff(cursors, axis=0) != 0, axis=1)]


def _run_max(profile: Profile, keys, duration_s: float, with_input: bool,
             feedback_group: int | None = None, priority: str = "auto", sim=None) -> dict:
    """One --rate max run of `profile` on a wiretapped simulator (`sim`, a `TappedBus`
    of its servos, if given; else one of its own)."""
    from driver.input import open_source
    from driver.session import input_config

    with tapped_rig(profile, sim) as (sim, bus):
        clock = time.monotonic
        if with_input:
            source = _fake_joystick(clock, duration_s)
        else:
            source = open_source("figure8", input_config(profile), clock)
        sim.requests()
        before = sim.stats()
        result, goals, cursors = recorded_run(profile, bus, keys, source, source.kind,
                                              duration_s, feedback_group=feedback_group,
                                              priority=priority)
        after = sim.stats()
        requests = sim.requests()
        source.close()
    wire_s = after["wire_time_s"] - before["wire_time_s"]
    out = {"servos": len(profile.servos), "rate_hz": result.timing.rate_hz,
           "wire_limited_hz": result.ticks / wire_s if wire_s else 0.0,
           "jitter_p99_ms": result.timing.jitter_p99_ms, "tick_p99_ms": result.timing.tick_p99_ms,
           "event": result.event, "priority": result.priority}
    out["ratio"] = out["rate_hz"] / out["wire_limited_hz"] if out["wire_limited_hz"] else 0.0
    if with_input:
        if not source.polls:  # a busy machine's simulator missed the start: say so
            raise RuntimeError(f"the {len(profile.servos)}-servo run stopped before its first "
                               f"tick: {result.event}: {result.message}")
        writes_s = np.array([t for inst, t, _ in requests if inst == INST_SYNC_WRITE])
        # Drop the start-up write (goal := present), which precedes the first tick.
        writes_s = writes_s[writes_s >= source.polls[0][0]]
        out["latency_ms"] = _latencies_ms(source.report_s, source.polls,
                                          new_goals(goals, cursors), writes_s)
    return out


def _run_lerobot(profile: Profile, keys, duration_s: float) -> dict:
    """LeRobot teleop: every tick read the follower's positions, then write the action."""
    from driver import safety
    from driver.bench._wiretap import TappedBus
    from driver.bus import RigBus
    from driver.tickmath import TickMath

    servos = {s.id: s.model for s in profile.servos}
    with TappedBus("dynamixel2", servos, baudrate=BAUDRATE, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus:
        clock = time.monotonic
        source = _fake_joystick(clock, duration_s)
        rig = TickMath(profile, [keys])
        names = rig.servo_names
        present = bus.read_positions()
        state = safety.start(safety.Limits.from_profile(profile),
                             [present[n] for n in names])
        bus.write_goals(dict(zip(names, state.command_ticks.tolist(), strict=True)))
        bus.set_torque(None, True)
        previous = rig.ticks_to_angles(state.position_ticks)
        cursors = np.zeros((1, 3))
        rig.goal_ticks(cursors, previous)  # compile and warm before timing, as LiveLoop does
        safety.step(state, state.command_ticks, 0.0)
        period_s = 1.0 / LEROBOT_HZ
        sim.requests()
        before = sim.stats()
        start_s = last_s = clock()
        ticks, changed, command, cursor = 0, [], None, None
        while clock() - start_s < duration_s:
            now_s = clock()
            bus.read_positions()  # robot.get_observation()
            state_in = source.poll(now_s)  # teleop.get_action()
            cursors[0] = state_in.cursor
            goals, previous = rig.goal_ticks(cursors, previous)
            state = safety.step(state, goals, now_s - last_s)
            last_s = now_s
            changed.append(command is None or bool(np.any(state.command_ticks != command)
                                                   and np.any(cursors[0] != cursor)))
            command, cursor = state.command_ticks, cursors[0].copy()
            bus.write_goals(dict(zip(names, command.tolist(), strict=True)))  # send_action
            ticks += 1
            # LeRobot's busy_wait(1/fps - dt): sleep the rest of the period.
            time.sleep(max(0.0, period_s - (clock() - now_s)))
        elapsed_s = clock() - start_s
        after = sim.stats()
        requests = sim.requests()
        bus.set_torque(None, False)
        source.close()
    writes_s = np.array([t for inst, t, _ in requests if inst == INST_SYNC_WRITE])
    wire_s = after["wire_time_s"] - before["wire_time_s"]
    return {"rate_hz": ticks / elapsed_s, "wire_busy_share": wire_s / elapsed_s,
            "latency_ms": _latencies_ms(source.report_s, source.polls, np.array(changed),
                                        writes_s)}


def _percentiles(values) -> tuple[float, float, float]:
    """p50, p90, p99: on a shared machine the p99 is the scheduler's, the p90 the loop's."""
    return tuple(map(float, np.percentile(values, [50, 90, 99]))) if len(values) else (0.0,) * 3


def run(quick: bool = False) -> dict:
    duration_s, repeats = (1.0, 1) if quick else (1.5, 3)
    load_before = os.getloadavg()[0]
    runs: dict[str, list[dict]] = {"six": [], "twenty": [], "group2": [], "lerobot": [],
                                   "six_normal": [], "twenty_normal": []}
    fixed: dict[tuple[int, str], list[dict]] = {(n, p): [] for n in (6, 20)
                                                for p in ("auto", "normal")}
    with tempfile.TemporaryDirectory() as tmp:
        six, twenty = _profile(Path(tmp), 6), _profile(Path(tmp), 20)
        # Interleaved, so a busy spell of the shared machine hits every configuration.
        for _ in range(repeats):
            runs["six"].append(_run_max(six, _keys(six), duration_s, with_input=True))
            runs["twenty"].append(_run_max(twenty, _keys(twenty), duration_s, with_input=False))
            # Each read taking a third of the servos in turn: the bus is held shorter.
            runs["group2"].append(_run_max(six, _keys(six), duration_s, with_input=True,
                                           feedback_group=2))
            runs["lerobot"].append(_run_lerobot(six, _keys(six), duration_s))
            runs["six_normal"].append(_run_max(six, _keys(six), duration_s, with_input=False,
                                               priority="normal"))
            runs["twenty_normal"].append(_run_max(twenty, _keys(twenty), duration_s,
                                                  with_input=False, priority="normal"))
            for (n, priority), got in fixed.items():
                profile = six if n == 6 else twenty
                got.append(_run_fixed(profile, _keys(profile), 2 * duration_s, priority))
    out: dict = {"repeats": repeats, "load_avg_before": load_before,
                 "load_avg_after": os.getloadavg()[0],
                 "priority": runs["six"][0]["priority"]}
    # Best of the repeats, figure by figure (as timeit does: noise only ever adds).
    for n, name in ((6, "six"), (20, "twenty")):
        best = max(runs[name], key=lambda r: r["ratio"])
        for key in ("rate_hz", "wire_limited_hz", "ratio", "jitter_p99_ms", "tick_p99_ms"):
            out[f"max_{n}_servos_{key}"] = best[key]
        best = max(runs[f"{name}_normal"], key=lambda r: r["ratio"])
        out[f"max_{n}_servos_normal_ratio"] = best["ratio"]
    for (n, priority), got in fixed.items():
        prefix = f"fixed_{n}_servos" + ("" if priority == "auto" else "_normal")
        best = min(got, key=lambda r: r["write_jitter_p99_ms"])
        for key in ("write_jitter_p99_ms", "wire_jitter_p99_ms", "rate_hz", "dropped"):
            out[f"{prefix}_{key}"] = best[key]
        out[f"{prefix}_stops"] = ",".join(sorted({r["event"] for r in got}))
    for prefix, name in (("latency", "six"), ("latency_group2", "group2"),
                         ("lerobot_60hz_latency", "lerobot")):
        best = min(runs[name], key=lambda r: _percentiles(r["latency_ms"])[1])
        out[f"{prefix}_reports"] = len(best["latency_ms"])
        for q, value in zip(("p50", "p90", "p99"), _percentiles(best["latency_ms"]), strict=True):
            out[f"{prefix}_{q}_ms"] = value
    out["lerobot_60hz_rate_hz"] = max(r["rate_hz"] for r in runs["lerobot"])
    out["lerobot_60hz_wire_busy_share"] = max(r["wire_busy_share"] for r in runs["lerobot"])
    out["ratio"] = out["max_6_servos_ratio"]
    for q in ("p50", "p90", "p99"):
        theirs = out[f"lerobot_60hz_latency_{q}_ms"]
        out[f"latency_{q}_vs_lerobot"] = out[f"latency_{q}_ms"] / theirs if theirs else 0.0
    return out


def headline(f: dict):
    import dataclasses

    from driver.bench import Headline, at_least, at_most, detail

    goal = at_least(0.9, on="ratio", source="the loop keeps the wire busy")
    heads = [Headline(f"--rate max, {n} servos at 1 Mbps", f[f"max_{n}_servos_rate_hz"], "Hz",
                      baseline=f[f"max_{n}_servos_wire_limited_hz"],
                      baseline_name="wire-limited", ratio=f[f"max_{n}_servos_ratio"],
                      ratio_name="of wire-limited", goal=goal) for n in (6, 20)]
    heads[-1] = dataclasses.replace(heads[-1], details=[
        detail("at normal priority, of wire-limited, 6 / 20 servos",
               f"{f['max_6_servos_normal_ratio']:.3f} / {f['max_20_servos_normal_ratio']:.3f}"),
        detail("p99 tick jitter, 6 / 20 servos",
               f"{f['max_6_servos_jitter_p99_ms']:.2f} / {f['max_20_servos_jitter_p99_ms']:.2f} ms"),
        detail("HID report → its SYNC_WRITE on the wire, p50 / p90 / p99",
               f"{f['latency_p50_ms']:.2f} / {f['latency_p90_ms']:.2f} / "
               f"{f['latency_p99_ms']:.2f} ms"),
        detail("  reads of 2 servos in turn (--feedback-group 2)",
               f"{f['latency_group2_p50_ms']:.2f} / {f['latency_group2_p90_ms']:.2f} / "
               f"{f['latency_group2_p99_ms']:.2f} ms"),
        detail("  LeRobot's 60 Hz read-then-write loop",
               f"{f['lerobot_60hz_latency_p50_ms']:.2f} / {f['lerobot_60hz_latency_p90_ms']:.2f}"
               f" / {f['lerobot_60hz_latency_p99_ms']:.2f} ms"),
    ])
    jitter_goal = at_most(0.5, source="a tenth of a 200 Hz tick")
    for n in (6, 20):
        normal = f[f"fixed_{n}_servos_normal_write_jitter_p99_ms"]
        value = f[f"fixed_{n}_servos_write_jitter_p99_ms"]
        heads.append(Headline(
            f"p99 write jitter at a fixed 200 Hz, {n} servos ({f['priority']} priority)", value,
            "ms", baseline=normal, baseline_name="the loop at normal priority",
            ratio=value / normal if normal else None, ratio_name="× normal", goal=jitter_goal))
    heads[-1] = dataclasses.replace(heads[-1], details=[
        detail("on the simulator's wire log, 6 / 20 servos (at normal priority)",
               f"{f['fixed_6_servos_wire_jitter_p99_ms']:.2f} / "
               f"{f['fixed_20_servos_wire_jitter_p99_ms']:.2f} ms "
               f"({f['fixed_6_servos_normal_wire_jitter_p99_ms']:.2f} / "
               f"{f['fixed_20_servos_normal_wire_jitter_p99_ms']:.2f})"),
        detail("rate, dropped ticks, runs ended by, 6 / 20 servos",
               f"{f['fixed_6_servos_rate_hz']:.1f} Hz, {f['fixed_6_servos_dropped']}, "
               f"{f['fixed_6_servos_stops']} / {f['fixed_20_servos_rate_hz']:.1f} Hz, "
               f"{f['fixed_20_servos_dropped']}, {f['fixed_20_servos_stops']}"),
        detail("load average, before / after",
               f"{f['load_avg_before']:.1f} / {f['load_avg_after']:.1f}"),
    ])
    return heads

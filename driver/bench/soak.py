"""A show runs for hours: the loop's tick time, status cadence and memory over a long
run with a long recording as its input, first stretch against last.

The real `LiveLoop` runs at 100 Hz on the simulator (9 servos at 4 Mbps, feedback
every 4th tick, the run recorded) on a compressed clock: the loop's sleeps are skipped
and added to its clock, so each tick does all its real work (poll, compute, the goal
write and feedback read through the pty, the recording, the status line) but an hour
of ticks takes as long as their work. Its input is a recording an hour long
(`recording:`), played from start to end over the run. Measured in the same run:

- tick time (a tick's start to the end of its bus traffic) p50/p99 over the first
  and the last ten minutes (the first and last fifth when quick), ratio last/first;
- the plain status line's intervals in the loop's time (due once a second): their mean,
  and how many came over 1.1 s;
- the process's resident memory after the first minute and at the end;
- the recording source's poll, as the loop called it, first window against last; and
  the path's per-call cost over the whole recording against the same path cut to its
  first minute, with the former way (np.interp per axis) beside it.

The simulated servos move in real time, so at the compressed clock they lag the
goals: the rig's tracking check is set out of the way (this measures time and memory).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

NAME = "soak"
TITLE = "A long run: first vs last ten minutes' tick time, status cadence, memory"
RATE_HZ = 100.0
SERVOS = 9
WINDOW_S = 600.0  # the first and the last ten minutes


class _CompressedClock:
    """Monotonic time plus every sleep asked of it, skipped: a loop that sleeps most of
    its period runs as fast as its work allows and reads its own time as if it had."""

    def __init__(self):
        self.skipped_s = 0.0

    def now(self) -> float:
        return time.monotonic() + self.skipped_s

    def sleep(self, dt_s: float) -> None:
        self.skipped_s += max(0.0, dt_s)


class _Watched:
    """The loop's input, its polls timed, and the process's memory read every
    `rss_every` polls (the figures go in preallocated arrays: the watch must not grow)."""

    def __init__(self, source, ticks: int, rss_every: int):
        self.source, self.kind, self.description = source, source.kind, source.description
        self.duration_s = source.duration_s
        self.poll_s = np.zeros(ticks + 10)
        self.rss = np.zeros((ticks + 10) // rss_every + 2)
        self.rss_every, self.polls = rss_every, 0

    def poll(self, now_s):
        start = time.perf_counter()
        state = self.source.poll(now_s)
        k = self.polls
        if k < len(self.poll_s):
            self.poll_s[k] = time.perf_counter() - start
        if k % self.rss_every == 0 and k // self.rss_every < len(self.rss):
            self.rss[k // self.rss_every] = rss_bytes()
        self.polls = k + 1
        return state

    def close(self):
        self.source.close()


class _StatusTimes:
    """A stream for the plain status view that keeps only each line's loop time."""

    def __init__(self):
        self.t_s: list[float] = []

    def write(self, text: str) -> int:
        if text.startswith("t="):
            self.t_s.append(float(text[2:text.index("s")]))
        return len(text)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


def rss_bytes() -> int:
    """This process's resident memory now (Linux: /proc/self/statm), 0 where unknown."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def write_recording(path: Path, servos, layers, duration_s: float) -> None:
    """A recording `duration_s` long at RATE_HZ: a slow path through the keys' box."""
    from spatialkey.performance import PerformanceWriter, new_header

    header = new_header(profile="bench", rate_hz=RATE_HZ, servos=servos, layers=layers)
    goals = dict.fromkeys(servos, 2048)
    with PerformanceWriter(path, header) as writer:
        for t in np.arange(int(duration_s * RATE_HZ)) / RATE_HZ:
            cursor = (0.6 * np.sin(2 * np.pi * t / 600), 0.6 * np.sin(2 * np.pi * t / 900),
                      0.4 * np.sin(2 * np.pi * t / 1300))
            writer.write_tick(t, [cursor], [0], goals)
        writer.close("exit", "", duration_s)


def _profile(folder: Path):
    """The synthetic rig of 9 one-axis joints, its tracking check out of the way: the
    simulated servos move in real time, and at the compressed clock the bumpless start's
    ramp outruns them (the soak measures time and memory, not tracking)."""
    from driver.bench._synthetic import profile_text
    from driver.profile import load_profile

    path = folder / "soak.toml"
    path.write_text(profile_text(["z"] * SERVOS) + "[safety]\ntracking_error_deg = 359\n")
    return load_profile(path)


def _windows(values: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    return values[:n], values[-n:]


def _path_costs(perf, quick: bool) -> dict:
    """The recording's path per call, over the whole recording, against the same path cut
    to its first minute (a tenth when quick); np.interp per axis (the former way) on the whole beside it."""
    from driver.bench._timing import per_call_us
    from driver.input.sources.script import script_path

    t, xyz, buttons = perf.times_s - perf.times_s[0], perf.cursor_path(0), perf.buttons_of(0)
    short = min(int(60 * RATE_HZ), len(t) // 10)  # a minute (a tenth when quick)
    whole, minute = script_path(t, xyz, buttons), script_path(t[:short], xyz[:short],
                                                              buttons[:short])
    n = 200 if quick else 2000
    rng = np.random.default_rng(24)
    at_whole, at_minute = rng.uniform(0, t[-1], n), rng.uniform(0, t[short - 1], n)

    def former(t_s):
        return np.array([np.interp(t_s, t, xyz[:, i]) for i in range(3)])

    # Interleaved over the same indices, so the machine's load hits both alike.
    whole_us, minute_us = per_call_us([lambda i: whole(at_whole[i]),
                                       lambda i: minute(at_minute[i])],
                                      range(n), 3 if quick else 5)
    former_us = per_call_us([former], list(at_whole[: n // 10]), 3)[0]
    return {"path_whole_us": whole_us, "path_minute_us": minute_us, "path_short_samples": short,
            "path_ratio": whole_us / minute_us, "path_former_us": former_us}


def run(quick: bool = False, run_s: float | None = None) -> dict:
    """The soak: an hour of the loop's time (a minute when quick), or `run_s` seconds."""
    from driver.bench._synthetic import rig_and_keys
    from driver.bus import RigBus
    from driver.input.sources.recording import recording_source
    from driver.live import Layer, LiveLoop, TickStats
    from driver.panel import StatusPanel
    from driver.recorders import Recorder
    from driver.session import input_config
    from driver.status import StatusView
    from sim import SimulatedBus
    from spatialkey.performance import (
        PerformanceWriter,
        RecordedLayer,
        new_header,
        read_performance,
    )

    run_s = run_s or (60.0 if quick else 3600.0)
    window_s = min(WINDOW_S, run_s / 5)
    rss_every = int(min(60.0, run_s / 20) * RATE_HZ)  # the first sample after this
    _, keys = rig_and_keys(["z"] * SERVOS, 6, seed=24)
    servos = [f"b:{i}" for i in range(1, SERVOS + 1)]
    layers = [RecordedLayer("soak", "soak.json", "0" * 64, keys.joints, "recording")]
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        profile = _profile(Path(tmp))
        take = Path(tmp) / "hour.jsonl"
        write_recording(take, servos, layers, run_s)
        read_start = time.perf_counter()
        perf = read_performance(take)
        read_s = time.perf_counter() - read_start
        out: dict = {"run_s": run_s, "window_s": window_s, "servos": SERVOS,
                     "rss_start_s": rss_every / RATE_HZ,
                     "recording_mb": take.stat().st_size / 1e6, "recording_ticks": len(perf.ticks),
                     "recording_read_s": read_s}
        out |= _path_costs(perf, quick)
        clock = _CompressedClock()
        config = input_config(profile, [keys])
        ticks = int(run_s * RATE_HZ)
        source = _Watched(recording_source(perf, 0, config, clock.now), ticks,
                          rss_every)
        status = _StatusTimes()
        header = new_header(profile=profile.name, rate_hz=RATE_HZ, servos=servos, layers=layers)
        with SimulatedBus("dynamixel2", {s.id: s.model for s in profile.servos},
                          baudrate=4_000_000, name="b") as sim, \
                RigBus(profile.with_ports({"b": sim.port})) as bus:
            loop = LiveLoop(profile, bus, [Layer("soak", keys, "soak.json", source, "recording")],
                            rate_hz=RATE_HZ, duration_s=run_s, feedback_every=4,
                            observers=[
                                Recorder(PerformanceWriter(Path(tmp) / "run.jsonl", header)),
                                StatusPanel(StatusView("plain", stream=status,
                                                       clock=time.perf_counter))],
                            clock=clock.now, sleep=clock.sleep, priority="normal")
            # Every tick's times, not the loop's 11-minute ring: the first window too. Its
            # pages touched now, so the run's own figures do not count as growth.
            loop.stats = loop.tick.stats = TickStats(1.0 / RATE_HZ, window=ticks + 10)
            for a in (loop.stats._start, loop.stats._busy, loop.stats._read):
                a.fill(0)
            wall_start = time.perf_counter()
            result = loop.run()
            out["wall_s"] = time.perf_counter() - wall_start
    if result.event != "exit" or result.ticks < 0.9 * ticks:
        raise RuntimeError(f"the soak run stopped after {result.ticks} of {ticks} ticks: "
                           f"{result.event}: {result.message}")
    n = int(window_s * RATE_HZ)
    count = loop.stats.count
    busy_ms = loop.stats._busy[:count] * 1e3
    first, last = _windows(busy_ms, n)
    for name, part in (("first", first), ("last", last)):
        out[f"tick_{name}_p50_ms"], out[f"tick_{name}_p99_ms"] = map(
            float, np.percentile(part, [50, 99]))
    out["tick_p50_ratio"] = out["tick_last_p50_ms"] / out["tick_first_p50_ms"]
    out["tick_p99_ratio"] = out["tick_last_p99_ms"] / out["tick_first_p99_ms"]
    polls_us = source.poll_s[:min(source.polls, len(source.poll_s))] * 1e6
    poll_first, poll_last = _windows(polls_us, n)
    out["poll_first_p50_us"], out["poll_last_p50_us"] = (float(np.median(poll_first)),
                                                         float(np.median(poll_last)))
    out["poll_ratio"] = out["poll_last_p50_us"] / out["poll_first_p50_us"]
    intervals = np.diff(status.t_s[1:])  # the first line comes at the first tick
    out["status_lines"] = len(status.t_s)
    # The mean is what drifts (a line every 1.5 s where frames no longer fitted a tick's
    # slack); one frame can wait for room up to FLAT_OUT_PERIOD_S on a busy machine.
    out["status_mean_s"] = float(np.mean(intervals))
    out["status_p50_s"], out["status_p99_s"] = map(float, np.percentile(intervals, [50, 99]))
    out["status_max_s"] = float(intervals.max())
    out["status_late"] = int(np.sum(intervals > 1.1))
    out["status_ratio"] = out["status_mean_s"] / 1.0
    rss = source.rss[source.rss > 0]
    out["rss_start_mb"], out["rss_end_mb"] = float(rss[1] / 1e6), float(rss[-1] / 1e6)
    out["rss_ratio"] = out["rss_end_mb"] / out["rss_start_mb"]
    out["ticks"], out["rate_hz"] = result.ticks, result.timing.rate_hz
    out["ratio"] = out["tick_p50_ratio"]
    out["load_avg_before"], out["load_avg_after"] = load_before, os.getloadavg()[0]
    return out


def headline(f: dict):
    from driver.bench import Headline, at_most, detail, fmt

    window = f"{f['window_s'] / 60:g} min"
    flat = "flat over a long run"
    return [
        Headline(f"tick p50, the last {window} of {f['run_s'] / 60:g} min at 100 Hz",
                 f["tick_last_p50_ms"], "ms", baseline=f["tick_first_p50_ms"],
                 baseline_name=f"the first {window}", ratio=f["tick_p50_ratio"],
                 ratio_name="× the first", goal=at_most(1.1, on="ratio", source=flat),
                 details=[
                     detail("recording input", f"{f['recording_ticks']} ticks, "
                            f"{f['recording_mb']:.0f} MB, read in {f['recording_read_s']:.1f} s"),
                     detail("the loop's poll of it, p50, first / last",
                            f"{f['poll_first_p50_us']:.1f} / {f['poll_last_p50_us']:.1f} µs"),
                     detail("the run", f"{f['ticks']} ticks at {f['rate_hz']:.1f} Hz in "
                            f"{f['wall_s']:.0f} s of wall time (sleeps skipped)"),
                     detail("load average, before / after",
                            f"{f['load_avg_before']:.1f} / {f['load_avg_after']:.1f}")]),
        Headline(f"tick p99, the last {window}", f["tick_last_p99_ms"], "ms",
                 baseline=f["tick_first_p99_ms"], baseline_name=f"the first {window}",
                 ratio=f["tick_p99_ratio"], ratio_name="× the first",
                 goal=at_most(1.1, on="ratio", source=flat)),
        Headline("plain status line, mean interval", f["status_mean_s"], "s",
                 baseline=1.0, baseline_name="due once a second", ratio=f["status_ratio"],
                 ratio_name="× due", goal=at_most(1.1, on="ratio", source="once a second"),
                 details=[detail("interval p50 / p99 / max", f"{f['status_p50_s']:.2f} / "
                                 f"{f['status_p99_s']:.2f} / {f['status_max_s']:.2f} s"),
                          detail("lines; intervals over 1.1 s",
                                 f"{f['status_lines']}; {f['status_late']}")]),
        Headline("resident memory at the end", f["rss_end_mb"], "MB",
                 baseline=f["rss_start_mb"], baseline_name=f"after the first {fmt(f['rss_start_s'], 's')}",
                 ratio=f["rss_ratio"], ratio_name="× the start",
                 goal=at_most(1.1, on="ratio", source=flat)),
        Headline(f"recording path per call, {f['recording_ticks']} samples", f["path_whole_us"],
                 "µs", baseline=f["path_minute_us"], baseline_name=f"its first {f['path_short_samples']} samples",
                 ratio=f["path_ratio"], ratio_name="× the short one",
                 goal=at_most(1.1, on="ratio", source="a tick's cost does not grow with the take"),
                 details=[detail("np.interp per axis (the former way), whole recording",
                                 f["path_former_us"], "µs")]),
    ]

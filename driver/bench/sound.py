"""A take timed on a sound's clock (`driver.sound`): its drift from the sound over ten
minutes, and how long a sound's sample takes to reach the wire as goals.

- Drift, file clock: a 10-minute WAV on the file clock, a loop's ticks at 100 Hz with
  jitter in simulated time (nothing waits ten minutes); each tick's ``t`` is stamped
  from the sound's position, written to a recording and read back, and compared with
  the sound's position at the tick's instant.
- Drift, device: the same ten minutes on a simulated output device whose sample clock
  runs `DEVICE_PPM` fast against the host's, its callbacks (`BLOCK_FRAMES` frames each)
  late by up to a millisecond: the sound's position at each tick against the frame
  the DAC plays then; the baseline is the loop's own clock from the first sample.
- Sound → wire: the live loop at 100 Hz on the simulated bus (a wiretapped
  simulator, one CLOCK_MONOTONIC), timed on a sound on the file clock: from the instant
  the sample a tick was computed for plays to the first byte of that tick's
  SYNC_WRITE on the wire. The bound is one audio block plus one tick.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

NAME = "sound"
TITLE = "A take on a sound's clock: drift over a 10-minute sound, sound sample → wire"

RATE_HZ = 100.0
SAMPLE_RATE_HZ = 48_000
LENGTH_S = 600.0
DEVICE_PPM = 100.0  # a cheap USB dongle's crystal is tens of ppm off
DEVICE_LATENCY_S = 0.02
CALLBACK_LATE_S = 0.001  # how late PortAudio's thread may run a callback (uniform)
TICK_JITTER_S = 0.002  # how far a tick may start from its slot (uniform, either way)


def write_silence(path: Path, length_s: float, rate_hz: int = SAMPLE_RATE_HZ) -> None:
    """A mono 16-bit WAV of `length_s` of silence, written a second at a time."""
    import soundfile

    block = np.zeros(rate_hz, dtype=np.int16)
    with soundfile.SoundFile(path, "w", rate_hz, 1, "PCM_16") as f:
        whole, rest = divmod(round(length_s * rate_hz), rate_hz)
        for _ in range(whole):
            f.write(block)
        f.write(block[:rest])


class SimulatedDevice:
    """An output device for a `driver.sound.DeviceSound` made without a stream: runs its
    callback for every block due by a monotonic instant (`run_until`), as PortAudio's
    thread would, with PortAudio's own clock offset from the host's, a sample clock
    `ppm` off the nominal rate, and each callback up to `late_s` late. `dac_frame(now_s)`
    is the frame the DAC plays at `now_s` (the truth the sound's clock should tell)."""

    def __init__(self, sound, start_s: float, *, ppm: float = 0.0,
                 latency_s: float = DEVICE_LATENCY_S, late_s: float = 0.0, seed: int = 0):
        self.sound, self.latency_s, self.late_s = sound, latency_s, late_s
        self.frame_s = 1.0 / (sound.sample_rate_hz * (1 + ppm * 1e-6))  # a frame's real time
        self.first_dac_s = start_s + latency_s  # block 0's first frame at the DAC
        self.blocks = 0
        self.rng = np.random.default_rng(seed)
        self.now_s = start_s
        self.out = np.zeros((sound.block_frames, sound._channels), dtype=np.float32)
        self.pa_offset_s = 12_345.678  # PortAudio's clock is its own
        self.started_block: int | None = None

    def clock(self) -> float:
        return self.now_s

    def run_until(self, now_s: float) -> None:
        n = self.sound.block_frames
        while True:
            dac_s = self.first_dac_s + self.blocks * n * self.frame_s
            called_s = dac_s - self.latency_s + self.rng.uniform(0, self.late_s)
            if called_s > now_s:
                break
            self.now_s = called_s
            playing = self.sound._plan is not None
            info = SimpleNamespace(currentTime=called_s + self.pa_offset_s,
                                   outputBufferDacTime=dac_s + self.pa_offset_s)
            self.sound._callback(self.out, n, info, None)
            if playing and self.started_block is None:
                self.started_block = self.blocks
            self.blocks += 1
        self.now_s = now_s

    def dac_position_s(self, now_s: float) -> float:
        """The sound's position the DAC plays at `now_s`: frames since the block the
        sound started in, over the nominal rate (what a listener's sample count says)."""
        if self.started_block is None:
            return 0.0
        start_s = self.first_dac_s + self.started_block * self.sound.block_frames * self.frame_s
        return max(0.0, (now_s - start_s) / self.frame_s / self.sound.sample_rate_hz)


def device_sound(path, start_s: float, channels: int | None = None, **device):
    """(a `DeviceSound` of `path` with no stream, on `channels` (default: the file's),
    its `SimulatedDevice`)."""
    import soundfile

    from driver.sound import DeviceSound, read_info

    info = read_info(path)
    clock_box: list = []
    sound = DeviceSound(info, lambda: clock_box[0].clock(), soundfile.SoundFile(info.path),
                        channels or info.channels, None, "a simulated device")
    sound.latency_s = device.get("latency_s", DEVICE_LATENCY_S)
    dev = SimulatedDevice(sound, start_s, **device)
    clock_box.append(dev)
    return sound, dev


def _tick_instants(length_s: float, seed: int) -> np.ndarray:
    """100 Hz slots over `length_s`, each start jittered, in increasing order."""
    rng = np.random.default_rng(seed)
    slots = np.arange(0.0, length_s, 1.0 / RATE_HZ)
    return np.maximum.accumulate(slots + rng.uniform(-TICK_JITTER_S, TICK_JITTER_S,
                                                     len(slots)).clip(-slots))


def _file_clock_drift(wav: Path, folder: Path) -> dict:
    """Ten minutes of ticks stamped from the file clock, through a recording."""
    from driver.sound import open_sound
    from spatialkey.performance import (
        PerformanceWriter,
        RecordedLayer,
        RecordedSound,
        new_header,
        read_performance,
    )

    base_s = 5_000.0
    now = [base_s]
    sound = open_sound(wav, output=False, clock=lambda: now[0])
    ticks_s = base_s + 0.013 + _tick_instants(LENGTH_S, seed=1)
    header = new_header(profile="bench", rate_hz=RATE_HZ, servos=["body:1"],
                        layers=[RecordedLayer("bench", "bench", "0" * 64, ("j",), "")],
                        sound=RecordedSound(sound.path, sound.sha256, sound.length_s,
                                            sound.sample_rate_hz, 1))
    record = folder / "take.jsonl"
    cursor, goals = [np.zeros(3)], {"body:1": 2048}
    started_s = None
    with sound, PerformanceWriter(record, header) as writer:
        sound.cue(0.0)
        for k, now_s in enumerate(ticks_s):
            t_s = sound.position_s(now_s)  # the loop's timebase, then its observers
            if k == 0:
                now[0] = now_s
                sound.start()
                started_s = now_s
            writer.write_tick(t_s, cursor, [0], goals)
    perf = read_performance(record)
    truth_s = ticks_s - started_s  # the sound's sample at each tick's instant
    error_s = np.abs(perf.times_s - truth_s)
    return {"file_drift_max_ms": float(error_s.max() * 1e3),
            "file_drift_end_ms": float(error_s[-1] * 1e3),
            "file_ticks": len(perf.times_s), "file_take_s": float(perf.times_s[-1])}


def _device_drift(wav: Path) -> dict:
    """Ten minutes on a simulated device `DEVICE_PPM` fast: the sound's clock against the
    DAC, and the loop's own clock (from the first sample heard) against it."""
    base_s = 7_000.0
    sound, dev = device_sound(wav, base_s, ppm=DEVICE_PPM, late_s=CALLBACK_LATE_S, seed=2)
    ticks_s = base_s + 0.004 + _tick_instants(LENGTH_S, seed=3)
    pos = np.empty(len(ticks_s))
    with sound:
        sound.cue(0.0)
        for k, now_s in enumerate(ticks_s):
            dev.run_until(now_s)
            pos[k] = sound.position_s(now_s)
            if k == 0:
                sound.start()
        truth = np.array([dev.dac_position_s(t) for t in ticks_s])
    heard = truth > 0  # from the first sample heard on
    heard_s = dev.first_dac_s + dev.started_block * sound.block_frames * dev.frame_s
    loop_s = ticks_s - heard_s  # the loop's clock, started as the first sample was heard
    error = np.abs(pos - truth)[heard]
    return {"device_drift_max_ms": float(error.max() * 1e3),
            "device_drift_end_ms": float(error[-1] * 1e3),
            "device_loop_clock_drift_ms": float(np.abs(loop_s - truth)[heard][-1] * 1e3),
            "device_held_ticks": int(np.sum(~heard)),
            "device_ppm": DEVICE_PPM, "monotonic": bool(np.all(np.diff(pos) >= 0))}


def _sound_to_wire(wav: Path, duration_s: float) -> dict:
    """The live loop at RATE_HZ on the wiretapped simulator, timed on `wav`'s file clock:
    each tick's sample played → the first byte of that tick's SYNC_WRITE."""
    from driver.bench._wiretap import TappedBus
    from driver.bench.loop import BAUDRATE, INST_SYNC_WRITE, _keys, _profile
    from driver.bus import RigBus
    from driver.input import open_source
    from driver.live import Layer, LiveLoop
    from driver.observers import LoopObserver
    from driver.session import input_config
    from driver.sound import SoundPlays, open_sound

    class Stamps(LoopObserver):
        """Each tick's start and time, and when the sound started (after `SoundPlays`)."""

        def __init__(self) -> None:
            self.now_s: list[float] = []
            self.t_s: list[float] = []
            self.started_s = math.nan

        def on_tick(self, tick) -> None:
            if not self.now_s:  # the file clock: now less its position is its start
                now_s = time.monotonic()
                self.started_s = now_s - sound.position_s(now_s)
            self.now_s.append(tick.now_s)
            self.t_s.append(tick.t_s)

    with tempfile.TemporaryDirectory() as tmp:
        profile = _profile(Path(tmp), 6)
        keys = _keys(profile)
    servos = {s.id: s.model for s in profile.servos}
    stamps = Stamps()
    with TappedBus("dynamixel2", servos, baudrate=BAUDRATE, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus, \
            open_sound(wav, output=False) as sound:
        source = open_source("figure8", input_config(profile), time.monotonic)
        plays = SoundPlays(sound)
        loop = LiveLoop(profile, bus, [Layer("bench", keys, "bench", source, source.kind)],
                        rate_hz=RATE_HZ, duration_s=duration_s, feedback_every=4,
                        observers=[plays, stamps], timebase=sound.position_s)
        sim.requests()
        result = loop.run()
        requests = sim.requests()
        source.close()
    started_s = stamps.started_s
    if result.ticks < 10:
        raise RuntimeError(f"the sound run stopped after {result.ticks} ticks: "
                           f"{result.event}: {result.message}")
    writes = np.array([t for inst, t, _ in requests if inst == INST_SYNC_WRITE])
    now_s, t_s = np.array(stamps.now_s), np.array(stamps.t_s)
    # The sample each tick was computed for plays at the sound's start plus its position
    # (the first tick: the start itself, its position held at 0 before it).
    played_s = np.where(np.arange(len(t_s)) == 0, now_s, t_s + started_s)
    writes = writes[writes >= now_s[0]]  # the bumpless start's write precedes the first tick
    at = np.searchsorted(writes, now_s)  # each tick's: the first SYNC_WRITE after it began
    ok = at < len(writes)
    latency_ms = (writes[at[ok]] - played_s[ok]) * 1e3
    return {"wire_latency_p50_ms": float(np.percentile(latency_ms, 50)),
            "wire_latency_p99_ms": float(np.percentile(latency_ms, 99)),
            "wire_latency_max_ms": float(latency_ms.max()), "wire_ticks": int(ok.sum()),
            "wire_rate_hz": result.timing.rate_hz}


def run(quick: bool = False) -> dict:
    from driver.sound import BLOCK_FRAMES

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        ten = folder / "ten_minutes.wav"
        write_silence(ten, LENGTH_S)
        short = folder / "short.wav"
        wire_s = 2.0 if quick else 6.0
        write_silence(short, wire_s + 1.0)
        out: dict = {"length_s": LENGTH_S, "sample_rate_hz": SAMPLE_RATE_HZ,
                     "block_frames": BLOCK_FRAMES, "rate_hz": RATE_HZ}
        out |= _file_clock_drift(ten, folder)
        out |= _device_drift(ten)
        out |= _sound_to_wire(short, wire_s)
    block_ms = BLOCK_FRAMES / SAMPLE_RATE_HZ * 1e3
    out["bound_ms"] = block_ms + 1e3 / RATE_HZ
    out["block_ms"] = block_ms
    loop_ms = out["device_loop_clock_drift_ms"]
    out["ratio"] = out["device_drift_max_ms"] / loop_ms if loop_ms else 0.0
    return out


def headline(f: dict):
    from driver.bench import Headline, at_most, detail

    drift = Headline(
        f"take time vs the sound's position over a {f['length_s'] / 60:g}-minute sound "
        "(file clock), worst", f["file_drift_max_ms"], "ms", goal=at_most(
            1.0, source="a take stays on its sound, however long"),
        details=[detail("ticks, take length", f"{f['file_ticks']}, {f['file_take_s']:.1f} s")])
    device = Headline(
        f"on a device {f['device_ppm']:g} ppm fast ({f['block_frames']}-frame blocks), worst",
        f["device_drift_max_ms"], "ms", baseline=f["device_loop_clock_drift_ms"],
        baseline_name="the loop's own clock", ratio=f["ratio"], ratio_name="of the loop's",
        goal=at_most(1.0, source="a take stays on its sound, however long"),
        details=[detail("never decreasing", "yes" if f["monotonic"] else "NO"),
                 detail("at the end", f["device_drift_end_ms"], "ms")])
    wire = Headline(
        f"sound sample → its SYNC_WRITE on the wire at {f['rate_hz']:g} Hz, worst",
        f["wire_latency_max_ms"], "ms",
        goal=at_most(f["bound_ms"], source=f"one {f['block_frames']}-frame block at "
                     f"{f['sample_rate_hz'] / 1000:g} kHz ({f['block_ms']:.1f} ms) plus one "
                     "tick"),
        details=[detail("p50 / p99", f"{f['wire_latency_p50_ms']:.2f} / "
                        f"{f['wire_latency_p99_ms']:.2f} ms"),
                 detail("ticks, loop rate", f"{f['wire_ticks']}, {f['wire_rate_hz']:.1f} Hz")])
    return [drift, device, wire]

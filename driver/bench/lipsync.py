"""The live jaw: from a sound's first sample to the SYNC_WRITE that opens the jaw, on the wire.

A sound file of tone bursts (1 kHz, -9 dB full scale, 0.1 s, one every 0.5 s, each onset
at its own place within a block) is fed in real time through the ``audio:FILE`` input,
the block path a microphone's blocks take (`driver.input.sources.audio`), to a jaw layer
of two keys (shut at x = 0, open at x = 1) on a one-servo rig at 1 Mbps, the loop at
100 Hz with the default `[lipsync]` settings. For each burst: the time its first sample
is due (the feed's start plus its sample's time) against the wire start of the first
SYNC_WRITE whose jaw goal left shut (`driver.bench._wiretap`). The baseline is the
stated bound, one block plus one tick; the goal is 25 ms. A microphone adds its own
input latency, which a file does not have.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from driver.bench import Headline, at_most, detail, fmt

if TYPE_CHECKING:
    from driver.profile import Profile

NAME = "lipsync"
TITLE = "Live jaw: a sound's first sample → the SYNC_WRITE that opens the jaw on the wire"

RATE_HZ = 100.0
SOUND_HZ = 16000
BURST_EVERY_S, BURST_S = 0.5, 0.1
GOAL_MS = 25.0
INST_SYNC_WRITE = 0x83


def _sound(path: Path, bursts: int) -> np.ndarray:
    """The bursts' onsets (samples) in a WAV written to `path`."""
    import soundfile

    from driver.lipsync import LipsyncSettings

    hop = round(LipsyncSettings().hop_s * SOUND_HZ)
    rng = np.random.default_rng(22)
    onsets = (np.round((0.3 + BURST_EVERY_S * np.arange(bursts)) * SOUND_HZ).astype(int)
              + rng.integers(0, hop, bursts))  # every phase of a block
    samples = np.zeros(int(onsets[-1] + BURST_EVERY_S * SOUND_HZ))
    n = int(BURST_S * SOUND_HZ)
    tone = np.sqrt(2) * 10 ** (-9 / 20) * np.sin(2 * np.pi * 1000 * np.arange(n) / SOUND_HZ)
    for at in onsets:
        samples[at:at + n] = tone
    soundfile.write(str(path), samples, SOUND_HZ, subtype="PCM_16")
    return onsets


def _jaw_keys(profile: Profile):
    from driver.kinematics import joint_rotation
    from spatialkey import KeyframeSet

    (joint,) = profile.joints
    keys = KeyframeSet((joint.name,))
    for name, x, deg in (("shut", 0.0, 0.0), ("open", 1.0, 30.0)):
        keys = keys.add(name, [x, 0.0, 0.0], {joint.name: joint_rotation(joint.axes, [deg])})
    return keys


def _run_once(folder: Path, bursts: int) -> dict:
    from driver.bench._wiretap import TappedBus
    from driver.bench.loop import BAUDRATE, _profile
    from driver.bus import RigBus
    from driver.input import open_source
    from driver.input.sources.audio import AudioSource
    from driver.live import Layer, LiveLoop
    from driver.observers import LoopObserver
    from driver.session import input_config

    wav = folder / "bursts.wav"
    onsets = _sound(wav, bursts)
    profile = _profile(folder, 1)
    keys = _jaw_keys(profile)
    ticks: list[tuple[float, float, int]] = []

    class Watch(LoopObserver):
        every_tick = True

        def on_tick(self, tick) -> None:
            ticks.append((tick.now_s, float(tick.cursors[0, 0]), int(tick.command_ticks[0])))

    servos = {s.id: s.model for s in profile.servos}
    with TappedBus("dynamixel2", servos, baudrate=BAUDRATE, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus:
        source = open_source(f"audio:{wav}", input_config(profile, [keys]), time.monotonic)
        assert isinstance(source, AudioSource)
        loop = LiveLoop(profile, bus, [Layer("jaw", keys, "jaw", source, f"audio:{wav}")],
                        rate_hz=RATE_HZ, feedback_every=4, observers=[Watch()])
        sim.requests()
        result = loop.run()
        requests = sim.requests()
        source.close()
    if result.event != "exit" or source.started_s is None:
        raise RuntimeError(f"the run stopped: {result.event}: {result.message}")
    writes_s = np.array([start for inst, start, _ in requests if inst == INST_SYNC_WRITE])
    now_s = np.array([t for t, _, _ in ticks])
    goals = np.array([g for _, _, g in ticks])
    shut = goals[0]
    latencies = []
    for at in onsets:
        sound_s = source.started_s + at / SOUND_HZ
        opened = np.flatnonzero((now_s >= sound_s) & (goals != shut))
        if not len(opened) or goals[opened[0] - 1] != shut:
            continue  # never opened, or still open from the burst before: no onset to time
        wire_s = writes_s[np.searchsorted(writes_s, now_s[opened[0]])]
        latencies.append((wire_s - sound_s) * 1e3)
    return {"latency_ms": latencies, "block_ms": source.block_s * 1e3,
            "rate_hz": result.timing.rate_hz}


def run(quick: bool = False) -> dict:
    bursts = 5 if quick else 20
    with tempfile.TemporaryDirectory() as tmp:
        got = _run_once(Path(tmp), bursts)
    lat = np.array(got["latency_ms"])
    if len(lat) < bursts // 2:
        raise RuntimeError(f"only {len(lat)} of {bursts} bursts opened the jaw")
    bound_ms = got["block_ms"] + 1e3 / RATE_HZ
    p50, p99 = (float(v) for v in np.percentile(lat, [50, 99]))
    return {"sound_to_wire_p50_ms": p50, "sound_to_wire_p99_ms": p99,
            "sound_to_wire_max_ms": float(lat.max()), "bursts_timed": len(lat),
            "bursts": bursts, "block_ms": got["block_ms"], "tick_ms": 1e3 / RATE_HZ,
            "bound_ms": bound_ms, "ratio": float(lat.max()) / bound_ms,
            "rate_hz": got["rate_hz"]}


def headline(figures: dict) -> Headline:
    return Headline(
        "sound → wire, the worst burst", figures["sound_to_wire_max_ms"], "ms",
        baseline=figures["bound_ms"], baseline_name="one block plus one tick",
        ratio=figures["ratio"], ratio_name="of that bound",
        goal=at_most(GOAL_MS, source="a jaw in time with its voice"),
        details=(detail("p50 / p99", f"{fmt(figures['sound_to_wire_p50_ms'], 'ms')} / "
                                     f"{fmt(figures['sound_to_wire_p99_ms'], 'ms')}"),
                 detail("bursts timed", f"{figures['bursts_timed']} of {figures['bursts']}"),
                 detail("block, tick", f"{fmt(figures['block_ms'], 'ms')}, "
                                       f"{fmt(figures['tick_ms'], 'ms')} (100 Hz)")))

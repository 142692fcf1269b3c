"""Timecode: how far the chased position is from the true timecode, at every rate.

LTC made by libltc's encoder is decoded as an audio input gives it: blocks of
`BLOCK` samples at 48 kHz, each handed over late by a random scheduling delay (up to
`JITTER_MS`, and one block in `LATE_EVERY` by `LATE_MS` more), as on a loaded machine;
MTC quarter frames arrive with the same kind of delays. The loop reads the chase at
100 Hz; the lock error is the position it reads minus the true timecode at that moment,
while locked. The lock time runs from the signal's first sample to the first locked
reading. The baseline is one frame at the rate (the most the lock may be off, and at
most 40 ms); the ratio is the worst rate's p99 error over its frame.
"""

from __future__ import annotations

import random

import numpy as np

NAME = "timecode"
TITLE = "Timecode: chased position vs the true timecode (LTC, MTC)"
SAMPLE_RATE = 48000
BLOCK = 256
JITTER_MS = 3.0
LATE_EVERY = 50
LATE_MS = 15.0
TICK_S = 0.01
START = "01:00:00:00"


def _delays(rng: random.Random):
    while True:
        late = LATE_MS if rng.randrange(LATE_EVERY) == 0 else 0.0
        yield (rng.uniform(0.0, JITTER_MS) + late) / 1000


def _errors(arrivals, origin_s: float, seconds: float, chase) -> tuple[list[float], float]:
    """Poll `chase` at 100 Hz while feeding (arrival_s, feed) in order; (|errors| ms while
    locked, the first locked reading's time in s, or inf)."""
    errors, locked_s, i = [], float("inf"), 0
    for k in range(int(seconds / TICK_S)):
        now = k * TICK_S
        while i < len(arrivals) and arrivals[i][0] <= now:
            arrivals[i][1]()
            i += 1
        reading = chase.position(now)
        if reading.state == "locked":
            locked_s = min(locked_s, now)
            errors.append(abs(reading.position_s - (origin_s + now)) * 1000)
    return errors, locked_s


def _ltc(rate, seconds: float, rng: random.Random) -> tuple[list[float], float]:
    from driver.timecode._libltc import encode, to_float
    from driver.timecode.chase import Chase
    from driver.timecode.ltc import LtcReader
    from driver.timecode.rates import parse_timecode, to_seconds

    start = parse_timecode(START)
    audio = to_float(encode(start, rate, int(seconds * rate.fps) + 2, SAMPLE_RATE))
    reader, chase, delays = LtcReader(SAMPLE_RATE), Chase(), _delays(rng)
    arrivals, last = [], 0.0
    for at in range(0, len(audio), BLOCK):
        block = audio[at:at + BLOCK]
        end_s = (at + len(block)) / SAMPLE_RATE
        # The callback runs late (and says when it ran); blocks behind a late one follow
        # at once, in order.
        handed_s = last = max(last, end_s + next(delays))

        def feed(block=block, handed_s=handed_s):
            for sample in reader.feed(block, handed_s):
                chase.feed(sample)
        arrivals.append((handed_s, feed))
    try:
        return _errors(arrivals, to_seconds(start, rate), seconds, chase)
    finally:
        reader.close()


def _mtc(rate, seconds: float, rng: random.Random) -> tuple[list[float], float]:
    from driver.timecode.chase import Chase
    from driver.timecode.mtc import MtcReader, quarter_frames
    from driver.timecode.rates import parse_timecode, to_seconds

    start = parse_timecode(START)
    reader, chase, delays = MtcReader(), Chase(), _delays(rng)
    arrivals, last = [], 0.0
    for t, message in quarter_frames(start, rate, int(seconds * rate.fps) + 2):
        at = max(last, t + next(delays))  # a port keeps the order
        last = at

        def feed(message=message, at=at):
            sample = reader.feed(message, at)
            if sample is not None:
                chase.feed(sample)
        arrivals.append((at, feed))
    return _errors(arrivals, to_seconds(start, rate), seconds, chase)


def run(quick: bool = False) -> dict:
    from driver.timecode.rates import RATES

    seconds = 3.0 if quick else 30.0
    rng = random.Random(22)
    out: dict = {"block_samples": BLOCK, "sample_rate": SAMPLE_RATE, "jitter_ms": JITTER_MS,
                 "seconds": seconds}
    for kind, chase_it in (("ltc", _ltc), ("mtc", _mtc)):
        for rate in RATES:
            errors, locked_s = chase_it(rate, seconds, rng)
            key = f"{kind}_{rate.name}"
            frame_ms = min(rate.frame_s * 1000, 40.0)
            found = bool(errors)
            out[f"{key}_p50_ms"] = float(np.percentile(errors, 50)) if found else float("inf")
            out[f"{key}_p99_ms"] = float(np.percentile(errors, 99)) if found else float("inf")
            out[f"{key}_max_ms"] = max(errors) if found else float("inf")
            out[f"{key}_lock_ms"] = locked_s * 1000
            out[f"{key}_frame_ms"] = frame_ms
    worst = max((k[:-len("_p99_ms")] for k in out if k.endswith("_p99_ms")),
                key=lambda k: out[f"{k}_p99_ms"] / out[f"{k}_frame_ms"])
    out["worst"] = worst
    out["worst_p99_ms"] = out[f"{worst}_p99_ms"]
    out["frame_ms"] = out[f"{worst}_frame_ms"]
    out["ratio"] = out["worst_p99_ms"] / out["frame_ms"]
    return out


def headline(f: dict):
    from driver.bench import Headline, at_most, detail
    from driver.timecode.rates import RATES

    details = [detail(f"{kind.upper()} {rate.name} fps: p50 / p99 / lock time",
                      f"{f[f'{k}_p50_ms']:.2f} / {f[f'{k}_p99_ms']:.2f} / "
                      f"{f[f'{k}_lock_ms']:.0f} ms")
               for kind in ("ltc", "mtc") for rate in RATES
               for k in [f"{kind}_{rate.name}"]]
    kind, _, rate_name = f["worst"].partition("_")
    return Headline(f"lock error, p99, worst rate ({kind.upper()} {rate_name} fps)",
                    f["worst_p99_ms"], "ms",
                    baseline=f["frame_ms"], baseline_name="one frame at that rate",
                    ratio=f["ratio"], ratio_name="of a frame",
                    goal=at_most(1.0, "ratio", "within one frame (at most 40 ms) once locked"),
                    details=details)

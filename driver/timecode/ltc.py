"""SMPTE LTC (linear timecode, an audio signal) → chase samples.

`LtcReader` feeds audio blocks to libltc's decoder (`driver.timecode._libltc`) and turns
each decoded frame into a `Sample`: its label's position at the time of its first
transition, heard at its last sample. A block's times come from when it ended on the
monotonic clock (a file: exactly; an input: its callback's time), and each frame's from
its sample offsets within the stream, so a frame is timed to the sample, not the block.

The rate: LTC carries only the drop-frame bit, so it is told by the frame's length in
samples (24, 25 or 30 labels a second) and that bit (29.97 drop-frame). A frame whose
label cannot exist at its rate, or that plays backwards, is counted and skipped.
"""

from __future__ import annotations

import numpy as np

from driver.timecode._libltc import Decoder, LtcFrame
from driver.timecode.chase import Sample
from driver.timecode.rates import RATES, Rate, to_frames

_NON_DROP = {r.base: r for r in RATES if not r.drop}
_DROP = next(r for r in RATES if r.drop)


def rate_of(frame: LtcFrame, sample_rate: int) -> Rate:
    """The rate a decoded frame was sent at, from its length and drop-frame bit."""
    length = max(1, frame.end_sample - frame.start_sample + 1)
    fps = sample_rate / length
    base = min(_NON_DROP, key=lambda b: abs(b - fps))
    return _DROP if frame.drop and base == 30 else _NON_DROP[base]


class LtcReader:
    """Audio blocks of one stream → `Sample`s. One producer; not thread-safe."""

    def __init__(self, sample_rate: int):
        self.sample_rate = int(sample_rate)
        self._decoder = Decoder(self.sample_rate)
        self._written = 0
        self.frames = 0  # frames decoded and used
        self.skipped = 0  # reversed, or a label its rate does not have

    def feed(self, block: np.ndarray, end_s: float) -> list[Sample]:
        """Decode `block` (mono, float -1..1 or uint8), whose last sample ended at `end_s`."""
        frames = self._decoder.write(block)
        self._written += len(block)
        if not frames:
            return []
        sr = self.sample_rate
        start_s = end_s - self._written / sr  # the stream's first sample, on this clock
        out = []
        for f in frames:
            rate = rate_of(f, sr)
            tc = f.timecode
            if f.reverse or tc.frame >= rate.base:
                self.skipped += 1
                continue
            self.frames += 1
            out.append(Sample(to_frames(tc, rate) / rate.fps, start_s + f.start_sample / sr,
                              start_s + (f.end_sample + 1) / sr, rate))
        return out

    def close(self) -> None:
        self._decoder.close()

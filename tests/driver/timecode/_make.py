"""Timecode the tests make: LTC audio with libltc's own encoder, MTC with mido; with
dropouts (silence, missing messages) and seeks (a jump to another label)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from driver.timecode._libltc import encode, to_float
from driver.timecode.rates import Rate, Timecode, from_frames, to_frames

SAMPLE_RATE = 48000


def ltc(rate: Rate, *segments, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """float32 LTC audio: each segment is (start label "HH:MM:SS:FF", frames) or
    ("silence", frames)."""
    from driver.timecode.rates import parse_timecode

    parts = []
    for start, frames in segments:
        if start == "silence":
            parts.append(np.zeros(round(frames * sample_rate / rate.fps), np.float32))
        else:
            parts.append(to_float(encode(parse_timecode(start), rate, frames, sample_rate)))
    return np.concatenate(parts)


def ltc_file(path: Path, rate: Rate, *segments) -> Path:
    import soundfile

    soundfile.write(str(path), ltc(rate, *segments), SAMPLE_RATE, subtype="PCM_16")
    return path


def label_after(start: Timecode, rate: Rate, frames: int) -> Timecode:
    return from_frames(to_frames(start, rate) + frames, rate)


def mtc_file(path: Path, events: list[tuple[float, object]]) -> Path:
    """A MIDI file of (t_s, message) events at their times (1 ms ticks, no drift)."""
    import mido

    midi = mido.MidiFile(ticks_per_beat=500)  # at 120 bpm: a tick is 1 ms
    track = mido.MidiTrack()
    midi.tracks.append(track)
    at = 0
    for t_s, message in events:
        tick = round(t_s * 1000)
        track.append(message.copy(time=tick - at))
        at = tick
    midi.save(str(path))
    return path

"""Timecode the tests make: LTC audio with libltc's own encoder, MTC with mido; with
dropouts (silence, missing messages) and seeks (a jump to another label)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from driver.timecode._libltc import encode, to_float
from driver.timecode.rates import Rate, Timecode, from_frames, to_frames
from spatialkey.performance import PerformanceWriter, RecordedLayer, file_sha256, new_header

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


ROOT = Path(__file__).resolve().parents[3]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"
SERVOS = [f"body:{i}" for i in range(1, 10)]

#: Two cues at their timecodes, 0.6 s takes, on the simulator's figure.
SHOW = """\
name = "chase"
ramp_s = 3.0

[[figure]]
profile = "figure.toml"
keys = ["keys.json"]

[[cue]]
name = "one"
takes = ["one.jsonl"]
start = "01:00:00:10"

[[cue]]
name = "two"
takes = ["two.jsonl"]
start = "01:00:02:00"
"""


def _take(path: Path, x: float) -> None:
    header = new_header(profile="dxl_figure", rate_hz=100.0, servos=SERVOS,
                        layers=[RecordedLayer("keys", "keys.json", file_sha256(KEYS),
                                              ("neck", "jaw", "l_shoulder", "l_elbow",
                                               "r_shoulder", "r_elbow"), "figure8")])
    with PerformanceWriter(path, header) as w:
        for i in range(61):  # 0.6 s, a small move along x
            w.write_tick(i * 0.01, [[x * i / 60, 0.0, 0.0]], [0], {s: 2048 for s in SERVOS})


def show_folder(tmp_path: Path, text: str = SHOW) -> Path:
    shutil.copy(FIGURE, tmp_path / "figure.toml")
    shutil.copy(KEYS, tmp_path / "keys.json")
    _take(tmp_path / "one.jsonl", 0.3)
    _take(tmp_path / "two.jsonl", -0.3)
    path = tmp_path / "show.toml"
    path.write_text(text)
    return path

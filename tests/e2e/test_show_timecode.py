"""``spatialkey show SHOW.toml --sim --timecode ...``: a show whose cues start at their
timecodes, chasing LTC from a WAV file that libltc's encoder made, and MTC from a MIDI
file mido made; the show's log says what started when, and each chase's seek re-cues."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from driver.show.run import read_log
from driver.timecode.mtc import quarter_frames
from driver.timecode.rates import RATES, parse_timecode
from spatialkey.performance import PerformanceWriter, RecordedLayer, file_sha256, new_header
from tests.cli_run import run_cli
from tests.driver.timecode._make import ltc_file, mtc_file

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"
SERVOS = [f"body:{i}" for i in range(1, 10)]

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


def show_folder(tmp_path: Path) -> Path:
    shutil.copy(FIGURE, tmp_path / "figure.toml")
    shutil.copy(KEYS, tmp_path / "keys.json")
    _take(tmp_path / "one.jsonl", 0.3)
    _take(tmp_path / "two.jsonl", -0.3)
    path = tmp_path / "show.toml"
    path.write_text(SHOW)
    return path


def _events(log: list[dict], event: str) -> list[dict]:
    return [line for line in log if line.get("event") == event]


#: The timecode each test plays, at 25 fps: 01:00:00:00 for 2.4 s (cue 1 at 0.4 s, cue 2
#: at 2.0 s), a seek back to 01:00:00:10 (into cue 1) for 0.8 s, 0.8 s of nothing (lost),
#: then the transport plays on from 01:00:01:10 (no jump) through cue 2, and the show ends.
SEGMENTS = (("01:00:00:00", 60), ("01:00:00:10", 20), ("silence", 20), ("01:00:01:10", 40))


def check_chased(log: list[dict]) -> None:
    timecode = [(t["t"], t["what"]) for t in _events(log, "timecode")]
    said = [w for _, w in timecode]
    assert said == ["at 01:00:00:10", "at 01:00:02:00", "jumped: into cue 1 'one'",
                    "lost: holding", "back: between cues", "at 01:00:02:00"], timecode
    at = dict(zip(range(6), (t for t, _ in timecode), strict=True))
    # On the show's clock, from its first tick (the file's first frame): a few ticks of
    # slack for a busy machine.
    for i, want_s in ((0, 0.4), (1, 2.0), (5, 4.6)):
        assert abs(at[i] - at[0] - (want_s - 0.4)) <= 0.1, (i, timecode)
    # a seek is believed on its second frame (LTC) or second run of quarter frames (MTC)
    assert 2.4 < at[2] - at[0] + 0.4 <= 2.4 + 4 / 25 + 0.1, timecode
    assert 3.2 + 0.4 <= at[3] <= 3.2 + 0.6  # the last frame heard, then 10 frames on
    starts = [s["what"].split(" (")[0] for s in _events(log, "start")]
    assert starts == ["cue 1 'one'", "cue 2 'two'", "cue 1 'one'", "cue 2 'two'"], starts
    assert log[-1]["stop"] == "normal" or "ended" in log[-1]["message"], log[-1]


def test_a_show_chases_ltc_from_a_file(tmp_path):
    show = show_folder(tmp_path)
    wav = ltc_file(tmp_path / "tc.wav", RATES[1], *SEGMENTS)
    record = tmp_path / "log.jsonl"
    ran = run_cli("show", str(show), "--sim", "--timecode", f"ltc:{wav}", "--record",
                  str(record), "--status", "off")
    assert ran.returncode == 0, ran.stdout + ran.stderr
    check_chased(read_log(record))


def test_a_show_chases_mtc_from_a_midi_file(tmp_path):
    show = show_folder(tmp_path)
    rate, events, at_s = RATES[1], [], 0.0
    for start, frames in SEGMENTS:
        if start != "silence":
            events += [(at_s + t, m) for t, m in quarter_frames(parse_timecode(start), rate,
                                                                  frames)]
        at_s += frames / rate.fps
    mid = mtc_file(tmp_path / "tc.mid", events)
    record = tmp_path / "log.jsonl"
    ran = run_cli("show", str(show), "--sim", "--timecode", f"mtc:{mid}", "--record",
                  str(record), "--status", "off")
    assert ran.returncode == 0, ran.stdout + ran.stderr
    check_chased(read_log(record))

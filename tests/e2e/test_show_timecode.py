"""``spatialkey show SHOW.toml --sim --timecode ...``: a show whose cues start at their
timecodes, chasing LTC from a WAV file that libltc's encoder made, and MTC from a MIDI
file mido made; the show's log says what started when, and each chase's seek re-cues."""

from __future__ import annotations

import pytest

from driver.show.run import read_log
from driver.timecode.mtc import quarter_frames
from driver.timecode.rates import RATES, parse_timecode
from tests.cli_run import run_cli
from tests.driver.timecode._make import SHOW, ltc_file, mtc_file, show_folder

pytestmark = pytest.mark.slow


def _events(log: list[dict], event: str) -> list[dict]:
    return [line for line in log if line.get("event") == event]


#: The show: tests.driver.timecode._make's, its cue 2 sooner (1.48 s) to keep the runs short.
CHASE = SHOW.replace('start = "01:00:02:00"', 'start = "01:00:01:12"')

#: The timecode each test plays, at 25 fps: 01:00:00:00 for 1.88 s (cue 1 at 0.4 s, cue 2
#: at 1.48 s), a seek back to 01:00:00:10 (into cue 1) for 0.4 s, 0.8 s of nothing (lost),
#: then the transport plays on from 01:00:01:02 (between the cues) through cue 2, and the
#: show ends.
SEGMENTS = (("01:00:00:00", 47), ("01:00:00:10", 10), ("silence", 20), ("01:00:01:02", 35))


def check_chased(log: list[dict]) -> None:
    timecode = [(t["t"], t["what"]) for t in _events(log, "timecode")]
    said = [w for _, w in timecode]
    assert said == ["at 01:00:00:10", "at 01:00:01:12", "jumped: into cue 1 'one'",
                    "lost: holding", "back: between cues", "at 01:00:01:12"], timecode
    at = dict(zip(range(6), (t for t, _ in timecode), strict=True))
    # On the show's clock, from its first tick (the file's first frame): a few ticks of
    # slack for a busy machine.
    for i, want_s in ((0, 0.4), (1, 1.48), (5, 3.48)):
        assert abs(at[i] - at[0] - (want_s - 0.4)) <= 0.1, (i, timecode)
    # a seek is believed on its second frame (LTC) or second run of quarter frames (MTC)
    assert 1.88 < at[2] - at[0] + 0.4 <= 1.88 + 4 / 25 + 0.1, timecode
    assert 2.28 + 0.4 <= at[3] <= 2.28 + 0.6  # the last frame heard, then 10 frames on
    starts = [s["what"].split(" (")[0] for s in _events(log, "start")]
    assert starts == ["cue 1 'one'", "cue 2 'two'", "cue 1 'one'", "cue 2 'two'"], starts
    assert log[-1]["stop"] == "normal" or "ended" in log[-1]["message"], log[-1]


def test_a_show_chases_ltc_from_a_file(tmp_path):
    show = show_folder(tmp_path, CHASE)
    wav = ltc_file(tmp_path / "tc.wav", RATES[1], *SEGMENTS)
    record = tmp_path / "log.jsonl"
    ran = run_cli("show", str(show), "--sim", "--timecode", f"ltc:{wav}", "--record",
                  str(record), "--status", "off")
    assert ran.returncode == 0, ran.stdout + ran.stderr
    check_chased(read_log(record))


def test_a_show_chases_mtc_from_a_midi_file(tmp_path):
    show = show_folder(tmp_path, CHASE)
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


def test_a_timecode_that_cannot_be_read_is_refused_before_anything_opens(tmp_path):
    import numpy as np
    import soundfile

    show = show_folder(tmp_path, SHOW.replace('name = "one"', 'name = "one"\nsound = "s.wav"'))
    soundfile.write(str(tmp_path / "s.wav"), np.zeros(4800, np.float32), 48000)
    record = tmp_path / "log.jsonl"
    ran = run_cli("show", str(show), "--sim", "--timecode", f"ltc:{tmp_path / 'gone.wav'}",
                  "--record", str(record), "--status", "off")
    assert ran.returncode == 1
    assert "gone.wav" in ran.stderr and "not found" in ran.stderr, ran.stderr
    # Refused first: no sound opened (nor its note), no log, no simulator.
    assert "no sound output" not in ran.stderr and "note:" not in ran.stderr, ran.stderr
    assert not record.exists() and "starting the simulator" not in ran.stdout + ran.stderr

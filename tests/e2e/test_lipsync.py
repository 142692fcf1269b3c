"""A jaw that speaks, on the simulator: `spatialkey lipsync` turns a voice made by espeak-ng
into a jaw layer's recording, `perform` plays it beside a live body layer, `play`
re-renders it through edited keys. The jaw follows the envelope (correlation of its goal
ticks with it at least 0.8), opens on the syllables, and stays shut in the pauses and in
silence."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from driver.kinematics import joint_rotation
from spatialkey import KeyframeSet
from spatialkey.performance import read_performance
from tests.cli_run import run_cli
from tests.e2e.conftest import FIGURE, ROOT
from tests.speech import silence, speech

EXAMPLES = ROOT / "spatialkey" / "examples"
BODY, JAW = EXAMPLES / "body.json", EXAMPLES / "jaw.json"
JAW_SERVO = "body:3"
SHUT_TICKS = 2048  # the jaw's zero: the closed key's 0°

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def voice(tmp_path_factory):
    """Two phrases in pauses long enough to see the jaw shut (the runs that play it are
    real time: the pauses are no longer than that)."""
    return speech(tmp_path_factory.mktemp("voice"), pause_s=0.6)


@pytest.fixture(scope="module")
def jaw_take(voice, tmp_path_factory):
    out = tmp_path_factory.mktemp("take") / "jaw.jsonl"
    ran = run_cli("lipsync", voice.path, out, "--profile", FIGURE, "--keys", JAW)
    assert ran.returncode == 0, ran.stderr
    assert f"wrote {out}: " in ran.stdout and "of layer 'jaw' (jaw)" in ran.stdout
    return out


def _envelope_at(take, t_s):
    """The lipsync recording's envelope (its cursor x) at times `t_s` since its start."""
    return np.interp(t_s, take.times_s, take.cursor_path(0)[:, 0])


def _shut_in_pauses(voice, t_s, jaw_ticks):
    for start, end in voice.silent_s:
        quiet = (t_s >= start + 0.35) & (t_s < end - 0.05)
        assert quiet.any() and np.all(jaw_ticks[quiet] == SHUT_TICKS), (start, end)


def test_lipsync_writes_a_jaw_recording_that_follows_the_voice(voice, jaw_take):
    take = read_performance(jaw_take)
    header = take.header
    assert header.profile == "dxl_figure" and header.rate_hz == 100.0
    assert header.servos == (JAW_SERVO,)
    (layer,) = header.layers
    assert (layer.name, layer.joints, layer.keys) == ("jaw", ("jaw",), str(JAW))
    said = header.extra["lipsync"]
    assert said["voice"] == str(voice.path) and said["sample_rate_hz"] == 16000.0
    assert said["settings"]["gate_db"] == -45.0 and said["settings_from"] == "the defaults"
    assert take.stop is not None and take.stop["stop"] == "exit"
    x, t = take.cursor_path(0), take.times_s
    assert np.all(x[:, 1:] == 0.0) and x[:, 0].min() >= 0.0 and x[:, 0].max() <= 1.0
    assert t[-1] == pytest.approx(voice.silent_s[-1][1], abs=0.02)
    # Its goals are the jaw keys' (closed 0°, open 30°): the envelope, in ticks.
    goals = take.goal_ticks([JAW_SERVO])[:, 0]
    assert np.corrcoef(x[:, 0], goals)[0, 1] > 0.95
    assert goals.max() > SHUT_TICKS + 0.8 * 30 * 4096 / 360
    _shut_in_pauses(voice, t, goals)


def test_a_voice_drives_the_jaw_beside_a_live_body_layer(voice, jaw_take, tmp_path):
    both = tmp_path / "both.jsonl"
    length_s = voice.silent_s[-1][1]
    ran = run_cli("perform", FIGURE, BODY, JAW, "--input", "figure8", "--input",
                  f"recording:{jaw_take}", "--sim", "--duration", f"{length_s:.2f}",
                  "--record", both, "--status", "off")
    assert ran.returncode == 0, ran.stderr
    perf = read_performance(both)
    assert [la.name for la in perf.header.layers] == ["body", "jaw"]
    t = perf.times_s
    jaw = perf.goal_ticks([JAW_SERVO])[:, 0]
    envelope = _envelope_at(read_performance(jaw_take), t)
    assert np.corrcoef(envelope, jaw)[0, 1] >= 0.8
    _shut_in_pauses(voice, t, jaw)
    for start, end in voice.spoken_s:  # open on the syllables: wide, and more than once
        said = jaw[(t >= start) & (t < end)]
        assert said.max() > SHUT_TICKS + 200
        assert np.sum((said[1:] > SHUT_TICKS + 150) & (said[:-1] <= SHUT_TICKS + 150)) >= 2
    neck_pan = perf.goal_ticks(["body:1"])[:, 0]
    assert np.ptp(neck_pan) > 100  # the body layer moved meanwhile, on its own cursor


def test_play_re_renders_the_voice_through_edited_keys(voice, jaw_take, tmp_path):
    opens_less = KeyframeSet(("jaw",))
    for name, x, deg in (("closed", 0.0, 0.0), ("open", 1.0, 20.0)):  # opens less now
        opens_less = opens_less.add(name, [x, 0.0, 0.0], {"jaw": joint_rotation("x", [deg])})
    edited = tmp_path / "jaw.json"
    opens_less.save(edited)
    out = tmp_path / "jaw.csv"
    ran = run_cli("play", FIGURE, edited, jaw_take, "--export", out)
    assert ran.returncode == 0, ran.stderr
    assert f"note: {edited} differs from the keys layer 'jaw'" in ran.stderr
    with out.open() as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["t_s"]) for r in rows])
    jaw_deg = np.array([float(r["jaw_deg"]) for r in rows])
    assert 18.0 < jaw_deg.max() <= 20.0 + 1e-6
    assert np.corrcoef(_envelope_at(read_performance(jaw_take), t), jaw_deg)[0, 1] >= 0.8
    # With its voice: the take is timed on it, as a take recorded with perform --audio.
    assert read_performance(jaw_take).header.sound.sha256 == \
        read_performance(jaw_take).header.extra["lipsync"]["voice_sha256"]
    ran = run_cli("play", FIGURE, edited, jaw_take, "--sim", "--status", "off", "--audio")
    assert ran.returncode == 0, ran.stderr
    assert "exit: ran its" in ran.stderr and "not timed on a sound" not in ran.stderr


def test_play_takes_the_jaw_take_beside_a_body_take(voice, jaw_take, tmp_path):
    body_take, out = tmp_path / "body.jsonl", tmp_path / "both.csv"
    ran = run_cli("lipsync", voice.path, body_take, "--profile", FIGURE, "--keys", BODY)
    assert ran.returncode == 0, ran.stderr  # any layer's cursor: here the body's x
    ran = run_cli("play", FIGURE, BODY, JAW, body_take, jaw_take, "--export", out)
    assert ran.returncode == 0, ran.stderr
    with out.open() as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["t_s"]) for r in rows])
    envelope = _envelope_at(read_performance(jaw_take), t)
    for servo in ("jaw", "neck_pan"):  # each layer from its own recording
        track = np.array([float(r[f"{servo}_deg"]) for r in rows])
        assert np.ptp(track) > 10 and abs(np.corrcoef(envelope, track)[0, 1]) >= 0.8, servo


def test_silence_keeps_the_jaw_shut(tmp_path):
    out = tmp_path / "quiet.jsonl"
    ran = run_cli("lipsync", silence(tmp_path, noise_db=-60.0), out, "--profile", FIGURE,
                  "--keys", JAW, "--layer", "mouth")
    assert ran.returncode == 0, ran.stderr
    take = read_performance(out)
    assert take.header.layers[0].name == "mouth"
    assert np.all(take.cursor_path(0) == 0.0) and len(take.ticks) == 200
    assert np.all(take.goal_ticks([JAW_SERVO]) == SHUT_TICKS)


def test_the_settings_file_goes_over_the_profile(voice, tmp_path):
    settings = tmp_path / "voice.toml"
    settings.write_text("[lipsync]\ngate_db = -10\nfull_db = -5\n")  # nothing this voice says
    out = tmp_path / "gated.jsonl"
    ran = run_cli("lipsync", voice.path, out, "--profile", FIGURE, "--keys", JAW,
                  "--settings", settings)
    assert ran.returncode == 0, ran.stderr
    take = read_performance(out)
    assert take.header.extra["lipsync"]["settings_from"] == str(settings)
    assert take.cursor_path(0)[:, 0].max() < 0.05


def test_lipsync_refuses_bad_input_before_writing(voice, tmp_path):
    existing = tmp_path / "take.jsonl"
    existing.write_text("keep me\n")
    bad_settings = tmp_path / "bad.toml"
    bad_settings.write_text("[lipsync]\nrelease = 0.1\n")
    common = ["--profile", FIGURE, "--keys", JAW]
    for argv, said in (
            ([voice.path, existing, *common], f"{existing} exists; write to a new file, or give "
                                              "--force to replace it"),
            ([tmp_path / "none.wav", tmp_path / "a.jsonl", *common],
             "none.wav: no such sound file"),
            ([voice.path, tmp_path / "a.jsonl", *common, "--settings", bad_settings],
             f"{bad_settings}, key 'lipsync.release': unknown key 'release'; did you mean "
             "'release_s'?"),
            ([voice.path, tmp_path / "a.json", *common], "a recording's name ends in .jsonl"),
            ([voice.path, tmp_path / "a.jsonl", *common, "--rate", "0"], "--rate 0: give 1 to"),
            ([voice.path, tmp_path / "a.jsonl", "--profile", FIGURE, "--keys", BODY,
              "--layer", "jaw"], None)):  # the body's keys as a layer work too
        ran = run_cli("lipsync", *argv)
        if said is None:
            assert ran.returncode == 0, ran.stderr
            continue
        assert ran.returncode == 1 and said in ran.stderr, (argv, ran.stderr)
        assert "Traceback" not in ran.stderr
    assert existing.read_text() == "keep me\n" and not (tmp_path / "a.json").exists()


"""The voice envelope (`driver.lipsync`): speech made by espeak-ng opens it on syllables
and lets it close in the pauses, silence keeps it shut, block by block it is the same as
a whole file at once, and its `[lipsync]` settings are checked, naming file and key."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from driver.errors import InputError, ProfileError
from driver.lipsync import (
    KEYS,
    Envelope,
    LipsyncSettings,
    envelope_of,
    file_settings,
    parse_settings,
    profile_settings,
    read_sound,
)
from driver.profile import load_profile
from tests.speech import silence, speech

ROOT = Path(__file__).resolve().parents[2]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"


@pytest.fixture(scope="module")
def voice(tmp_path_factory):
    return speech(tmp_path_factory.mktemp("voice"))


def _during(t, values, span, skip_s=0.0):
    return values[(t >= span[0] + skip_s) & (t < span[1])]


def test_the_jaw_opens_on_syllables_and_closes_in_the_pauses(voice):
    samples, rate_hz = read_sound(voice.path)
    t, values = envelope_of(samples, rate_hz, LipsyncSettings())
    assert values.min() >= 0.0 and values.max() <= 1.0
    for span in voice.spoken_s:
        said = _during(t, values, span)
        assert said.max() > 0.9, span  # wide open on the loud syllables
        # It opens on each syllable and partly closes between them: several openings.
        openings = np.sum((said[1:] > 0.5) & (said[:-1] <= 0.5))
        assert openings >= 2, (span, np.round(said, 2))
    for span in voice.silent_s:
        # Shut from 0.3 s into each pause (the release takes the first part).
        assert _during(t, values, span, skip_s=0.3).max() < 0.02, span
    assert np.all(_during(t, values, voice.silent_s[0]) == 0.0)  # nothing before the voice


def test_silence_and_quiet_noise_keep_it_shut(tmp_path):
    for path in (silence(tmp_path), silence(tmp_path, noise_db=-60.0, name="hiss.wav")):
        samples, rate_hz = read_sound(path)
        _, values = envelope_of(samples, rate_hz, LipsyncSettings())
        assert len(values) == 200 and np.all(values == 0.0), path  # the gate at -45 dB


def test_block_by_block_is_the_whole_file_at_once(voice):
    samples, rate_hz = read_sound(voice.path)
    settings = LipsyncSettings()
    _, whole = envelope_of(samples, rate_hz, settings)
    rng = np.random.default_rng(3)
    for sizes in ((160,), (1,), (37, 500, 4096)):  # a hop each, a sample each, anything
        env, out, i = Envelope(settings, rate_hz), [], 0
        while i < len(samples):
            n = int(rng.choice(sizes))
            out.append(env.feed(samples[i:i + n]))
            i += n
        got = np.concatenate(out)
        assert len(got) == len(whole) == len(samples) // 160
        assert np.max(np.abs(got - whole)) <= 1e-12, sizes


def test_attack_is_quicker_than_release_and_gamma_bends_the_curve():
    rate_hz = 16000
    tone = 0.5 * np.sin(2 * np.pi * 440 * np.arange(rate_hz) / rate_hz)  # -9 dB: wide open
    samples = np.concatenate((tone, np.zeros(rate_hz)))
    t, values = envelope_of(samples, rate_hz, LipsyncSettings(attack_s=0.01, release_s=0.1))
    opened = t[np.argmax(values > 0.9)]
    closed = t[np.argmax((t > 1.0) & (values < 0.1))]
    assert opened < 0.1 and 0.15 < closed - 1.0 < 0.5
    half = 0.5 * np.sin(2 * np.pi * 440 * np.arange(rate_hz) / rate_hz) * 10 ** (-15 / 20)
    levels = [envelope_of(half, rate_hz, LipsyncSettings(gamma=g))[1][-1] for g in (0.5, 1, 2)]
    assert levels[0] > levels[1] > levels[2]  # one level, three curves
    assert levels[0] == pytest.approx(levels[1] ** 0.5) and levels[2] == pytest.approx(
        levels[1] ** 2)


def test_every_setting_is_a_key_of_the_table():
    assert set(KEYS) == {f.name for f in fields(LipsyncSettings)} - {"source"}


def test_a_profile_lipsync_table_is_read_and_checked(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text(FIGURE.read_text() + "\n[lipsync]\ngate_db = -40\nhop_s = 0.005\n")
    load_profile(good)  # a profile `spatialkey profile` calls ok
    settings = profile_settings(good)
    assert settings.gate_db == -40.0 and settings.hop_s == 0.005 and settings.source == str(good)
    assert settings.full_db == LipsyncSettings().full_db
    for table, key, said in (("gate_dB = -40", "lipsync.gate_dB", "did you mean 'gate_db'"),
                             ("gamma = 0", "lipsync.gamma", "out of range; give 0.1 to 5"),
                             ("order = 2.5", "lipsync.order", "expected an integer"),
                             ("attack_s = 'fast'", "lipsync.attack_s", "expected a finite"),
                             ("window_s = 0.005", "lipsync.window_s", "at least hop_s"),
                             ("full_db = -50", "lipsync.full_db", "must be over gate_db"),
                             ("low_hz = 4000", "lipsync.low_hz", "high_hz must be over")):
        bad = tmp_path / "bad.toml"
        bad.write_text(FIGURE.read_text() + f"\n[lipsync]\n{table}\n")
        with pytest.raises(ProfileError, match=said) as caught:
            load_profile(bad)
        assert caught.value.path == str(bad) and caught.value.key == key, str(caught.value)
        assert f"{bad}" in str(caught.value) and key in str(caught.value)


def test_a_settings_file_goes_over_the_profile_and_is_checked(tmp_path):
    base = parse_settings({"gate_db": -40}, "rig.toml")
    path = tmp_path / "voice.toml"
    path.write_text("[lipsync]\nfull_db = -20\n")
    settings = file_settings(path, base)
    assert (settings.gate_db, settings.full_db, settings.source) == (-40.0, -20.0, str(path))
    for text, said in (("gate_db = -40\n", "unknown key 'gate_db'"),
                       ("[lip]\n", "unknown key 'lip'"),
                       ("", "no \\[lipsync\\] table"),
                       ("[lipsync]\nrelease_s = -1\n", "release_s = -1.0 is out of range"),
                       ("[lipsync\n", "not valid TOML")):
        path.write_text(text)
        with pytest.raises(ProfileError, match=said) as caught:
            file_settings(path)
        assert str(path) in str(caught.value)
    with pytest.raises(ProfileError, match="no such settings file"):
        file_settings(tmp_path / "none.toml")


def test_a_sound_too_slow_for_the_band_or_not_a_sound_is_named(tmp_path):
    slow = silence(tmp_path, rate_hz=4000, name="slow.wav")
    samples, rate_hz = read_sound(slow)
    with pytest.raises(InputError, match=r"slow.wav: its sample rate, 4000 Hz, cannot carry "
                                         r"the band up to lipsync.high_hz = 3000 Hz"):
        envelope_of(samples, rate_hz, LipsyncSettings(), what=str(slow))
    text = tmp_path / "notes.wav"
    text.write_text("not a sound")
    with pytest.raises(InputError, match=r"notes\.wav: cannot read the sound"):
        read_sound(text)
    with pytest.raises(InputError, match=r"none\.wav: no such sound file"):
        read_sound(tmp_path / "none.wav")


def test_the_page_gives_every_setting_and_its_default():
    import tomllib

    page = (ROOT / "docs" / "lipsync.md").read_text()
    table = tomllib.loads(page.split("```toml\n", 1)[1].split("```", 1)[0])["lipsync"]
    assert table == LipsyncSettings().table()

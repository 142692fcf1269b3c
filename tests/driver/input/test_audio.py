"""The ``audio`` input source: a sound file fed in real time through the block path a
microphone's blocks take gives the offline envelope, never ahead of the sound; a machine
with no sound input (this one) is a clear error; its settings are the profile's
[lipsync] table."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from driver.errors import InputError, ProfileError
from driver.input import open_source
from driver.input.kinds import kinds
from driver.lipsync import envelope_of, profile_settings, read_sound
from driver.session import input_config
from tests.e2e.conftest import figure_profile
from tests.speech import speech


def _no_input_device() -> bool:
    try:
        import sounddevice as sd

        sd.query_devices(kind="input")
    except Exception:  # no PortAudio, or no input device: either way there is none
        return True
    return False


def test_audio_is_a_live_kind_with_an_optional_device_or_file():
    kind = kinds()["audio"]
    assert kind.live and kind.arg == "optional" and kind.spec == "audio[:DEVICE|FILE]"


@pytest.mark.skipif(not _no_input_device(), reason="this machine has a sound input device")
@pytest.mark.parametrize(("spec", "said"), [
    ("audio", "audio: no sound input device here ("),
    ("audio:7", "audio:7: no sound input device named '7' here ("),
    ("audio:USB mic", "audio:USB mic: no sound input device named 'USB mic' here ("),
])
def test_no_sound_input_device_is_a_clear_error(tmp_path, spec, said):
    with pytest.raises(InputError) as caught:
        open_source(spec, input_config(figure_profile(tmp_path)))
    message = str(caught.value)
    assert message.startswith(said), message
    assert "plug in a microphone" in message and "audio:VOICE.wav" in message


def test_a_file_feeds_the_offline_envelope_in_real_time_never_ahead_of_it(tmp_path):
    voice = speech(tmp_path, phrases=("Hello there.",), pause_s=0.3)
    profile = figure_profile(tmp_path, extra="\n[lipsync]\nhop_s = 0.005\nrelease_s = 0.04\n")
    settings = profile_settings(profile.path)
    samples, rate_hz = read_sound(voice.path)
    hop_t, offline = envelope_of(samples, rate_hz, settings)
    threads = threading.active_count()
    source = open_source(f"audio:{voice.path}", input_config(profile))
    with source:
        assert source.kind == "audio" and source.block_s == pytest.approx(0.005)
        assert source.duration_s == pytest.approx(len(samples) / rate_hz)
        assert source.estop == ""  # a voice presses no button
        polled = []
        t0 = time.monotonic()
        # The file's length, then (on a busy machine, where the feed's thread lags) until
        # its last hop has come through, for up to 5 s more.
        while (now := time.monotonic()) - t0 < source.duration_s + 0.1 or (
                polled[-1][1] != offline[-1] and now - t0 < source.duration_s + 5.0):
            state = source.poll(now)
            polled.append((now - t0, float(state.cursor[0])))
            assert state.cursor[1] == state.cursor[2] == 0.0 and state.buttons == 0
            time.sleep(0.002)
    assert threading.active_count() == threads  # the feed's thread ended with the source
    t = np.array([p[0] for p in polled])
    x = np.array([p[1] for p in polled])
    # Every value polled is one the offline envelope has (the same code, block by block),
    # and never one of a hop that had not yet ended when it was polled.
    for t_s, value in polled:
        if value == 0.0:  # shut: before the voice, or in its pause
            continue
        hops = np.flatnonzero(offline == value)
        assert len(hops) and hop_t[hops[0]] <= t_s, (t_s, value)
    assert x[-1] == offline[-1]  # the whole file went through
    assert np.corrcoef(np.interp(t, hop_t, offline), x)[0, 1] >= 0.95
    assert x.max() > 0.9


def test_the_audio_input_takes_its_settings_from_lipsync_not_its_own_table(tmp_path):
    voice = speech(tmp_path, phrases=("Hi.",), pause_s=0.1)
    profile = figure_profile(tmp_path, extra="\n[input.audio]\ngate_db = -40\n")
    with pytest.raises(ProfileError, match=r"the audio input's settings are the profile's "
                                           r"\[lipsync\] table") as caught:
        open_source(f"audio:{voice.path}", input_config(profile))
    assert caught.value.key == "input.audio" and caught.value.path == str(profile.path)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(InputError, match=r"none\.wav: no such sound file"):
        open_source(f"audio:{Path(tmp_path) / 'none.wav'}", input_config(
            figure_profile(tmp_path)))

"""``--input audio`` on the simulator: the voice made by espeak-ng, fed in real time through
the live block path (``audio:FILE``), drives a jaw layer; a machine with no sound input
refuses ``audio`` before a simulator starts."""

from __future__ import annotations

import numpy as np
import pytest

from spatialkey.performance import read_performance
from tests.cli_run import run_cli
from tests.driver.input.test_audio import _no_input_device
from tests.e2e.conftest import FIGURE
from tests.e2e.test_lipsync import JAW, JAW_SERVO, _envelope_at, _shut_in_pauses, jaw_take, voice

pytestmark = pytest.mark.slow
__all__ = ["jaw_take", "voice"]  # the fixtures, shared


def test_the_live_audio_input_speaks_the_same_voice_in_real_time(voice, jaw_take, tmp_path):
    live = tmp_path / "live.jsonl"
    ran = run_cli("perform", FIGURE, JAW, "--input", f"audio:{voice.path}", "--sim",
                  "--record", live, "--status", "off")
    assert ran.returncode == 0, ran.stderr
    length_s = voice.silent_s[-1][1]
    assert f"ran its {round(length_s, 2):g} s" in ran.stderr  # ends with the file
    perf = read_performance(live)
    assert perf.header.layers[0].input == f"audio:{voice.path}"
    t = perf.times_s
    jaw = perf.goal_ticks([JAW_SERVO])[:, 0]
    offline = _envelope_at(read_performance(jaw_take), t)
    assert np.corrcoef(offline, jaw)[0, 1] >= 0.8
    # The cursor it fed is the offline envelope, a block or so late at most.
    fed = perf.cursor_path(0)[:, 0]
    assert np.corrcoef(offline, fed)[0, 1] >= 0.95
    _shut_in_pauses(voice, t, jaw)


@pytest.mark.skipif(not _no_input_device(), reason="this machine has a sound input device")
def test_no_sound_input_is_refused_before_a_simulator_starts():
    ran = run_cli("perform", FIGURE, JAW, "--input", "audio", "--sim", "--status", "plain")
    assert ran.returncode == 1
    assert ran.stderr.startswith("spatialkey perform: error: audio: no sound input device here")
    assert "loading the profile" in ran.stdout and "starting the simulator" not in ran.stdout


def test_a_recording_over_the_voice_it_hears_is_refused(voice):
    before = voice.path.read_bytes()
    ran = run_cli("perform", FIGURE, JAW, "--input", f"audio:{voice.path}", "--record",
                  voice.path, "--force", "--sim", "--status", "off")
    assert ran.returncode == 1 and "that is one of this run's inputs" in ran.stderr
    assert voice.path.read_bytes() == before

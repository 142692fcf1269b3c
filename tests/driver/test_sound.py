"""driver.sound: a sound file's info and errors, the file clock, the device clock (its
callback driven by a simulated device: no sound device here), and the header's sound."""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile

from driver.bench.sound import SimulatedDevice, device_sound
from driver.errors import InputError
from driver.sound import BLOCK_FRAMES, FileClockSound, open_sound, read_info, timed_by
from spatialkey.performance import (
    PerformanceError,
    RecordedLayer,
    RecordedSound,
    new_header,
    read_performance,
)

RATE = 48_000
ROOT = Path(__file__).resolve().parents[2]


def tone(path, seconds=1.0, rate=RATE, channels=1, fmt=None):
    """A sine whose sample k is k-dependent (so a block's frames say where they came from)."""
    t = np.arange(round(seconds * rate)) / rate
    data = 0.5 * np.sin(2 * np.pi * 440 * t)
    if channels > 1:
        data = np.stack([data] * channels, axis=1)
    soundfile.write(path, data.astype(np.float32), rate, format=fmt)
    return path


@pytest.mark.parametrize("name, fmt", [("a.wav", "WAV"), ("a.flac", "FLAC"), ("a.ogg", "OGG")])
def test_info_of_a_wav_flac_and_ogg(tmp_path, name, fmt):
    path = tone(tmp_path / name, 0.5, channels=2, fmt=fmt)
    info = read_info(path)
    assert (info.format, info.sample_rate_hz, info.channels) == (fmt, RATE, 2)
    assert info.frames == RATE // 2 and info.length_s == pytest.approx(0.5)
    assert info.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_missing_corrupt_or_empty_file_is_an_error_naming_it(tmp_path):
    with pytest.raises(InputError, match=r"nope\.wav: no such sound file; check the path"):
        read_info(tmp_path / "nope.wav")
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"RIFF\x10\x00\x00\x00WAVEjunkjunkjunk")
    with pytest.raises(InputError, match=r"bad\.wav: cannot read it as a sound .*give a WAV, "
                                         r"FLAC or OGG file"):
        open_sound(bad)
    text = tmp_path / "notes.txt"
    text.write_text("not a sound\n")
    with pytest.raises(InputError, match=r"notes\.txt: cannot read it as a sound"):
        read_info(text)
    with pytest.raises(InputError, match="not a file"):
        read_info(tmp_path)
    empty = tmp_path / "empty.wav"
    soundfile.write(empty, np.zeros(0, dtype=np.float32), RATE)
    with pytest.raises(InputError, match=r"empty\.wav: the sound has no samples"):
        read_info(empty)


def test_the_file_clock_runs_from_the_file_in_real_time(tmp_path):
    now = [100.0]
    sound = open_sound(tone(tmp_path / "a.wav"), output=False, clock=lambda: now[0])
    assert isinstance(sound, FileClockSound) and sound.silent
    assert "runs on its own clock in real time, silently" in sound.output
    assert sound.position_s(100.5) == 0.0  # not started
    sound.cue(0.25)
    assert sound.position_s(101.0) == 0.25  # held where it is cued
    sound.start()  # from the cue, now
    assert sound.position_s(100.0) == 0.25 and sound.position_s(100.5) == pytest.approx(0.75)
    assert not sound.ended(100.5) and sound.ended(100.75)
    assert sound.position_s(102.0) == pytest.approx(2.25)  # the clock runs past the end
    now[0] = 100.5
    sound.stop()
    assert sound.position_s(200.0) == pytest.approx(0.75)  # stopped: held
    sound.start(at_s=90.0, from_s=1.0)  # a past instant: where that says
    assert sound.position_s(100.0) == pytest.approx(11.0)
    with pytest.raises(ValueError, match=r"a\.wav: start from -1 s"):
        sound.start(from_s=-1)
    sound.close()


def test_no_device_here_gives_the_file_clock_and_says_why(tmp_path):
    sd = pytest.importorskip("sounddevice")
    if len(sd.query_devices()):
        pytest.skip("this machine has a sound device: the file clock is only for none")
    with open_sound(tone(tmp_path / "a.wav")) as sound:
        assert sound.silent and sound.block_frames is None
        assert sound.output.startswith("no sound output (PortAudio finds no output device)")


def test_a_device_asked_for_that_is_not_there_is_an_error(tmp_path):
    sd = pytest.importorskip("sounddevice")
    if any(d["max_output_channels"] for d in sd.query_devices()):
        pytest.skip("this machine has an output device")
    with pytest.raises(InputError, match=r"sound device 'USB Audio': not an output device "
                                         r"here \(.*\); PortAudio finds none"):
        open_sound(tone(tmp_path / "a.wav"), device="USB Audio")


def test_no_portaudio_library_gives_the_file_clock_and_says_so(tmp_path):
    # sounddevice raises OSError at import when it finds no PortAudio library: a module of
    # that name that does just that, first on the path of a child interpreter.
    (tmp_path / "sounddevice.py").write_text('raise OSError("PortAudio library not found")\n')
    wav = tone(tmp_path / "a.wav")
    code = ("import sys; from driver.sound import open_sound; s = open_sound(sys.argv[1]); "
            "print(s.silent); print(s.output)")
    out = subprocess.run([sys.executable, "-c", code, str(wav)], capture_output=True,
                         text=True, timeout=60, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}"})
    assert out.returncode == 0, out.stderr
    silent, said = out.stdout.splitlines()
    assert silent == "True"
    assert said == (f"no sound output (no PortAudio library: PortAudio library not found; "
                    f"install Debian's libportaudio2): {wav} runs on its own clock in real "
                    "time, silently")


def test_a_real_device_plays_on_its_own_clock(tmp_path):
    # PortAudio (libportaudio2) is installed but this machine and CI have no sound device:
    # query_devices() is an empty list, so this runs only where there is one.
    sd = pytest.importorskip("sounddevice")
    try:
        sd.query_devices(kind="output")
    except sd.PortAudioError:
        pytest.skip(f"PortAudio finds no output device ({len(sd.query_devices())} devices): "
                    "the device path is covered by the simulated device's tests")
    import time

    with open_sound(tone(tmp_path / "a.wav", 0.5)) as sound:
        assert not sound.silent and sound.block_frames == BLOCK_FRAMES
        sound.start()
        time.sleep(0.3)
        assert 0.1 < sound.position_s(time.monotonic()) < 0.5


def test_the_device_clock_is_the_dac_s_frame_on_a_fast_device(tmp_path):
    # A device 2 % fast: the sound's clock is its frames, not the host's seconds.
    path = tone(tmp_path / "a.wav", 2.0)
    sound, dev = device_sound(path, 50.0, ppm=20_000, late_s=0.002, seed=1)
    assert isinstance(dev, SimulatedDevice) and not sound.silent
    ticks = 50.003 + np.arange(0.0, 1.5, 0.01)
    got = []
    sound.cue(0.0)
    for k, now_s in enumerate(ticks):
        dev.run_until(now_s)
        got.append(sound.position_s(now_s))
        if k == 0:
            sound.start()
    got = np.array(got)
    truth = np.array([dev.dac_position_s(t) for t in ticks])
    heard = truth > 0
    assert np.all(np.diff(got) >= 0)
    assert np.abs(got - truth)[heard].max() < 1e-3  # within a block's 2 % (0.2 ms) and more
    # Before its first sample is heard the position holds at the start (0).
    assert np.all(got[~heard] == 0.0) and 1 <= np.sum(~heard) <= 4
    # The host's clock from the first sample heard is 2 % slow against it.
    heard_s = dev.first_dac_s + dev.started_block * BLOCK_FRAMES * dev.frame_s
    assert truth[-1] - (ticks[-1] - heard_s) == pytest.approx(0.02 * truth[-1], rel=0.05)
    sound.close()


def test_the_device_plays_the_file_s_frames_from_where_start_says(tmp_path):
    path = tone(tmp_path / "a.wav", 0.5)
    frames = soundfile.read(path, dtype="float32", always_2d=True)[0][:, 0]
    sound, dev = device_sound(path, 10.0, latency_s=0.0)
    block_s = BLOCK_FRAMES * dev.frame_s
    blocks = []

    def run(until_s):
        while dev.first_dac_s + dev.blocks * block_s <= until_s:
            dev.run_until(dev.first_dac_s + dev.blocks * block_s)
            blocks.append(dev.out[:, 0].copy())

    run(10.0 + 2 * block_s)  # silence before a start
    assert all(not b.any() for b in blocks)
    # Scheduled 100 frames into block 5, from 0.1 s into the sound.
    at_s = 10.0 + 5 * block_s + 100 * dev.frame_s
    sound.start(at_s=at_s, from_s=0.1)
    run(10.0 + 8 * block_s)
    out = np.concatenate(blocks[3:])  # blocks 3.. : 3 and 4 silent, then 5 from frame 100
    lead = 2 * BLOCK_FRAMES + 100
    assert not out[:lead].any()
    np.testing.assert_array_equal(out[lead:lead + 1000], frames[4800:5800])
    assert sound.position_s(at_s + 0.05) == pytest.approx(0.15, abs=1e-6)
    sound.stop()
    run(10.0 + 10 * block_s)
    assert not blocks[-1].any()
    sound.close()


def test_a_past_start_skips_ahead_and_the_end_is_silence(tmp_path):
    path = tone(tmp_path / "a.wav", 0.05)  # 2400 frames: under five blocks
    frames = soundfile.read(path, dtype="float32", always_2d=True)[0][:, 0]
    sound, dev = device_sound(path, 0.0, channels=2, latency_s=0.0)  # mono on stereo
    sound.start(at_s=-0.01, from_s=0.0)  # 480 frames ago
    dev.run_until(0.0)
    for channel in (0, 1):
        np.testing.assert_array_equal(dev.out[:, channel], frames[480:480 + BLOCK_FRAMES])
    dev.run_until(1.0)  # long past the end: silence, and the clock still runs
    assert not dev.out.any() and sound.ended(1.0)
    assert sound.position_s(1.0) == pytest.approx(1.01, abs=1e-4)
    sound.close()


def test_a_source_timed_by_a_sound_follows_its_clock(tmp_path):
    class Path:
        def __init__(self):
            self.polled = []
            self.kind = "recording"

        def poll(self, now_s):
            self.polled.append(now_s)
            return now_s

    sound = open_sound(tone(tmp_path / "a.wav"), output=False, clock=lambda: 10.0)
    inner = Path()
    timed = timed_by(inner, sound, from_s=0.5)
    assert timed.kind == "recording"
    sound.cue(0.5)
    timed.poll(9.0)  # the first poll, before the start: time 0
    sound.start(at_s=10.0)
    timed.poll(10.25)
    assert inner.polled == [0.0, 0.25]


def _header(sound=None):
    return new_header(profile="p", rate_hz=100.0, servos=["b:1"],
                      layers=[RecordedLayer("k", "k.json", "0" * 64, ("j",), "figure8")],
                      sound=sound)


def test_the_header_keeps_the_sound_and_checks_it(tmp_path):
    sound = RecordedSound("song.wav", "ab" * 32, 12.5, 44_100, 2)
    path = tmp_path / "take.jsonl"
    tick = {"t": 0.0, "cursor": [0, 0, 0], "buttons": 0, "goals": {"b:1": 1}}
    path.write_text(json.dumps(_header(sound).to_json()) + "\n" + json.dumps(tick) + "\n")
    assert read_performance(path).header.sound == sound
    # A recording without one has none; its other keys are kept as they were.
    path.write_text(json.dumps(_header().to_json()) + "\n")
    assert read_performance(path).header.sound is None
    for bad, said in ((dict(sound.to_json(), sha256="xyz"), "'sha256' must be 64 lowercase hex"),
                      (dict(sound.to_json(), length_s=-1), "'length_s' must be positive"),
                      (dict(sound.to_json(), sample_rate_hz=44.1), "'sample_rate_hz' must be an "
                                                                   "integer"),
                      ({"file": "x.wav"}, "the header's 'sound' has no 'sha256'"),
                      ("song.wav", "the header's 'sound' must be an object")):
        head = _header().to_json() | {"sound": bad}
        path.write_text(json.dumps(head) + "\n")
        with pytest.raises(PerformanceError, match=f"take.jsonl, line 1: .*{said}"):
            read_performance(path)

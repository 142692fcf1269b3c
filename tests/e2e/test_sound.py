"""A take timed on a sound (``perform --audio``) and played with it (``play --audio``), on
the simulator. No sound device here: the sound runs on its file clock, and the device
clock's loop run uses a simulated device driving the real callback."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import soundfile

from driver.bench.sound import device_sound
from driver.input import open_source
from driver.live import Layer, LiveLoop
from driver.observers import LoopObserver
from driver.recorders import Recorder
from driver.session import input_config, recording_header
from driver.sound import SoundPlays
from spatialkey.performance import PerformanceWriter, read_performance
from tests.cli_run import run_cli
from tests.e2e.conftest import ROOT, SimClock, figure_profile, keyset, rig_bus, start_sim
from tests.e2e.test_record_play import fake_time

PROFILE = ROOT / "hw_profiles" / "dxl_figure.toml"
KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"
NO_DEVICE = "no sound output"


def tone(path, seconds, freq=440.0, rate=48_000):
    t = np.arange(round(seconds * rate)) / rate
    soundfile.write(path, (0.3 * np.sin(2 * np.pi * freq * t)).astype(np.float32), rate)
    return path


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A take of 0.6 s of sound, recorded with --audio and no --duration: (run, take, wav)."""
    folder = tmp_path_factory.mktemp("sound")
    wav = tone(folder / "song.wav", 0.6)
    out = folder / "take.jsonl"
    ran = run_cli("perform", PROFILE, KEYS, "--sim", "--input", "figure8", "--audio", wav,
                  "--record", out, "--status", "off")
    return ran, read_performance(out), wav


def test_a_take_on_a_sound_names_it_and_runs_on_its_clock(take):
    ran, perf, wav = take
    assert ran.returncode == 0, ran.stderr
    sound = perf.header.sound
    assert sound is not None and sound.file == str(wav)
    assert sound.sha256 == hashlib.sha256(wav.read_bytes()).hexdigest()
    assert (sound.length_s, sound.sample_rate_hz, sound.channels) == (0.6, 48_000, 1)
    # t = 0 at the sound's first sample (the first tick), and the run ends with the sound.
    t = perf.times_s
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    assert 0.6 - 0.05 < t[-1] <= 0.6 + 0.02
    assert perf.stop["stop"] == "exit" and perf.stop["t"] == t[-1]  # on the sound's clock
    # No device: one line says the sound runs silently on its own clock.
    said = ran.stdout + ran.stderr
    assert said.count(NO_DEVICE) == 1, said
    assert f"{wav} runs on its own clock in real time, silently" in said


def test_a_take_follows_the_sound_s_clock_not_the_loop_s(tmp_path):
    # On a device whose sample clock runs 2 % fast, the take's t is the sound's position
    # (the DAC's frames), 2 % ahead of the loop's own seconds by the end.
    profile = fake_time(figure_profile(tmp_path))
    kset = keyset(profile)
    kset.save(tmp_path / "keys.json")
    clock = SimClock(100.0)
    sound, dev = device_sound(tone(tmp_path / "a.wav", 2.0), clock(), ppm=20_000)

    def sleep(dt_s):
        clock.sleep(dt_s)
        dev.run_until(clock())

    class Instants(LoopObserver):
        def __init__(self):
            self.now_s = []

        def on_tick(self, tick):
            self.now_s.append(tick.now_s)

    record, instants = tmp_path / "take.jsonl", Instants()
    with start_sim(profile) as sim, rig_bus(profile, sim) as bus, sound:
        source = open_source("figure8", input_config(profile), clock)
        layers = [Layer("keys", kset, str(tmp_path / "keys.json"), source, "figure8")]
        writer = PerformanceWriter(record, recording_header(profile, layers, 100.0, sound))
        loop = LiveLoop(profile, bus, layers, rate_hz=100.0, duration_s=1.5, feedback_every=5,
                        clock=clock, sleep=sleep, timebase=sound.position_s,
                        observers=[SoundPlays(sound), Recorder(writer), instants])
        result = loop.run()
        source.close()
    assert result.event == "exit", result.message
    t, now_s = read_performance(record).times_s, np.array(instants.now_s)
    assert len(t) == len(now_s) > 100 and t[0] == 0.0 and np.all(np.diff(t) >= 0)
    truth = np.array([dev.dac_position_s(n) for n in now_s])  # the DAC's position then
    assert np.abs(t - truth).max() < 1e-3
    heard_s = dev.first_dac_s + dev.started_block * sound.block_frames * dev.frame_s
    # Held at 0 until the first sample is heard (the device's latency), then 2 % fast
    # against the loop's own seconds.
    assert np.all(t[now_s < heard_s] == 0.0) and np.sum(now_s < heard_s) >= 2
    assert t[-1] / (now_s[-1] - heard_s) == pytest.approx(1.02, abs=0.002)


def test_play_with_the_take_s_sound_and_a_changed_one(take, tmp_path):
    _, perf, wav = take
    ran = run_cli("play", PROFILE, KEYS, perf.path, "--sim", "--status", "off", "--audio")
    assert ran.returncode == 0, ran.stderr
    assert (ran.stdout + ran.stderr).count(NO_DEVICE) == 1
    assert "exit: ran its" in ran.stdout + ran.stderr
    changed = tone(tmp_path / "other.wav", 0.6, freq=660.0)
    ran = run_cli("play", PROFILE, KEYS, perf.path, "--sim", "--status", "off",
                  f"--audio={changed}")
    assert ran.returncode == 1
    assert (f"{changed} differs from the sound {perf.path} was timed on ({wav}): SHA-256 "
            in ran.stderr and "give the same file, or --force" in ran.stderr), ran.stderr
    assert "ran its" not in ran.stdout + ran.stderr  # refused before anything moved
    ran = run_cli("play", PROFILE, KEYS, perf.path, "--sim", "--status", "off",
                  f"--audio={changed}", "--force")
    assert ran.returncode == 0, ran.stderr
    assert "playing it anyway (--force)" in ran.stderr and "exit: ran its" in ran.stdout + \
        ran.stderr


def test_play_audio_names_a_missing_sound_or_a_take_without_one(take, tmp_path):
    _, perf, wav = take
    moved = tmp_path / "take.jsonl"  # its sound is neither where it was nor beside it
    head = perf.header.to_json()
    head["sound"]["file"] = str(tmp_path / "gone" / "song.wav")
    lines = Path(perf.path).read_text().splitlines()
    moved.write_text("\n".join([json.dumps(head), *lines[1:]]) + "\n")
    ran = run_cli("play", PROFILE, KEYS, moved, "--sim", "--status", "off", "--audio")
    assert ran.returncode == 1
    assert f"{moved}: the sound it was timed on, {tmp_path / 'gone' / 'song.wav'}, is not " \
           "there" in ran.stderr
    # Beside the recording, it is found.
    (tmp_path / "song.wav").write_bytes(wav.read_bytes())
    ran = run_cli("play", PROFILE, KEYS, moved, "--sim", "--status", "off", "--audio")
    assert ran.returncode == 0, ran.stderr
    assert f"{tmp_path / 'song.wav'} runs on its own clock" in ran.stderr
    plain = tmp_path / "plain.jsonl"
    del head["sound"]
    plain.write_text("\n".join([json.dumps(head), *lines[1:]]) + "\n")
    ran = run_cli("play", PROFILE, KEYS, plain, "--sim", "--status", "off", "--audio")
    assert ran.returncode == 1
    assert f"{plain}: the recording was not timed on a sound" in ran.stderr
    # --audio's FILE is optional: before the take, it takes the take as its sound.
    ran = run_cli("play", PROFILE, KEYS, "--audio", moved, "--sim", "--status", "off")
    assert ran.returncode == 1
    assert f"--audio {moved}: that is a take or keys file, not a sound; give --audio after " \
           "the files" in ran.stderr


@pytest.mark.parametrize("make, said", [
    (lambda p: p / "nope.wav", "nope.wav: no such sound file; check the path"),
    (lambda p: (p / "bad.wav").write_bytes(b"RIFF....WAVEjunk") and p / "bad.wav",
     "bad.wav: cannot read it as a sound"),
])
def test_perform_refuses_a_missing_or_corrupt_sound_before_anything_starts(tmp_path, make,
                                                                            said):
    path = make(tmp_path)
    ran = run_cli("perform", PROFILE, KEYS, "--sim", "--input", "figure8", "--audio", path,
                  "--record", tmp_path / "t.jsonl", "--status", "off")
    assert ran.returncode == 1
    assert f"spatialkey perform: error: {tmp_path}/{said}" in ran.stderr, ran.stderr
    assert "connecting" not in ran.stdout + ran.stderr


def test_takes_on_a_sound_keep_its_position_and_play_from_there(tmp_path):
    # The script presses record (button 3) at 0.3 s and again at 0.6 s: the take's times
    # are the sound's position (from about 0.3 s), not its own from 0.
    wav = tone(tmp_path / "song.wav", 0.9)
    script = tmp_path / "presses.csv"
    script.write_text("t,x,y,z,buttons\n0,0,0,0,0\n0.3,0.2,0,0,4\n0.45,0.4,0,0,0\n"
                      "0.6,0.6,0,0,4\n0.75,0.6,0,0,0\n0.9,0.6,0,0,0\n")
    ran = run_cli("perform", PROFILE, KEYS, "--sim", "--input", f"script:{script}", "--audio",
                  wav, "--takes", tmp_path / "take", "--status", "off")
    assert ran.returncode == 0, ran.stderr
    first = read_performance(tmp_path / "take-1.jsonl")
    assert first.header.sound is not None and first.header.sound.file == str(wav)
    assert 0.28 < first.times_s[0] < 0.5 and first.stop["stop"] == "take"
    assert first.times_s[0] < first.stop["t"] < 0.8
    ran = run_cli("play", PROFILE, KEYS, first.path, "--sim", "--status", "off", "--audio")
    assert ran.returncode == 0, ran.stderr


def test_an_audio_device_without_a_sound_is_refused(tmp_path):
    ran = run_cli("perform", PROFILE, KEYS, "--sim", "--input", "figure8", "--audio-device",
                  "2", "--status", "off")
    assert ran.returncode == 1
    assert "--audio-device 2: is for --audio; give the sound too" in ran.stderr


def test_play_audio_reads_and_hashes_its_sound_once(take, monkeypatch):
    """The check against the take's header reads the sound; the player is handed that read,
    not the path to read (and hash) again."""
    import driver.sound

    _, perf, wav = take
    hashed = []
    real = driver.sound.file_sha256
    monkeypatch.setattr(driver.sound, "file_sha256", lambda p: hashed.append(p) or real(p))
    ran = run_cli("play", PROFILE, KEYS, perf.path, "--sim", "--status", "off", "--audio")
    assert ran.returncode == 0, ran.stderr
    assert hashed == [str(wav)]

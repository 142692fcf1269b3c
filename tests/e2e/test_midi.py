"""A MIDI file drives a jaw layer of `spatialkey perform` on the simulator, beside a body
layer on the figure-eight; the take is recorded and played back through edited keys."""

import mido
import numpy as np

from driver.cli import main
from spatialkey.performance import read_performance
from tests.e2e.conftest import figure_profile, keyset

MIDI_TABLE = """
[input.midi]
x = "cc:1:7"
"note:10:36" = "set_key"
"note:10:37" = "estop"
"""
TICKS_PER_BEAT = 480
RAMP_S, HOLD_S = 1.0, 0.4


def jaw_file(path, tempo_us=500_000) -> None:
    """CC 7 from 0 up to 127 over RAMP_S, held HOLD_S (note 36 on channel 10 pressed over
    the hold), back to 0 over RAMP_S, with a tempo map: the ramp down at double tempo
    written in as many ticks as the ramp up at the first tempo."""
    midi = mido.MidiFile(ticks_per_beat=TICKS_PER_BEAT)
    track = mido.MidiTrack()
    midi.tracks.append(track)
    track.append(mido.MetaMessage("set_tempo", tempo=tempo_us))
    beat_s = tempo_us / 1e6
    steps = 32
    step_ticks = round(RAMP_S / beat_s * TICKS_PER_BEAT / steps)
    for i in range(steps + 1):
        track.append(mido.Message("control_change", channel=0, control=7,
                                  value=round(127 * i / steps), time=0 if i == 0 else step_ticks))
    hold_ticks = round(HOLD_S / beat_s * TICKS_PER_BEAT / 4)
    track.append(mido.Message("note_on", channel=9, note=36, velocity=100, time=hold_ticks))
    track.append(mido.Message("sysex", data=[0x7E, 0x7F, 0x09, 0x01], time=hold_ticks))
    track.append(mido.Message("note_off", channel=9, note=36, time=hold_ticks))
    track.append(mido.MetaMessage("set_tempo", tempo=tempo_us // 2, time=hold_ticks))
    for i in range(1, steps + 1):  # double tempo: twice the ticks for the same seconds
        track.append(mido.Message("control_change", channel=0, control=7,
                                  value=round(127 * (steps - i) / steps), time=2 * step_ticks))
    midi.save(path)


def jaw_keys(profile, open_deg=30.0):
    return keyset(profile, ["jaw"], {"closed": ([0.0, 0.0, 0.0], {"jaw": 0.0}),
                                     "open": ([1.0, 0.0, 0.0], {"jaw": open_deg})})


def test_a_midi_file_drives_a_jaw_layer_end_to_end(tmp_path, capsys):
    profile = figure_profile(tmp_path, extra=MIDI_TABLE)
    body = keyset(profile, [j.name for j in profile.joints if j.name != "jaw"])
    body.save(tmp_path / "body.json")
    jaw_keys(profile).save(tmp_path / "jaw.json")
    jaw_file(tmp_path / "jaw.mid")
    record = tmp_path / "take.jsonl"
    total_s = 2 * RAMP_S + HOLD_S
    code = main(["perform", str(profile.path), str(tmp_path / "body.json"),
                 str(tmp_path / "jaw.json"), "--sim", "--input", "figure8",
                 "--input", f"midi-file:{tmp_path / 'jaw.mid'}", "--box", "keys",
                 "--duration", f"{total_s + 0.3}", "--record", str(record), "--status", "off"])
    err = capsys.readouterr().err
    assert code == 0, err
    perf = read_performance(record)
    assert [la.input for la in perf.header.layers] == ["figure8", f"midi-file:{tmp_path / 'jaw.mid'}"]
    t = perf.times_s
    jaw = profile.servo("jaw")
    goals = np.array([jaw.ticks_to_angle(tk.goals[f"body:{jaw.id}"]) for tk in perf.ticks])
    cursor = perf.cursor_path(1)[:, 0]
    # The CC ramp, as the file's tempo map times it: up, held, down at double tempo.
    expected = np.interp(t, [0, RAMP_S, RAMP_S + HOLD_S, total_s], [0, 1, 1, 0])
    inside = (t > 0.15) & (t < total_s - 0.15)  # off the ends, where the slew catches up
    assert np.abs(cursor - expected)[inside].max() < 0.12
    assert np.abs(goals - 30.0 * expected)[inside].max() < 5.0
    assert goals[t > total_s + 0.1].max() < 1.0 and goals.max() > 29.0
    assert jaw.min_deg - 1e-9 <= goals.min() and goals.max() <= jaw.max_deg + 1e-9
    # The body layer moved too, on the figure-eight, while the jaw followed its fader.
    neck = profile.servo("neck_pan")
    pan = np.array([tk.goals[f"body:{neck.id}"] for tk in perf.ticks])
    assert pan.max() - pan.min() > 50
    # The pad's note is the jaw layer's button 1, held over the hold.
    held = np.array([tk.buttons[1] & 1 for tk in perf.ticks])
    assert held[(t > RAMP_S + 0.15) & (t < RAMP_S + HOLD_S * 0.5)].all()
    assert not held[t < RAMP_S - 0.05].any() and not held[t > total_s - 0.3].any()

    # Played back through edited keys (the jaw opens to 20°), the take re-renders.
    jaw_keys(profile, open_deg=20.0).save(tmp_path / "jaw.json")
    tracks = tmp_path / "tracks.csv"
    code = main(["play", str(profile.path), str(tmp_path / "body.json"),
                 str(tmp_path / "jaw.json"), str(record), "--export", str(tracks)])
    assert code == 0, capsys.readouterr().err
    rows = np.genfromtxt(tracks, delimiter=",", names=True)
    assert 19.0 < rows["jaw_deg"].max() < 20.5
    assert np.abs(rows["jaw_deg"] - 20.0 * np.interp(rows["t_s"], t, expected))[
        (rows["t_s"] > 0.15) & (rows["t_s"] < total_s - 0.15)].max() < 4.0


def test_teach_captures_a_key_from_a_midi_pad(tmp_path):
    """A pad (note 36 on channel 10, bound to set_key) captures the pose at the cursor a
    fader (CC 7) put there, as `teach --input osc` does from an OSC pad."""
    from spatialkey import KeyframeSet
    from tests.cli_run import Scripted

    profile = figure_profile(tmp_path, extra=MIDI_TABLE)
    midi = mido.MidiFile(ticks_per_beat=TICKS_PER_BEAT)  # 120 bpm: a beat is 0.5 s
    track = mido.MidiTrack()
    midi.tracks.append(track)
    track.append(mido.Message("control_change", channel=0, control=7, value=96, time=0))
    # The fader rests a second and a half (the cursor is there in a tenth), then the pad.
    track.append(mido.Message("note_on", channel=9, note=36, velocity=100,
                              time=3 * TICKS_PER_BEAT))
    track.append(mido.Message("note_off", channel=9, note=36, time=TICKS_PER_BEAT // 4))
    midi.save(tmp_path / "pad.mid")
    keys = tmp_path / "taught.json"
    with Scripted("teach", profile.path, keys, "--sim", "--joints", "neck,jaw",
                  "--input", f"midi-file:{tmp_path / 'pad.mid'}") as run:
        captured = run.until("captured").splitlines()[-1]
        run.send("q")
        code = run.finish()
    assert code == 0, run.seen
    x = -1.0 + 2.0 * 96 / 127  # CC 7's 96 of 0..127 across the box's x
    assert captured == f"captured key1 at ({x:+.3f}, +0.000, +0.000)", run.seen
    taught = KeyframeSet.load(keys)
    assert len(taught.keys) == 1
    np.testing.assert_allclose(taught.keys[0].cursor, [x, 0.0, 0.0], atol=1e-6)

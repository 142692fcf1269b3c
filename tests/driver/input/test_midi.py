"""The MIDI sources: the [input.midi] table, the byte framing, the mapping to the cursor,
the MIDI file source, and a fuzz of malformed byte streams. No MIDI hardware: bytes and
mido's messages and files directly (the live port is in `test_midi_live.py`)."""

import random

import mido
import numpy as np
import pytest

from driver.errors import InputError, ProfileError
from driver.input import open_source
from driver.input.config import parse_input_config
from driver.input.sources._midi import MidiSource, parse_control, parse_midi_table

BOX = ((-1.0, -2.0, 0.0), (1.0, 2.0, 10.0))


def source(table, box=BOX, speed=1000.0):
    """A MidiSource fed by hand: `feed(bytes)` queues, each poll takes the queue."""
    config = parse_input_config({"midi": {"speed_box_per_s": speed, **table}}, "rig.toml")
    queue: list[bytes] = []

    def take(now_s):
        out = list(queue)
        queue.clear()
        return out

    src = MidiSource(config.with_box(box), parse_midi_table(config.tables["midi"], "rig.toml"),
                     lambda: 0.0, take, "midi", "test")
    return src, queue.append


def cc(ch, n, v):
    return bytes([0xB0 | (ch - 1), n, v])


def test_controls_are_written_kind_channel_number():
    assert parse_control("cc:1:7").text == "cc:1:7"
    assert parse_control("cc14:16:31").number == 31
    assert parse_control("pitch:2").channel == 1
    for bad, words in (("cc:0:7", "channels are 1 to 16"), ("cc:1:128", "0 to 127"),
                       ("cc14:1:32", "LSB is N \\+ 32"), ("fader:1", "no MIDI control"),
                       ("note:1", "no MIDI control")):
        with pytest.raises(ValueError, match=words):
            parse_control(bad)


@pytest.mark.parametrize(("table", "key", "words"), [
    ({"x": "note:1:60"}, "input.midi.x", "a note is a button"),
    ({"x": "cc:1:7", "cc:1:7": "estop"}, "input.midi.x", "both an axis and a button"),
    ({"note:10:36": "set_key"}, "input.midi", "binds buttons but no e-stop"),
    ({"note:10:36": "estopp"}, "input.midi.note:10:36", "did you mean 'estop'"),
    ({"pitch:1": "estop"}, "input.midi.pitch:1", "a button is a note"),
    ({"prot": "x"}, "input.midi.prot", "did you mean 'port'"),
    ({"speed_box_per_s": 0}, "input.midi.speed_box_per_s", "above 0"),
])
def test_a_bad_midi_table_names_the_file_and_key(table, key, words):
    with pytest.raises(ProfileError, match=words) as info:
        parse_midi_table(table, "rig.toml")
    assert f"'{key}'" in str(info.value) and "rig.toml" in str(info.value)


def test_the_input_table_keeps_the_midi_table_for_its_source():
    config = parse_input_config({"mode": "rate", "midi": {"x": "cc:1:7"}}, "rig.toml")
    assert config.tables["midi"] == {"x": "cc:1:7"}
    with pytest.raises(ProfileError, match=r"input\.midj"):
        parse_input_config({"midj": {}}, "rig.toml")


def test_a_cc_spans_the_box_and_a_quiet_control_leaves_the_cursor_where_it_is():
    src, feed = source({"x": "cc:1:7", "y": "cc14:1:1", "z": "pitch:3"})
    assert src.poll(0.0).cursor.tolist() == [0.0, 0.0, 5.0]  # home until heard
    feed(cc(1, 7, 127) + cc(1, 1, 0x7F) + cc(1, 33, 0x7F) + bytes([0xE2, 0x00, 0x00]))
    assert src.poll(0.01).cursor.tolist() == [1.0, 2.0, 0.0]
    feed(cc(1, 7, 0) + cc(1, 1, 64) + bytes([0xE2, 0x7F, 0x7F]))  # MSB alone: LSB cleared
    np.testing.assert_allclose(src.poll(0.02).cursor, [-1.0, -2 + 4 * 8192 / 16383, 10.0])
    for t in (0.5, 5.0, 60.0):  # silence holds the place
        np.testing.assert_allclose(src.poll(t).cursor, [-1.0, -2 + 4 * 8192 / 16383, 10.0])


def test_a_jump_is_slewed_at_the_tables_speed():
    src, feed = source({"x": "cc:1:7"}, speed=2.0)  # 2 box widths (4 units) per second
    src.poll(0.0)
    feed(cc(1, 7, 127))
    xs = [src.poll(t / 100).cursor[0] for t in range(1, 40)]
    assert np.all(np.diff([0.0, *xs]) <= 0.04 + 1e-12)
    assert xs[-1] == 1.0


def test_notes_and_ccs_fire_actions_a_tap_included_and_chords_claim_their_press():
    src, feed = source({"note:10:36": "set_key", "cc:1:64": "record",
                        "note:10:36+note:10:37": "estop"})
    src.poll(0.0)
    feed(bytes([0x99, 36, 100, 0x89, 36, 0]))  # on and off inside one poll
    assert src.poll(0.01).actions == ("set_key",)
    feed(cc(1, 64, 127))
    state = src.poll(0.02)
    assert state.actions == ("record",) and state.buttons
    feed(cc(1, 64, 10) + bytes([0x99, 36, 100, 0x99, 37, 90]))  # running status, a chord
    assert src.poll(0.03).actions == ("estop",)
    feed(bytes([0x99, 37, 0, 36, 0]))  # velocity 0 is note-off
    assert src.poll(0.04).buttons == 0
    assert src.estop == "note:10:36+note:10:37 together"


def test_what_is_not_used_is_counted_and_the_first_of_each_kind_reported_once():
    src, feed = source({"x": "cc:1:7"})
    src.poll(0.0)
    feed(bytes([0xF0, 1, 2, 3, 0xF7, 0xF0, 9, 0xF7]))  # two SysEx
    feed(bytes([0x40, 0x41]))  # stray data
    feed(bytes([0xB0, 7, 0xF8, 64]))  # a clock byte inside a CC: the CC still lands
    feed(bytes([0xC0, 5, 0xF4, 0xB1, 7]))  # program change, undefined, a message cut ...
    feed(bytes([0x92, 60, 100]))  # ... by the next chunk's status: a note nothing names
    state = src.poll(0.01)
    assert state.cursor[0] == pytest.approx(64 / 127 * 2 - 1)
    counts = src.stats["midi"]
    assert counts == {"unmapped": 2, "sysex": 2, "realtime": 1, "system": 0, "stray": 2,
                      "undefined": 1, "truncated": 1}
    feed(bytes([0xB1, 7, 0x90, 1, 1]))
    src.poll(0.02)
    assert src.stats["midi"]["truncated"] == 2
    assert src.problems["sysex"].endswith("SysEx, 5 bytes")
    assert "program_change" in src.problems["unmapped"]
    assert "3 × a message no [input.midi] key names" in src.report()


def midi_file(path, events, tempo_us=500_000, tpb=480):
    """events: (delta ticks, mido message); a tempo change is a MetaMessage."""
    midi = mido.MidiFile(ticks_per_beat=tpb)
    track = mido.MidiTrack()
    midi.tracks.append(track)
    track.append(mido.MetaMessage("set_tempo", tempo=tempo_us))
    for delta, message in events:
        track.append(message.copy(time=delta))
    midi.save(path)
    return path


def test_a_midi_file_plays_on_its_own_timeline_through_its_tempo_map(tmp_path):
    path = midi_file(tmp_path / "take.mid", [
        (480, mido.Message("control_change", control=7, value=127)),  # 1 beat at 120: 0.5 s
        (0, mido.MetaMessage("set_tempo", tempo=250_000)),
        (480, mido.Message("control_change", control=7, value=0)),  # 1 beat at 240: +0.25 s
        (0, mido.Message("note_on", channel=9, note=36, velocity=1)),
    ])
    config = parse_input_config({"midi": {"x": "cc:1:7", "speed_box_per_s": 1000,
                                          "note:10:36": "estop"}}, "rig.toml")
    src = open_source(f"midi-file:{path}", config, lambda: 0.0)
    assert src.duration_s == pytest.approx(0.75) and src.estop == ""  # played, not pressed
    src.poll(10.0)  # time 0 is the first poll
    assert src.poll(10.49).cursor[0] == 0.0
    assert src.poll(10.5).cursor[0] == 1.0
    assert src.poll(10.74).cursor[0] == 1.0
    state = src.poll(10.75)
    assert state.cursor[0] == -1.0 and state.actions == ("estop",)


def test_a_bad_midi_file_is_refused_naming_it(tmp_path):
    bad = tmp_path / "bad.mid"
    bad.write_bytes(b"MThd\x00\x00\x00\x06\x00\x01")
    with pytest.raises(InputError, match=r"bad\.mid: not a standard MIDI file"):
        open_source(f"midi-file:{bad}", parse_input_config({}, None))
    with pytest.raises(InputError, match=r"nothing\.mid: cannot read the MIDI file"):
        open_source(f"midi-file:{tmp_path / 'nothing.mid'}", parse_input_config({}, None))
    empty = midi_file(tmp_path / "empty.mid", [])
    with pytest.raises(InputError, match="no notes or controllers"):
        open_source(f"midi-file:{empty}", parse_input_config({}, None))


def test_ten_thousand_malformed_byte_streams_never_leave_the_box_or_outrun_the_slew():
    table = {"x": "cc:1:7", "y": "cc14:2:0", "z": "pitch:1", "note:10:36": "set_key",
             "cc:1:64": "estop"}
    speed = 3.0
    src, feed = source(table, speed=speed)
    lo, hi = (np.array(b) for b in BOX)
    step = 2 * (hi - lo) / 2 * speed * 0.01  # one poll's worth at full speed
    rng = random.Random(21)
    # Bytes near the ones that matter (statuses of the mapped channels, SysEx, real-time,
    # undefined) as well as any: running status, cut messages, stray data, runaway SysEx.
    near = [0xB0, 0xB1, 0xE0, 0x99, 0x89, 0xF0, 0xF7, 0xF8, 0xF4, 0xFD, 0xF2, 7, 0, 32, 64,
            127, 36]
    cursor = src.poll(0.0).cursor
    for i in range(10_000):
        n = rng.randrange(0, 64)
        stream = bytes(rng.choice(near) if rng.random() < 0.6 else rng.randrange(256)
                       for _ in range(n))
        feed(stream)
        state = src.poll((i + 1) / 100)
        assert np.all(state.cursor >= lo) and np.all(state.cursor <= hi)
        assert np.all(np.abs(state.cursor - cursor) <= step + 1e-9)
        assert set(state.actions) <= {"set_key", "estop"}
        cursor = state.cursor
    counts = src.stats["midi"]
    assert src.stats["reports"] > 1000 and all(counts[k] > 100 for k in counts)


def test_what_was_not_used_is_said_once_when_the_source_closes(capsys):
    src, feed = source({"x": "cc:1:7"})
    feed(bytes([0xF0, 1, 0xF7, 0xF0, 2, 0xF7]))
    src.poll(0.0)
    src.close()
    src.close()
    err = capsys.readouterr().err
    assert err == "test: not used: 2 × a SysEx message (ignored): SysEx, 3 bytes\n"


def test_the_bench_section_runs_and_reports_its_ratio():
    from driver.bench import midi as bench_midi
    from tests.bench_headlines import assert_headlines

    out = bench_midi.run(quick=True)
    assert_headlines(bench_midi, out)
    assert out["ratio"] == out["one_per_poll_us"] / out["tick_budget_us"]
    assert out["burst_per_message_us"] > 0 and out["mido_parse_us"] > 0

"""``--timecode`` specs and timecode labels: what is accepted, and each error's words."""

from __future__ import annotations

import pytest

from driver.errors import InputError
from driver.timecode import parse_spec, parse_timecode
from driver.timecode.rates import RATES, from_frames, rate_named, to_frames
from driver.timecode.sources import LtcFile, LtcInput, MtcFile, MtcPort


def test_specs_name_a_device_a_port_or_a_file(tmp_path):
    (tmp_path / "tc.wav").write_bytes(b"")
    (tmp_path / "tc.mid").write_bytes(b"")
    assert parse_spec("ltc") == parse_spec("LTC:")
    assert parse_spec("ltc:2").arg == "2" and parse_spec("ltc:2").path is None
    assert parse_spec("ltc:tc.wav", tmp_path).path == tmp_path / "tc.wav"
    assert parse_spec("mtc:tc.mid", tmp_path).path == tmp_path / "tc.mid"
    assert parse_spec("mtc:IAC Bus 1").arg == "IAC Bus 1"
    assert parse_spec("mtc:Interface 2.0").arg == "Interface 2.0"  # a name, not a file


@pytest.mark.parametrize("spec, words", [
    ("smpte", r"choose ltc\[:DEVICE\|FILE.wav\] or mtc\[:PORT\|FILE.mid\]"),
    ("ltc:gone.wav", r"file '.*gone.wav' not found"),
    ("mtc:tc.wav", r"mtc does not read a .wav file \(LTC is audio: ltc:FILE.wav\)"),
    ("ltc:tc.mid", r"ltc does not read a .mid file \(MTC is MIDI: mtc:FILE.mid\)"),
    ("mtc:./show.toml", r"mtc reads a MIDI file \(.mid\), or a port by number or name"),
    ("ltc:dir/tc.txt", r"ltc reads a sound file \(.wav, .flac, .ogg, .aiff\), or a device"),
])
def test_bad_specs_say_what_to_write(spec, words, tmp_path):
    with pytest.raises(InputError, match=words):
        parse_spec(spec, tmp_path)


def test_files_that_are_not_timecode_are_named(tmp_path):
    bad = tmp_path / "bad.wav"
    bad.write_text("not audio")
    with pytest.raises(InputError, match=r"'.*bad.wav': not a sound file"):
        LtcFile(bad)
    mid = tmp_path / "bad.mid"
    mid.write_text("not midi")
    with pytest.raises(InputError, match=r"'.*bad.mid': not a MIDI file"):
        MtcFile(mid)


def test_no_audio_input_or_midi_port_is_a_clear_error():
    # Here: no sound device, no ALSA sequencer; elsewhere: no such device or port.
    with pytest.raises(InputError, match=r"(no audio input device for LTC \(PortAudio lists "
                                         r"none\)|needs PortAudio|no audio input matches "
                                         r"'no such input' for LTC; the inputs are)"):
        LtcInput("no such input")
    with pytest.raises(InputError, match=r"(no MIDI input for MTC: |no MIDI input port matches "
                                         r"'no such port')"):
        MtcPort("no such port")


@pytest.mark.parametrize("text, words", [
    ("1:00:10", r"'1:00:10' is not HH:MM:SS:FF"),
    ("24:00:00:00", r"hours run 0-23"),
    ("01:00:00:25", r"frame 25 does not exist at 25 fps \(frames run 0-24\)"),
    ("00:01:00;01", r"drop-frame skips frames 00 and 01 at the start of minute 1"),
])
def test_bad_labels_say_what_is_wrong(text, words):
    rate = rate_named("29.97" if ";" in text else "25")
    with pytest.raises(InputError, match=words):
        parse_timecode(text, rate)


def test_rates_by_name_and_labels_round_trip_every_rate():
    assert rate_named("29.97").drop and rate_named("30fps").base == 30
    with pytest.raises(InputError, match=r"no timecode rate '23.976'; choose from 24, 25"):
        rate_named("23.976")
    for rate in RATES:
        assert all(to_frames(from_frames(n, rate), rate) == n
                   for n in range(0, rate.frames_per_day(), 997))
    df = RATES[2]
    assert to_frames(parse_timecode("00:10:00;00"), df) == 17982  # ten minutes, no drop
    assert to_frames(parse_timecode("01:00:00;00"), df) == 107892  # an hour at 29.97


def test_an_input_block_is_timed_by_its_capture_where_the_host_says_it():
    from driver.timecode.sources import block_end_s

    # captured 12 ms before the callback ran; 256 samples at 48 kHz after its first
    assert block_end_s(50.0, 7.012, 7.0, 256, 48000) == pytest.approx(50.0 - 0.012 + 256 / 48000)
    assert block_end_s(50.0, 0.0, 0.0, 256, 48000) == 50.0  # no times: the callback's
    assert block_end_s(50.0, 9.0, 2.0, 256, 48000) == 50.0  # nonsense: the callback's

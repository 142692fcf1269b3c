"""LTC made with libltc's own encoder, at every rate, decoded exactly by the ctypes
binding (`driver.timecode._libltc`, `driver.timecode.ltc`)."""

from __future__ import annotations

import ctypes

import pytest

from driver.timecode import _libltc
from driver.timecode.ltc import LtcReader
from driver.timecode.rates import RATES, parse_timecode, to_frames
from tests.driver.timecode._make import SAMPLE_RATE, label_after, ltc

#: Starts that cross the awkward places: an hour, and at 29.97 a dropping minute.
STARTS = {"24": "00:59:59:20", "25": "00:59:59:20", "29.97df": "00:00:59:25",
          "30": "00:59:59:25"}


def test_the_structs_are_laid_out_as_libltc_compiles_them():
    _libltc.library()
    assert ctypes.sizeof(_libltc.LTCFrame) == 12  # 80 bits of unsigned int bitfields
    assert _libltc.LTCFrameExt.off_start.offset == 16
    assert ctypes.sizeof(_libltc.LTCFrameExt) == 368
    assert ctypes.sizeof(_libltc.SMPTETimecode) == 13


@pytest.mark.parametrize("rate", RATES, ids=lambda r: r.name)
@pytest.mark.parametrize("block", [256, 4096])
def test_every_frame_decodes_exactly_with_its_rate(rate, block):
    start = parse_timecode(STARTS[rate.name], rate)
    audio = ltc(rate, (STARTS[rate.name], 60))
    reader = LtcReader(SAMPLE_RATE)
    samples = []
    for at in range(0, len(audio), block):
        chunk = audio[at:at + block]
        samples += reader.feed(chunk, (at + len(chunk)) / SAMPLE_RATE)
    assert len(samples) >= 59  # the last frame completes with the next one's edge
    assert reader.skipped == 0
    for i, sample in enumerate(samples):
        assert sample.rate == rate
        want = to_frames(label_after(start, rate, i), rate)
        assert sample.position_s == pytest.approx(want / rate.fps, abs=1e-9)
        # timed to the sample (libltc places the edges within a few): frame i starts i
        # frames into the stream
        assert sample.at_s == pytest.approx(i / rate.fps, abs=0.5e-3)
        assert sample.heard_s == pytest.approx((i + 1) / rate.fps, abs=0.5e-3)


def test_drop_frame_labels_skip_00_and_01_at_a_dropping_minute():
    rate = RATES[2]
    reader = LtcReader(SAMPLE_RATE)
    audio = ltc(rate, ("00:00:59;28", 6))
    samples = reader.feed(audio, len(audio) / SAMPLE_RATE)
    seconds = [s.position_s for s in samples]
    # 00:00:59;28, ;29, then 00:01:00;02: consecutive frames, one frame apart in time
    assert [round(s * rate.fps) for s in seconds[:4]] == [1798, 1799, 1800, 1801]
    dec = _libltc.Decoder(SAMPLE_RATE)  # the labels themselves
    labels = [f.timecode.text(rate) for f in dec.write(audio)]
    assert labels[:4] == ["00:00:59;28", "00:00:59;29", "00:01:00;02", "00:01:00;03"]
    assert all(f.drop for f in _libltc.Decoder(SAMPLE_RATE).write(audio))


def test_a_file_with_no_ltc_in_it_is_refused_naming_it(tmp_path):
    import numpy as np
    import soundfile

    from driver.errors import InputError
    from driver.timecode.sources import LtcFile

    speech = tmp_path / "voice.wav"  # a sound, but no timecode in it
    t = np.arange(48000) / 48000
    soundfile.write(str(speech), (0.3 * np.sin(2 * np.pi * 220 * t)).astype(np.float32), 48000)
    with pytest.raises(InputError, match=r"voice\.wav'?: no LTC frame in its first channel"):
        LtcFile(speech)

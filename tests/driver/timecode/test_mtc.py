"""MIDI Time Code made with mido at every rate: quarter frames decoded to their labels,
chased (lock, a dropout, lost, a seek, a locate), and read from a MIDI file."""

from __future__ import annotations

import pytest

from driver.timecode.chase import FREEWHEEL, LOCKED, LOST, Chase
from driver.timecode.mtc import MtcReader, full_frame, quarter_frames
from driver.timecode.rates import RATES, parse_timecode, to_seconds
from driver.timecode.sources import MtcFile
from tests.driver.timecode._make import label_after, mtc_file

TICK_S = 0.01


def chase_events(events, seconds, chase=None, t0=100.0):
    """Feed (t_s, message) events on a stepped clock; the readings at 100 Hz."""
    chase, reader = chase or Chase(), MtcReader()
    out, i = [], 0
    for k in range(int(seconds / TICK_S)):
        now = t0 + k * TICK_S
        while i < len(events) and t0 + events[i][0] <= now:
            sample = reader.feed(events[i][1], t0 + events[i][0])
            i += 1
            if sample is not None:
                chase.feed(sample)
        out.append((now - t0, chase.position(now)))
    return reader, out


@pytest.mark.parametrize("rate", RATES, ids=lambda r: r.name)
def test_quarter_frames_give_every_second_label_at_piece_zero(rate):
    start = parse_timecode("00:00:59:20" if rate.drop else "10:59:59:20", rate)
    reader = MtcReader()
    samples = []
    for t, message in quarter_frames(start, rate, 20):
        sample = reader.feed(message, t)
        if sample:
            samples.append(sample)
    assert len(samples) == 10 and reader.broken == 0
    for i, sample in enumerate(samples):
        assert sample.rate == rate
        assert sample.position_s == pytest.approx(
            to_seconds(label_after(start, rate, 2 * i), rate), abs=1e-9)
        assert sample.at_s == pytest.approx(2 * i * rate.frame_s)  # piece 0's
        assert sample.heard_s == pytest.approx((2 * i + 1.75) * rate.frame_s)  # piece 7's


@pytest.mark.parametrize("rate", RATES, ids=lambda r: r.name)
def test_locks_within_two_frames_and_follows_within_one(rate):
    start = parse_timecode("01:00:00:00")
    events = quarter_frames(start, rate, int(rate.fps * 2))
    _, readings = chase_events(events, 1.9)
    locked_at = next(t for t, r in readings if r.state == LOCKED)
    first_valid_s = 1.75 * rate.frame_s  # the first run's last piece
    assert locked_at <= first_valid_s + 2 * rate.frame_s + TICK_S
    origin = to_seconds(start, rate)
    errors = [abs(r.position_s - (origin + t)) for t, r in readings if r.position_s is not None]
    assert max(errors) <= min(rate.frame_s, 0.040)
    assert all(r.state == LOCKED for t, r in readings if t > locked_at)


@pytest.mark.parametrize("rate", RATES, ids=lambda r: r.name)
def test_a_dropout_freewheels_a_long_one_is_lost_and_a_seek_jumps(rate):
    start = parse_timecode("01:00:00:00")
    events = quarter_frames(start, rate, int(rate.fps * 4))
    f = rate.frame_s
    # 1 s in: 4 frames of quarter frames missing (freewheel); 2 s in: 20 missing (lost)
    events = [(t, m) for t, m in events if not (1.0 <= t < 1.0 + 4 * f or 2.0 <= t < 2.0 + 20 * f)]
    _, readings = chase_events(events, 4 * rate.frame_s * int(rate.fps))
    states = {round(t, 2): r.state for t, r in readings}
    short = [r.state for t, r in readings if 1.0 + 2 * f < t < 1.0 + 4 * f]
    assert FREEWHEEL in short and LOST not in short
    long = [r.state for t, r in readings if 2.0 + 15 * f < t < 2.0 + 20 * f]
    assert LOST in long
    assert states[3.5] == LOCKED
    assert not any(r.jumped for _, r in readings)  # play went on where it would be
    # a seek: a second at 01:00:00:00, then the quarter frames of 02:00:00:00
    seek = [(t + 1.0, m) for t, m in quarter_frames(parse_timecode("02:00:00:00"), rate, 30)]
    events = [e for e in quarter_frames(start, rate, int(rate.fps)) if e[0] < 1.0] + seek
    _, readings = chase_events(events, 2.0)
    jumps = [t for t, r in readings if r.jumped]
    assert len(jumps) == 1 and 1.0 < jumps[0] <= 1.0 + 4 * f + TICK_S
    target = to_seconds(parse_timecode("02:00:00:00"), rate)
    for t, r in readings:
        if jumps[0] <= t < 1.0 + 30 * f:
            assert r.state == LOCKED and abs(r.position_s - (target + t - 1.0)) <= min(f, 0.040)


def test_a_full_frame_locates_and_the_next_lock_is_a_jump():
    rate = RATES[1]
    start = parse_timecode("01:00:00:00")
    before = quarter_frames(start, rate, 20)
    locate = parse_timecode("01:20:00:00")
    after = [(t + 1.5, m) for t, m in quarter_frames(locate, rate, 20)]
    events = [*before, (1.0, full_frame(locate, rate)), *after]
    reader, readings = chase_events(events, 2.2)
    assert reader.locates == 1
    assert [r.state for t, r in readings if 1.0 < t < 1.5] == \
        [LOST] * len([t for t, _ in readings if 1.0 < t < 1.5])
    jumps = [(t, r) for t, r in readings if r.jumped]
    assert len(jumps) == 1 and jumps[0][0] > 1.5
    assert jumps[0][1].position_s == pytest.approx(
        to_seconds(locate, rate) + jumps[0][0] - 1.5, abs=0.04)


def test_a_broken_run_gives_no_label():
    rate = RATES[0]
    events = quarter_frames(parse_timecode("01:00:00:00"), rate, 4)
    reader = MtcReader()
    got = [reader.feed(m, t) for t, m in events[:5] + events[6:]]  # piece 5 lost
    assert got.count(None) == len(got) - 1  # only the second run completes
    assert reader.broken == 1


def test_an_mtc_file_plays_its_quarter_frames_at_their_times(tmp_path):
    rate = RATES[2]
    start = parse_timecode("00:59:59;00", rate)
    path = mtc_file(tmp_path / "mtc.mid", quarter_frames(start, rate, 60))
    source = MtcFile(path)
    source.start(50.0)
    readings = [(k * TICK_S, source.poll(50.0 + k * TICK_S)) for k in range(190)]
    locked = [(t, r) for t, r in readings if r.state == LOCKED]
    assert locked and locked[0][0] <= 0.2
    for t, r in locked:
        assert abs(r.position_s - (to_seconds(start, rate) + t)) <= 0.0334 / 2

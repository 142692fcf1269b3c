"""The chase on LTC files made by libltc's encoder, polled at 100 Hz on a clock the test
steps (no sleeping): lock within two frames of the first valid frame and then within a
frame of the true position, freewheel over a dropout, lost after `freewheel_frames`, and
a seek flagged once and followed."""

from __future__ import annotations

import pytest

from driver.timecode.chase import FREEWHEEL, LOCKED, LOST, SEARCHING, Chase, Sample
from driver.timecode.rates import RATES, parse_timecode, to_seconds
from driver.timecode.sources import LtcFile
from tests.driver.timecode._make import ltc_file

T0 = 500.0  # the file's first sample, on the (stepped) monotonic clock
TICK_S = 0.01


def run(path, seconds: float, chase: Chase | None = None):
    source = LtcFile(path, chase)
    source.start(T0)
    out = []
    for k in range(int(seconds / TICK_S)):
        now = T0 + k * TICK_S
        out.append((now - T0, source.poll(now)))
    source.close()
    return source, out


@pytest.mark.parametrize("rate", RATES, ids=lambda r: r.name)
def test_locks_within_two_frames_then_follows_within_a_frame(rate, tmp_path):
    path = ltc_file(tmp_path / "tc.wav", rate, ("01:00:00:00", int(rate.fps * 2)))
    origin = to_seconds(parse_timecode("01:00:00:00"), rate)
    _source, readings = run(path, 1.8)
    first_valid_s = (1 + 1) * rate.frame_s  # frame 0 is heard once frame 1 has begun
    states = [r.state for _, r in readings]
    assert states[0] == SEARCHING
    locked_at = next(t for t, r in readings if r.state == LOCKED)
    assert locked_at <= first_valid_s + 2 * rate.frame_s
    errors = [abs(r.position_s - (origin + t)) for t, r in readings if r.state == LOCKED]
    assert max(errors) <= min(rate.frame_s, 0.040)
    assert all(r.state == LOCKED for t, r in readings if t > locked_at)
    assert not any(r.jumped for _, r in readings)
    assert readings[-1][1].rate == rate


@pytest.mark.parametrize("rate", RATES, ids=lambda r: r.name)
def test_a_dropout_freewheels_and_the_lock_goes_on(rate, tmp_path):
    n = int(rate.fps)  # a second, a 6-frame dropout, then the next labels
    from tests.driver.timecode._make import label_after

    after = label_after(parse_timecode("01:00:00:00"), rate, n + 6).text(rate)
    path = ltc_file(tmp_path / "tc.wav", rate, ("01:00:00:00", n), ("silence", 6),
                    (after, n))
    origin = to_seconds(parse_timecode("01:00:00:00"), rate)
    _, readings = run(path, (2 * n + 6) / rate.fps)
    gap = [(t, r) for t, r in readings if n / rate.fps + 0.02 < t < (n + 6) / rate.fps]
    assert {r.state for _, r in gap} >= {FREEWHEEL}
    assert LOST not in {r.state for _, r in readings[:-15]}
    for t, r in readings:
        if r.position_s is not None:  # freewheeling stays on time too: play speed 1
            assert abs(r.position_s - (origin + t)) <= min(rate.frame_s, 0.040)
    assert not any(r.jumped for _, r in readings)
    assert readings[-20][1].state == LOCKED


@pytest.mark.parametrize("freewheel_frames", [3, 10])
def test_a_longer_dropout_is_lost_after_freewheel_frames(freewheel_frames, tmp_path):
    rate = RATES[1]
    path = ltc_file(tmp_path / "tc.wav", rate, ("01:00:00:00", 25), ("silence", 25),
                    ("01:00:02:00", 25))
    _, readings = run(path, 3.0, Chase(freewheel_frames=freewheel_frames))
    lost = [t for t, r in readings if r.state == LOST]
    assert lost, "never lost"
    # The last frame before the silence has no edge after it, so frame 23 is the last
    # heard (at 24 frames); frame 24 was due by 25. Lost `freewheel_frames` after that.
    due = 25 * rate.frame_s
    assert due + freewheel_frames * rate.frame_s <= lost[0] <= \
        due + (freewheel_frames + 1) * rate.frame_s + TICK_S
    assert all(r.position_s is None for t, r in readings if r.state == LOST)
    # the signal comes back where a running transport would be: locked, no jump
    back = [r for t, r in readings if t > 2.1]
    assert back[-1].state == LOCKED and not any(r.jumped for r in back)


@pytest.mark.parametrize("rate", RATES, ids=lambda r: r.name)
def test_a_seek_is_flagged_once_and_followed(rate, tmp_path):
    n = int(rate.fps)
    path = ltc_file(tmp_path / "tc.wav", rate, ("01:00:00:00", n), ("01:10:00:00", n))
    _, readings = run(path, 2 * n / rate.fps)
    jumps = [(t, r) for t, r in readings if r.jumped]
    assert len(jumps) == 1
    t_jump, r = jumps[0]
    seek_s = n / rate.fps
    assert seek_s < t_jump <= seek_s + 3 * rate.frame_s  # two new frames, heard
    target = to_seconds(parse_timecode("01:10:00:00"), rate)
    for t, r in readings:
        if t >= t_jump:
            assert abs(r.position_s - (target + t - seek_s)) <= min(rate.frame_s, 0.040)
            assert r.state == LOCKED


def test_one_stray_frame_is_a_glitch_not_a_seek():
    rate = RATES[1]
    chase = Chase()
    frame_s = rate.frame_s
    for i in range(10):
        pos = 100.0 + i * frame_s if i != 5 else 900.0
        chase.feed(Sample(pos, i * frame_s, (i + 1) * frame_s, rate))
    reading = chase.position(10 * frame_s)
    assert reading.state == LOCKED and not reading.jumped
    assert reading.position_s == pytest.approx(100.0 + 10 * frame_s)
    assert chase.glitches == 1 and chase.jumps == 0  # dropped: the next one agreed


def test_a_restart_after_lost_from_where_it_stopped_is_no_jump_elsewhere_is():
    rate = RATES[3]
    f = rate.frame_s

    def play(chase, start_pos, t0, frames):
        for i in range(frames):
            chase.feed(Sample(start_pos + i * f, t0 + i * f, t0 + (i + 1) * f, rate))

    chase = Chase()
    play(chase, 10.0, 0.0, 30)
    assert chase.position(5.0).state == LOST  # stopped: the transport paused
    play(chase, 10.0 + 30 * f, 5.0, 3)  # play resumed from where it stopped
    assert chase.position(5.0 + 3 * f).jumped is False
    assert chase.position(20.0).state == LOST
    play(chase, 3.0, 20.0, 3)  # went back: a jump
    reading = chase.position(20.0 + 3 * f)
    assert reading.state == LOCKED and reading.jumped


def test_freewheel_frames_must_not_be_negative():
    with pytest.raises(ValueError, match="freewheel_frames must be 0 or more"):
        Chase(freewheel_frames=-1)


def test_a_label_one_frame_off_is_dropped_not_believed():
    # A bit error in the frame units: the label one frame ahead of its time (and heard 4 ms
    # late). Believed, it would pull the position most of a frame ahead for the window.
    rate = RATES[1]
    f = rate.frame_s
    chase = Chase()
    for i in range(12):
        late_s = 0.004 if i == 8 else 0.0
        chase.feed(Sample(100.0 + (i + (i == 8)) * f, i * f + late_s, (i + 1) * f + late_s,
                          rate))
    reading = chase.position(12 * f)
    assert reading.state == LOCKED and not reading.jumped
    assert reading.position_s == pytest.approx(100.0 + 12 * f, abs=1e-9)

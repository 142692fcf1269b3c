"""`TimecodeRunner` on a real show plan, ticked by hand at 100 Hz (no bus): a cue starts
when the timecode reaches its start and its take's time is the timecode's; a seek into
the middle of a cue ramps into the pose there; lost holds; a start its rate lacks is said."""

from __future__ import annotations

import numpy as np
import pytest

from driver.show import load_show
from driver.show.plan import plan_show
from driver.timecode.rates import RATES
from driver.timecode.show import TimecodeRunner
from driver.timecode.sources import LtcFile
from tests.driver.timecode._make import SHOW, ltc_file, show_folder

T0 = 100.0


class _Tick:
    def __init__(self, n_servos: int):
        self.now_s = self.t_s = 0.0
        self.actions = frozenset()
        self.command_ticks = np.zeros(n_servos)


def ticked(tmp_path, segments, seconds, text=SHOW, go_at_s=()):
    plan = plan_show(load_show(show_folder(tmp_path, text)))
    source = LtcFile(ltc_file(tmp_path / "tc.wav", RATES[1], *segments))
    source.start(T0)
    notes: list[str] = []
    runner = TimecodeRunner(plan, source, say=notes.append)
    tick = _Tick(len(plan.figures[0].rest_ticks))
    seen = []
    for k in range(int(seconds * 100)):
        tick.now_s, tick.t_s = T0 + k * 0.01, k * 0.01
        tick.actions = frozenset({"go"}) if k in [round(t * 100) for t in go_at_s] else \
            frozenset()
        player = runner.players[runner.first]
        cursor = player.cursor(0, tick.now_s)  # the loop polls its sources (ShowSource),
        runner.step(runner.first, tick)  # then hands the tick to its observers
        take_s = tick.now_s - player.t0_s if player.playing and player.t0_s else None
        seen.append((k * 0.01, runner.reading, runner.current, take_s, cursor.copy()))
    source.close()
    return runner, seen, notes


def test_a_cue_starts_at_its_timecode_and_its_take_runs_on_it(tmp_path):
    runner, seen, _ = ticked(tmp_path, [("01:00:00:00", 40)], 1.4)
    events = [(t, e, w) for t, e, w in runner.events if e in ("timecode", "start", "end")]
    assert events[0][1:] == ("timecode", "at 01:00:00:10")
    assert events[0][0] == pytest.approx(0.4, abs=0.015)
    playing = [(t, r, take_s) for t, r, cue, take_s, _ in seen
               if take_s is not None and cue is not None and r.state == "locked"]
    assert playing, "the cue never played"
    for _, reading, take_s in playing:  # the take's time is the timecode's, less the start
        assert take_s == pytest.approx(reading.position_s - (3600 + 0.4), abs=0.011)
    assert "end" in [e for _, e, _ in events]
    # The panel says where the timecode is as a desk shows it: a label at its rate.
    frames = int((seen[-1][1].position_s - 3600) * 25 + 1e-6)
    assert runner.status_line().endswith(
        f"· timecode locked 01:00:{frames // 25:02d}:{frames % 25:02d} @25")


def test_a_seek_into_a_cue_ramps_into_the_pose_the_take_is_at(tmp_path):
    # the timecode jumps from 01:00:01:20 (between the cues) to 01:00:00:20, into cue 1
    runner, seen, _ = ticked(tmp_path, [("01:00:01:10", 10), ("01:00:00:20", 20)], 1.0)
    said = [w for _, e, w in runner.events if e == "timecode"]
    assert said[0] == "jumped: into cue 1 'one'", said
    t_jump = next(t for t, e, w in runner.events if e == "timecode")
    j = next(i for i, s in enumerate(seen) if s[0] >= t_jump - 1e-9)
    _, reading, cue, _, _ = seen[j]
    hold = seen[j + 1][4]  # the cursor the next tick's poll gives: the ramp's hold
    assert cue.name == "one" and reading.jumped
    assert 0.4 < t_jump <= 0.4 + 3 / 25  # believed on the new place's second frame
    track = runner.plan.figures[0].cues[1]
    offset_s = reading.position_s - (3600 + 0.4)  # into the cue
    assert 0.4 <= offset_s < 0.6
    assert not np.allclose(hold, track.cursors_at(0.0)[0])  # not the take's first pose
    assert hold == pytest.approx(track.cursors_at(offset_s)[0], abs=0.02)


def test_lost_holds_and_a_start_its_rate_lacks_is_said(tmp_path):
    text = SHOW.replace('start = "01:00:02:00"', 'start = "01:00:02:27"')
    runner, seen, notes = ticked(tmp_path, [("01:00:00:00", 20)], 1.6, text)
    said = [w for _, e, w in runner.events if e == "timecode"]
    assert "lost: holding" in said
    lost_at = next(t for t, e, w in runner.events if w == "lost: holding")
    assert lost_at == pytest.approx(19 / 25 + 10 / 25 + 0.04, abs=0.03)
    holds = [hold for t, _, _, _, hold in seen if t > lost_at]
    assert all(np.array_equal(h, holds[0]) for h in holds)  # the figure stays put
    assert any("cue 2 'two'" in n and "frame 27 does not exist at 25 fps" in n for n in notes)


def test_go_during_a_chased_cue_runs_the_next_on_the_loops_clock(tmp_path):
    runner, _, _ = ticked(tmp_path, [("01:00:00:00", 50)], 1.9, go_at_s=[0.6])
    starts = [(t, w) for t, e, w in runner.events if e == "start"]
    assert [w.split(" (")[0] for _, w in starts] == ["cue 1 'one'", "cue 2 'two'"]
    t_two = starts[1][0]
    ended = next(t for t, e, w in runner.events if e == "end" and w == "cue 2 'two'")
    assert ended - t_two == pytest.approx(0.6, abs=0.03)  # its whole take, not cue 1's time


def test_a_looping_chased_cue_plays_its_take_round_on_the_timecode(tmp_path):
    text = SHOW.replace('start = "01:00:00:10"', 'start = "01:00:00:10"\nloop = true')
    # from 01:00:00:00, then a seek to 01:00:01:15: 1.2 s into the loop, its third play,
    # until cue 2's start takes over
    runner, seen, _ = ticked(tmp_path, [("01:00:00:00", 25), ("01:00:01:15", 12)], 1.5,
                             text)
    said = [w for _, e, w in runner.events if e == "timecode"]
    assert said == ["at 01:00:00:10", "jumped: into cue 1 'one'", "at 01:00:02:00"], said
    plays = [(r.position_s - 3600.4, take_s) for _, r, cue, take_s, _ in seen
             if take_s is not None and r.state == "locked" and cue.name == "one"]
    assert max(p for p, _ in plays) > 1.2  # into its third play
    for offset_s, take_s in plays:
        # round the 0.6 s take, except right at its seam (the ramp from end to start)
        want = offset_s % 0.6
        if 0.03 < want < 0.57:
            assert take_s == pytest.approx(want, abs=0.011), offset_s

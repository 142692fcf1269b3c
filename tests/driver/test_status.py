import dataclasses
import io

import numpy as np
import pytest
from rich.console import Console

from driver.status import (
    FLAT_OUT_PERIOD_S,
    LayerStatus,
    ServoStatus,
    Snapshot,
    StatusView,
    nearest_weights,
    render,
)


def _keys():
    from spatialkey import KeyframeSet

    kset = KeyframeSet(("j",))
    for name, cursor in (("a", [1, 0, 0]), ("b", [0, 1, 0]), ("c", [0, 0, 1]), ("d", [0, 0, 0])):
        kset = kset.add(name, cursor, np.eye(3)[None])
    return kset


def _snapshot(error="", ticks=150, t_s=1.5, tick_p99_ms=0.9, target_rate_hz=100.0):
    return Snapshot(
        t_s=t_s, ticks=ticks, target_rate_hz=target_rate_hz, rate_hz=99.7, tick_p50_ms=0.4,
        tick_p99_ms=tick_p99_ms, jitter_p99_ms=0.2, write_jitter_p99_ms=0.05,
        layers=(LayerStatus("head", np.array([0.1, -0.2, 0.3]),
                            nearest_weights(_keys(), np.array([0.1, 0.6, 0.0]))),),
        # neck_pan was read at 9.5° while commanded to 9.8°; its goal has moved on to 10°.
        servos=(ServoStatus("body:1", "neck_pan", 10.0, 9.5, 12.0, 36.0, error, 9.8, True),
                ServoStatus("body:2", "neck_tilt", -3.0, None, None, None, ""),
                ServoStatus("body:3", "jaw", 5.0, 0.0, 0.0, 0.0, "", None, False)),
        note="recording to p.jsonl")


class _Terminal(io.StringIO):
    """What rich takes for a terminal, so a Live panel draws every refresh."""

    def isatty(self):
        return True


class _Frames:
    """Snapshots whose building costs `costs_s` (in turn, the last one after) on a fake
    clock: a frame's cost as the view measures it, with no wall time involved."""

    def __init__(self, *costs_s):
        self.now_s, self.costs_s, self.ticks = 0.0, list(costs_s), []

    def clock(self):
        return self.now_s

    def at(self, tick):
        def build():
            self.now_s += self.costs_s.pop(0) if len(self.costs_s) > 1 else self.costs_s[0]
            self.ticks.append(tick)
            return _snapshot(ticks=tick, t_s=tick / 100)
        return build


def test_nearest_keys_come_with_their_share_of_the_pose_and_distance():
    cursor = np.array([0.1, 0.6, 0.0])
    top = nearest_weights(_keys(), cursor, count=2)
    assert [name for name, _, _ in top] == ["b", "d"]
    got = {name: (share, dist) for name, share, dist in nearest_weights(_keys(), cursor, count=4)}
    assert sum(share for share, _ in got.values()) == pytest.approx(1.0)
    weights = _keys().key_weights(cursor)  # the shares are the weights' sizes, normalised
    for (name, (share, _)), w in zip(sorted(got.items()), weights, strict=True):
        assert share == pytest.approx(abs(w) / np.abs(weights).sum()), name
    assert got["b"][1] == pytest.approx(np.linalg.norm(cursor - [0, 1, 0]))
    # At a key, that key is the whole pose.
    at_a = nearest_weights(_keys(), np.array([1.0, 0.0, 0.0]), count=1)
    assert at_a[0][:2] == ("a", pytest.approx(1.0)) and at_a[0][2] == 0.0


def test_plain_mode_prints_one_line_per_period():
    out = io.StringIO()
    view = StatusView("plain", plain_every_s=1.0, stream=out)
    for t in (0.0, 0.3, 0.9, 1.0, 1.5, 2.2):
        view.show(t, _snapshot)
    lines = out.getvalue().splitlines()
    assert len(lines) == 3
    assert "99.7 Hz (target 100 Hz)" in lines[0] and "p99 0.900 ms" in lines[0]
    assert "head (+0.100, -0.200, +0.300) b 60%" in lines[0]
    assert "recording to p.jsonl" in lines[0]


def test_tracking_error_is_against_the_goal_commanded_when_present_was_read():
    out = io.StringIO()
    StatusView("plain", stream=out).final(_snapshot())
    assert "max |goal-present| 0.30 deg" in out.getvalue()  # 9.8 - 9.5, not 10 - 9.5
    text = _text(render(_snapshot()), width=100)
    neck_pan = next(line for line in text.splitlines() if line.startswith("neck_pan"))
    assert "+0.30" in neck_pan and "+0.50" not in neck_pan
    # Feedback without the goal it answered is no measure of tracking: not shown.
    unknown = ServoStatus("body:3", "jaw", 4.0, 1.0, 0.0, 30.0, "")
    assert unknown.tracking_error_deg is None


def test_plain_line_names_servo_errors():
    out = io.StringIO()
    StatusView("plain", stream=out).final(_snapshot(error="overload"))
    assert "ERRORS body:1 overload" in out.getvalue()
    assert "TORQUE OFF body:3" in out.getvalue()  # read back off; body:2 not read yet


def test_the_servo_table_says_when_torque_was_read_back_off():
    lines = _text(render(_snapshot(error="overload")), width=80).splitlines()
    state = {line.split()[0]: line.split(maxsplit=7)[-1] for line in lines
             if line.split() and line.split()[0] in ("neck_pan", "neck_tilt", "jaw")}
    assert state == {"neck_pan": "overload", "neck_tilt": "ok", "jaw": "torque off"}


def test_rich_mode_draws_the_servo_table():
    out = io.StringIO()
    view = StatusView("rich", stream=out)
    view.show(0.0, _snapshot)
    view.final(_snapshot(error="overheating"))
    text = out.getvalue()
    for expected in ("neck_pan", "body:2", "overheating", "b 60% (0.41)", "d 30% (0.61)",
                     "+0.30", "err = the goal when present was read − present"):
        assert expected in text


def _text(renderable, width: int) -> str:
    """The lines of the panel in a terminal `width` columns wide, laid out as rich Live does."""
    console = Console(file=io.StringIO(), width=width)
    return "\n".join("".join(seg.text for seg in line)
                     for line in console.render_lines(renderable, pad=False))


@pytest.mark.parametrize("width", [80, 160])
def test_the_header_never_breaks_a_field(width):
    snap = _snapshot(ticks=12_345_678, t_s=123_456.78, tick_p99_ms=17.814)
    lines = _text(render(snap), width).splitlines()
    assert lines[0] == "t 123456.78 s  ticks 12345678  99.7 Hz (target 100 Hz)"
    # At a fixed rate the jitter the servos see: each write against its slot on the grid.
    assert lines[1] == "tick p50 0.400 ms  p99 17.814 ms  write jitter p99 0.050 ms"
    assert max(len(line) for line in lines) <= width
    flat_out = _text(render(_snapshot(ticks=12_345_678, t_s=123_456.78, tick_p99_ms=17.814,
                                      target_rate_hz=None)), width).splitlines()
    assert flat_out[0] == "t 123456.78 s  ticks 12345678  99.7 Hz (target max)"
    assert flat_out[1] == "tick p50 0.400 ms  p99 17.814 ms  interval jitter p99 0.200 ms"
    assert max(len(line) for line in flat_out) <= width
    assert lines[2].split() == ["layer", "cursor", "nearest", "keys:", "share", "of", "the",
                                "pose", "(distance)"]


def test_lines_wider_than_the_terminal_are_cut_not_wrapped():
    lines = _text(render(_snapshot()), width=40).splitlines()
    assert len(lines) == len(_text(render(_snapshot()), width=160).splitlines())
    assert all(len(line) <= 40 for line in lines)


def test_auto_is_plain_off_a_terminal_and_off_draws_nothing():
    out = io.StringIO()
    assert StatusView("auto", stream=out).mode == "plain"
    assert StatusView("auto", stream=_Terminal()).mode == "rich"
    StatusView("off", stream=out).final(_snapshot())
    assert out.getvalue() == ""
    with pytest.raises(ValueError, match="status mode 'fancy'"):
        StatusView("fancy")


def test_a_frame_waits_for_a_tick_with_room_for_it():
    frames = _Frames(0.002)
    view = StatusView("plain", plain_every_s=0.1, stream=io.StringIO(), clock=frames.clock)
    view.show(0.0, frames.at(0))  # the first frame pays for starting: not counted
    assert view.draw_s == 0
    view.show(0.1, frames.at(10), budget_s=0.001)
    assert view.draw_s == pytest.approx(0.002)
    view.show(0.2, frames.at(20), budget_s=0.001)  # due, but the tick has no room
    view.show(0.3, frames.at(30), budget_s=0.005)  # room for twice the mean cost
    view.show(0.4, frames.at(40), budget_s=None)  # flat out: drawn, then not for 0.5 s
    view.show(0.6, frames.at(60), budget_s=None)
    view.show(0.9, frames.at(90), budget_s=None)
    assert frames.ticks == [0, 10, 30, 40, 90]


def test_a_frame_due_too_long_is_drawn_without_room():
    frames = _Frames(0.002)
    view = StatusView("plain", plain_every_s=0.1, stream=io.StringIO(), clock=frames.clock)
    for tick in (0, 10):
        view.show(tick / 100, frames.at(tick))
    for tick in range(11, 100):  # due from 0.2 s, never a tick with room
        view.show(tick / 100, frames.at(tick), budget_s=0.001)
    overdue = 20 + round(100 * FLAT_OUT_PERIOD_S)
    assert frames.ticks in ([0, 10, overdue], [0, 10, overdue + 1])  # + 1: float rounding


@pytest.mark.parametrize(("later_frame_s", "at_least"), [
    (0.003, 25),  # fits a tick's slack: 10 frames a second
    (0.009, 4),  # never fits: drawn anyway, one every FLAT_OUT_PERIOD_S + 0.1 s
])
def test_a_100_hz_panel_keeps_redrawing_after_a_costly_first_frame(later_frame_s, at_least):
    # The first frame starts the panel (48 ms measured on a terminal); a 100 Hz tick
    # leaves 8 ms before the next. That first frame once froze the panel for good.
    frames = _Frames(0.048, later_frame_s)
    out = _Terminal()
    view = StatusView("rich", stream=out, clock=frames.clock)
    for tick in range(300):  # 3 s
        view.show(tick / 100, frames.at(tick), budget_s=0.008)
    view.close()
    assert len(frames.ticks) >= at_least and frames.ticks[-1] >= 240
    assert f"ticks {frames.ticks[-1]} " in out.getvalue()


def test_the_status_says_when_the_pose_is_extrapolated_past_the_keys():
    from driver.status import outside_keys, plain_line

    keys = _keys()  # a corner of the unit cube: 0..1 on each axis
    assert not outside_keys(keys, np.array([0.2, 0.2, 0.2]))
    assert outside_keys(keys, np.array([1.5, 0.2, 0.2]))
    inside = _snapshot()
    out = dataclasses.replace(inside, layers=(dataclasses.replace(
        inside.layers[0], outside_keys=True),))
    assert "extrapolating" not in plain_line(inside)
    assert "head (+0.100, -0.200, +0.300)" in plain_line(out)
    assert "(outside the keys: extrapolating)" in plain_line(out)


@pytest.mark.parametrize(("tick_s", "frame_s", "budget_s"), [
    (0.007, 0.001, 0.005),  # a frame fits the first tick after it is due
    (0.010, 0.005, 0.008),  # never fits (twice its cost): drawn overdue, every time
])
def test_the_plain_line_comes_once_a_second_over_a_long_run(tick_s, frame_s, budget_s):
    # Scheduled from each frame, the wait for a tick with room (up to FLAT_OUT_PERIOD_S)
    # was added to every period: a line every 1.5 s once frames no longer fitted.
    frames = _Frames(frame_s)
    view = StatusView("plain", plain_every_s=1.0, stream=io.StringIO(), clock=frames.clock)
    run_s, tick = 600.0, 0
    while tick * tick_s < run_s:
        view.show(1000.0 + tick * tick_s, frames.at(tick), budget_s=budget_s)
        tick += 1
    intervals_s = np.diff(frames.ticks) * tick_s
    assert len(frames.ticks) >= run_s - 1, len(frames.ticks)
    # The first overdue frame is late by FLAT_OUT_PERIOD_S; the grid keeps the rest on time.
    assert intervals_s[2:].max() < 1.0 + FLAT_OUT_PERIOD_S / 2, intervals_s[2:].max()

from pathlib import Path

import numpy as np
import pytest

from driver.bench.loop import _latencies_ms
from driver.cli.perform import parse_rate
from driver.live import (
    LEAD_MIN_S,
    MAX_OVERSLEEP_S,
    Pacer,
    TickStats,
    write_jitter_ms,
)
from driver.session import input_config

FIGURE = Path(__file__).resolve().parents[2] / "hw_profiles" / "dxl_figure.toml"


def test_tick_stats_at_a_fixed_rate():
    stats = TickStats(period_s=0.01)
    starts = 0.01 * np.arange(101)
    starts[50] += 0.002  # one tick 2 ms late: two intervals off by 2 ms
    for k, t in enumerate(starts):
        stats.add(t, 0.001 if k % 10 else 0.004, read=k % 10 == 0)
    timing = stats.summary()
    assert timing.rate_hz == pytest.approx(100.0, rel=1e-3)
    assert timing.tick_p50_ms == pytest.approx(1.0)
    assert timing.tick_p99_ms == pytest.approx(4.0)
    assert 1.9 < timing.jitter_p99_ms <= 2.0


def test_tick_stats_at_max_compare_like_with_like():
    # The interval that holds a read (before the tick that collects it) is meant to be
    # longer; steady ones have no jitter.
    stats = TickStats(period_s=None)
    t = 0.0
    for k in range(400):
        stats.add(t, 0.0, read=k % 4 == 0)
        t += 0.003 if k % 4 == 3 else 0.0005
    assert stats.summary().jitter_p99_ms == pytest.approx(0.0, abs=1e-9)


def test_tick_stats_ring_keeps_the_latest_window():
    stats = TickStats(period_s=0.01, window=8)
    for k in range(20):
        stats.add(0.01 * k, 0.001 * k, read=False)
    assert stats.summary().tick_p50_ms == pytest.approx(15.5)


def test_rate_option():
    assert parse_rate("max") is None and parse_rate("250") == 250.0
    with pytest.raises(ValueError, match="--rate 'fast': give a positive number of Hz, or max"):
        parse_rate("fast")
    with pytest.raises(ValueError, match="--rate '-5'"):
        parse_rate("-5")


def test_latency_pairs_each_report_with_its_ticks_write():
    # Reports at 1.0 and 1.5 ms; the loop polled at 0, 1.2, 2.0 ms (reports seen: 0, 1, 2)
    # and each tick's write hit the wire 0.3 ms after its poll. Tick 2 changed nothing.
    polls = [(0.0, 0), (1.2e-3, 1), (2.0e-3, 2)]
    writes = np.array([0.3e-3, 1.5e-3, 2.3e-3])
    got = _latencies_ms(np.array([1.0e-3, 1.5e-3]), polls, [True, True, False], writes)
    np.testing.assert_allclose(got, [0.5])


def test_pacer_flat_out_meets_the_wire_as_it_frees():
    pacer = Pacer(None, write_wire_s=440e-6, t0_s=0.0)
    for _ in range(50):  # ticks that take 100 us from ready to write
        now = pacer.next_start(0.0)
        pacer.wrote(now, now + 100e-6)
        pacer.woke(0.0)
    start = pacer.next_start(0.0)
    # Every write starts its 440 us on the wire right where the last one ends: the
    # tick starts that much earlier than the wire frees, with a margin.
    assert pacer.wire_free_s - start == pytest.approx(1.5 * pacer.compute_s)
    assert pacer.compute_s == pytest.approx(100e-6, rel=0.01)
    assert start + 100e-6 < pacer.wire_free_s < start + 200e-6


def test_pacer_after_a_read_starts_at_once():
    pacer = Pacer(None, write_wire_s=440e-6, t0_s=0.0)
    pacer.wrote(0.0, 0.0)
    pacer.idle(5e-3)  # a read's replies all came in at 5 ms
    assert pacer.next_start(5e-3) == pytest.approx(5e-3 - LEAD_MIN_S)


def test_pacer_at_a_fixed_rate_keeps_the_schedule_and_drops_ticks_when_far_behind():
    pacer = Pacer(0.01, write_wire_s=440e-6, t0_s=0.0)
    assert pacer.next_start(0.001) == pytest.approx(0.01)
    assert pacer.next_start(0.012) == pytest.approx(0.02)  # a late tick: the schedule holds
    assert pacer.next_start(0.055) == pytest.approx(0.055)  # far behind: restart from now
    assert pacer.next_start(0.056) == pytest.approx(0.065)


def test_pacer_never_lets_writes_outrun_the_wire():
    # A rate faster than the wire (20 servos at 1 Mbps take 1.14 ms a write): ticks
    # follow the wire, not the asked-for 2 kHz.
    pacer = Pacer(0.0005, write_wire_s=1.14e-3, t0_s=0.0)
    starts = []
    for _ in range(20):
        start = pacer.next_start(starts[-1] if starts else 0.0)
        starts.append(start)
        pacer.wrote(start, start + 50e-6)
    assert np.diff(starts) == pytest.approx(1.14e-3, rel=0.01)


def test_pacer_learns_how_late_sleeps_wake_but_not_hiccups():
    pacer = Pacer(None, write_wire_s=440e-6, t0_s=0.0)
    for _ in range(100):
        pacer.woke(80e-6)
    assert pacer.oversleep_s == pytest.approx(80e-6, rel=1e-3)
    for _ in range(100):
        pacer.woke(0.05)  # a 50 ms scheduling hiccup is not a sleep's usual overshoot
    assert pacer.oversleep_s == pytest.approx(MAX_OVERSLEEP_S, rel=1e-3)


def test_pacer_sends_a_read_at_once_flat_out_and_starts_the_tick_as_its_replies_end():
    pacer = Pacer(None, write_wire_s=440e-6, t0_s=0.0)
    pacer.wrote(0.0, 100e-6, learn=False)  # a tick that waited for replies teaches nothing
    assert pacer.compute_s == 0.0
    assert pacer.read_start(150e-6, 1.78e-3) == 150e-6  # queued behind the write
    pacer.reading(150e-6, 1.78e-3)
    # The wire: the write until 540 us, then the read until 2.32 ms; the tick starts
    # its head start before, computing while the replies come in.
    assert pacer.next_start(200e-6) == pytest.approx(100e-6 + 440e-6 + 1.78e-3 - LEAD_MIN_S)


def test_pacer_at_a_fixed_rate_times_a_read_to_end_as_the_next_tick_starts():
    pacer = Pacer(0.01, write_wire_s=440e-6, t0_s=0.0)
    pacer.wrote(0.0, 100e-6)
    assert pacer.read_start(600e-6, 2e-3) == pytest.approx(0.008)
    pacer.reading(0.008, 2e-3)
    assert pacer.next_start(0.0081) == pytest.approx(0.01)


def test_a_fixed_rate_run_times_each_read_to_end_as_its_tick_starts_with_gc_frozen(tmp_path):
    import gc
    import time

    from driver.bench._wiretap import TappedBus
    from driver.bench.loop import INST_SYNC_WRITE, _keys, _profile
    from driver.bus import RigBus
    from driver.input import open_source
    from driver.live import Layer, LiveLoop
    from driver.panel import StatusPanel
    from driver.status import StatusView

    profile = _profile(tmp_path, 4)
    frozen = []

    class Watched:
        """figure8, noting whether the run has the collector's view frozen."""

        def __init__(self, source):
            self.source, self.kind, self.description = source, source.kind, ""

        def poll(self, now_s):
            if not frozen:  # once: the count walks every frozen object
                frozen.append(gc.get_freeze_count())
            return self.source.poll(now_s)

    with TappedBus("dynamixel2", {s.id: s.model for s in profile.servos}, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus:
        source = Watched(open_source("figure8", input_config(profile), time.monotonic))
        panel = StatusPanel(StatusView("off"))
        loop = LiveLoop(profile, bus, [Layer("k", _keys(profile), "k", source, "figure8")],
                        rate_hz=50.0, duration_s=0.5, feedback_every=2, observers=[panel])
        sim.requests()
        result = loop.run()
        assert result.event == "exit"
        requests = sim.requests()
    # The status compares each present reading with the goal it was read against.
    errors = [s.tracking_error_deg for s in panel.snapshot().servos]
    assert all(e is not None for e in errors)
    assert max(map(abs, errors)) <= result.max_tracking_error_deg + 1e-9
    assert min(frozen) > 0 and gc.get_freeze_count() == 0
    # Each read goes out late in the 20 ms period, so its feedback is fresh for the tick
    # that collects it: it ends just before that tick's write, long after the last one.
    before, after = [], []
    for k in range(1, len(requests) - 1):
        (prev, _, prev_end), (inst, start, end), (nxt, nxt_start, _) = requests[k - 1:k + 2]
        if inst != INST_SYNC_WRITE and prev == nxt == INST_SYNC_WRITE:
            before.append(start - prev_end)
            after.append(nxt_start - end)
    assert len(after) >= 5
    assert np.median(before) > 0.010 and np.median(after) < 0.005


def test_tick_stats_write_jitter_counts_a_late_write_once_against_its_slot():
    stats = TickStats(period_s=0.005)
    due = 0.005 * np.arange(200)
    write = due + 80e-6  # the steady compute before each write: not jitter
    write[100] += 0.002  # one write 2 ms late
    for k in range(200):
        stats.add(due[k], 0.001, read=k % 4 == 0, due_s=due[k], write_s=write[k])
    timing = stats.summary()
    assert timing.write_jitter_p99_ms == pytest.approx(0.0, abs=1e-6)  # 1 in 200: past p99
    assert write_jitter_ms(due, write, q=100.0) == pytest.approx(2.0)
    assert TickStats(period_s=None).summary().write_jitter_p99_ms == 0.0


def test_the_panel_and_summary_show_write_jitter_at_a_fixed_rate_interval_jitter_at_max(
        tmp_path):
    import io
    import time

    from driver.bench.loop import _keys, _profile
    from driver.bus import RigBus
    from driver.cli.perform import summary
    from driver.input import open_source
    from driver.live import Layer, LiveLoop
    from driver.panel import StatusPanel
    from driver.status import StatusView
    from sim import SimulatedBus

    profile = _profile(tmp_path, 2)
    with SimulatedBus("dynamixel2", {s.id: s.model for s in profile.servos},
                      baudrate=1_000_000, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus:
        for rate_hz in (100.0, None):
            out = io.StringIO()
            source = open_source("figure8", input_config(profile), time.monotonic)
            panel = StatusPanel(StatusView("plain", stream=out))
            loop = LiveLoop(profile, bus, [Layer("k", _keys(profile), "k", source, "figure8")],
                            rate_hz=rate_hz, duration_s=0.3, observers=[panel], priority="normal")
            result = loop.run()
            assert result.event == "exit"
            t = result.timing
            last = out.getvalue().splitlines()[-1]  # the final frame, over the run's ticks
            if rate_hz is not None:
                assert t.write_jitter_p99_ms > 0.0  # measured, not the default
                assert panel.snapshot().write_jitter_p99_ms == t.write_jitter_p99_ms
                assert f"write jitter p99 {t.write_jitter_p99_ms:.3f} ms" in last, last
                assert "interval jitter" not in last
                # The closing summary line names the same figure.
                assert f"; write jitter p99 {t.write_jitter_p99_ms:.1f} ms)" in summary(result)
            else:  # no grid to be late against: the interval figure, named so
                assert t.write_jitter_p99_ms == 0.0
                assert f"interval jitter p99 {t.jitter_p99_ms:.3f} ms" in last, last
                assert "write jitter" not in last
                assert f"; interval jitter p99 {t.jitter_p99_ms:.1f} ms)" in summary(result)


def test_a_run_takes_the_priority_it_asked_for_says_so_once_and_gives_it_back(tmp_path):
    import os
    import time

    from driver.bench.loop import _keys, _profile
    from driver.bus import RigBus
    from driver.input import open_source
    from driver.live import Layer, LiveLoop
    from sim import SimulatedBus
    from tests.driver.test_realtime import _can_realtime

    profile = _profile(tmp_path, 2)
    said, seen = [], []

    class Watched:
        def __init__(self, source):
            self.source, self.kind, self.description = source, source.kind, ""

        def poll(self, now_s):
            seen.append(os.sched_getscheduler(0))
            return self.source.poll(now_s)

    with SimulatedBus("dynamixel2", {s.id: s.model for s in profile.servos},
                      baudrate=1_000_000, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus:
        for priority in ("auto", "normal"):
            source = Watched(open_source("figure8", input_config(profile), time.monotonic))
            loop = LiveLoop(profile, bus, [Layer("k", _keys(profile), "k", source, "figure8")],
                            rate_hz=200.0, duration_s=0.3, priority=priority,
                            announce=said.append)
            result = loop.run()
            assert result.event == "exit" and result.timing.write_jitter_p99_ms > 0.0
            expected = "realtime" if priority == "auto" and _can_realtime() else "normal"
            assert result.priority == expected
            assert set(seen) == {os.SCHED_FIFO | os.SCHED_RESET_ON_FORK if expected == "realtime"
                                 else os.SCHED_OTHER}
            assert os.sched_getscheduler(0) == os.SCHED_OTHER
            seen.clear()
    assert len(said) == 2 and said[1] == "normal priority (as --priority normal asks)"
    with pytest.raises(ValueError, match="priority 'high': choose auto or normal"):
        LiveLoop(profile, None, [Layer("k", _keys(profile), "k", None, "x")], priority="high")


def test_tick_stats_over_the_last_ticks_are_those_ticks_own_after_the_ring_wraps():
    rng = np.random.default_rng(3)
    n, window, last = 700, 256, 100
    start = np.cumsum(rng.uniform(0.004, 0.006, n))
    busy, read = rng.uniform(1e-4, 2e-3, n), np.arange(n) % 4 == 0
    late = rng.uniform(0, 1e-4, n)
    for period in (0.005, None):
        ring, alone = TickStats(period, window=window), TickStats(period, window=window)
        for k in range(n):
            ring.add(start[k], busy[k], read[k], start[k], start[k] + late[k])
            if k >= n - last:
                alone.add(start[k], busy[k], read[k], start[k], start[k] + late[k])
        assert ring.summary(last) == alone.summary()
        whole = TickStats(period, window=window)
        for k in range(n - window, n):
            whole.add(start[k], busy[k], read[k], start[k], start[k] + late[k])
        assert ring.summary() == ring.summary(window) == whole.summary()


def test_at_rate_max_a_tick_that_collects_a_read_polls_its_input_after_the_replies_are_in(
        tmp_path):
    # The replies hold the line until their last byte, so the tick's write cannot go out
    # before then: at --rate max the input is polled after they are in (the simulator
    # hands a client no reply before its last byte would be off the wire), never while
    # they come in. (At a fixed rate the write keeps its slot: it polls while they come.)
    import time

    from driver.bench._wiretap import TappedBus
    from driver.bench.loop import INST_SYNC_WRITE, _keys, _profile
    from driver.bus import RigBus
    from driver.input import open_source
    from driver.live import Layer, LiveLoop

    profile = _profile(tmp_path, 4)
    polls_s = []

    class Watched:
        """figure8, noting when the loop polled it (the clock the wire log keeps)."""

        def __init__(self, source):
            self.source, self.kind, self.description = source, source.kind, ""

        def poll(self, now_s):
            polls_s.append(time.monotonic())
            return self.source.poll(now_s)

    with TappedBus("dynamixel2", {s.id: s.model for s in profile.servos},
                   baudrate=1_000_000, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus:
        source = Watched(open_source("figure8", input_config(profile), time.monotonic))
        loop = LiveLoop(profile, bus, [Layer("k", _keys(profile), "k", source, "figure8")],
                        rate_hz=None, duration_s=0.3, feedback_every=2)
        sim.requests()
        result = loop.run()
        assert result.event == "exit"
        requests = sim.requests()
        # Each feedback read (the requests between two goal writes), and the first poll
        # after its request went out: that of the tick that collected it.
        reads = [(start, end) for (prev, *_), (inst, start, end), (nxt, *_)
                 in zip(requests, requests[1:], requests[2:], strict=False)
                 if inst != INST_SYNC_WRITE and prev == nxt == INST_SYNC_WRITE]
        assert len(reads) >= 10, len(reads)
        polled = np.searchsorted(polls_s, [start for start, _ in reads])
        early = [(polls_s[k] - end) * 1e3 for k, (_, end) in zip(polled, reads, strict=True)
                 if k < len(polls_s) and polls_s[k] < end]
        assert not early, (f"{len(early)} of {len(reads)} reads' ticks "
                           f"polled before the replies were in, by "
                           f"{-min(early):.3f} ms at most")

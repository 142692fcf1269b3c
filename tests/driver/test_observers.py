"""The live loop's observers (`driver.observers`): what each is handed, when, and in what
order; a raise from one still stops the figure and reaches the others' stops."""

import time

import numpy as np
import pytest

from driver.bench.loop import _keys, _profile
from driver.bus import RigBus
from driver.input import open_source
from driver.live import Layer, LiveLoop
from driver.observers import LoopObserver, RunInfo, Stop, Tick
from driver.recorders import Recorder
from driver.session import input_config, recording_header
from sim import SimulatedBus
from spatialkey.performance import PerformanceWriter, read_performance


class Seen(LoopObserver):
    """Notes what it is handed: a copy of each tick's state, the start, the stop."""

    def __init__(self, every_tick: bool, told: list):
        self.every_tick, self.told = every_tick, told
        self.ticks: list[tuple] = []
        self.run: RunInfo | None = None
        self.stop: Stop | None = None

    def on_start(self, run: RunInfo) -> None:
        self.run = run
        self.told.append(("start", self.every_tick))

    def on_tick(self, tick: Tick) -> None:
        self.ticks.append((tick.ticks, tick.t_s, tick.command_ticks.copy(), tick.cursors.copy(),
                           None if tick.present is None else dict(tick.present), tick.budget_s))

    def on_stop(self, stop: Stop) -> None:
        self.stop = stop
        self.told.append(("stop", self.every_tick))


def _run(tmp_path, rate_hz, observers, name="run"):
    profile = _profile(tmp_path, 2)
    with SimulatedBus("dynamixel2", {s.id: s.model for s in profile.servos},
                      baudrate=1_000_000, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus:
        source = open_source("figure8", input_config(profile), time.monotonic)
        keys, keys_path = _keys(profile), tmp_path / "k.json"
        keys.save(keys_path)
        layers = [Layer("k", keys, str(keys_path), source, "figure8")]
        record = tmp_path / f"{name}.jsonl"
        writer = PerformanceWriter(record, recording_header(profile, layers, rate_hz))
        loop = LiveLoop(profile, bus, layers, rate_hz=rate_hz, duration_s=0.3, feedback_every=2,
                        observers=[Recorder(writer), *observers], priority="normal")
        try:
            return loop, loop.run(), record
        finally:
            source.close()


@pytest.mark.parametrize("rate_hz", [100.0, None])
def test_observers_see_every_tick_as_recorded_then_the_stop_in_order(tmp_path, rate_hz):
    told: list = []
    hot, slack = Seen(True, told), Seen(False, told)
    loop, result, record = _run(tmp_path, rate_hz, [hot, slack])
    assert result.event == "exit" and result.ticks > 5
    assert told == [("start", True), ("start", False), ("stop", True), ("stop", False)]
    assert hot.run.names == loop.names and hot.run.rate_hz == rate_hz
    assert hot.run.tick is slack.run.tick  # one record, handed to each
    perf = read_performance(record)
    # Each observer saw each tick once, as the recorder wrote it: time, goals, cursor, reads.
    for seen in (hot, slack):
        assert [t[0] for t in seen.ticks] == list(range(1, result.ticks + 1))
        assert [round(t[1], 6) for t in seen.ticks] == [tk.t for tk in perf.ticks]
        keys = [f"{s.bus}:{s.id}" for s in loop.profile.servos]
        for (_, _, goals, cursors, present, _), tk in zip(seen.ticks, perf.ticks, strict=True):
            assert dict(zip(keys, goals.tolist(), strict=True)) == tk.goals
            np.testing.assert_allclose(cursors[0], tk.cursor, atol=1e-6)
            assert present == tk.present
    # Only the slack's observers are told the time left before the next tick: at a fixed
    # rate some of a 10 ms period (up to all of it), at max none at all.
    assert all(t[5] is None for t in hot.ticks)
    budgets = [t[5] for t in slack.ticks]
    if rate_hz is None:
        assert all(b is None for b in budgets)
    else:
        assert all(b is not None and b <= 0.01 for b in budgets), budgets
        assert np.median(budgets) > 0.0
    for seen in (hot, slack):
        assert seen.stop.result == result and seen.stop.error is None
        assert seen.stop.event == "exit" and seen.stop.message == result.message
    assert perf.stop == {"t": round(seen.stop.t_s, 6), "stop": "exit", "message": result.message}


def test_an_observer_that_raises_ends_the_run_as_the_policy_says_and_the_others_stop(tmp_path):
    told: list = []

    class Broken(LoopObserver):
        def on_tick(self, tick: Tick) -> None:
            if tick.ticks == 10:
                raise RuntimeError("the publisher broke")

    after = Seen(True, told)
    with pytest.raises(RuntimeError, match="the publisher broke") as info:
        _run(tmp_path, 100.0, [Broken(), after])
    assert info.value.__notes__[0].startswith("the run stopped at ")
    assert info.value.__notes__[0].endswith(" s: torque hold")  # the bench profile's on_fault
    # The observers after it were told of the stop, with the error and no result; the
    # recording has its stop line, and its last tick is the tick the observer broke in.
    assert after.stop.error is info.value and after.stop.result is None
    assert after.stop.event == "fault" and "RuntimeError: the publisher broke" in after.stop.message
    perf = read_performance(tmp_path / "run.jsonl")
    assert len(perf.ticks) == 10 and perf.stop["stop"] == "fault"
    assert len(after.ticks) == 9  # told of the ticks before

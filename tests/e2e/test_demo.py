"""`spatialkey demo`, end to end as a user runs it (in this process, `run_cli`): its own
simulator child, a short performance, the playback, the summary and every file it says it
wrote."""

import re

import numpy as np

from driver import realtime
from driver.cli.demo import SETTLE_S, summary_lines
from driver.live import Layer, LiveLoop
from driver.plots import goal_vs_present, tracking_error
from driver.recorders import Recorder
from driver.session import recording_header
from spatialkey.performance import PerformanceWriter, read_performance
from tests.cli_run import run_cli
from tests.e2e.conftest import (
    STALL_MS,
    BusyHost,
    figure_profile,
    keyset,
    rig_bus,
    start_sim,
)

DURATION_S = 1.5  # past the demo's 1 s settling time, so the steady figures exist


def test_demo_records_plays_back_plots_and_summarises(tmp_path):
    out = tmp_path / "out"
    # In this process (its simulator is still its own child): what is tested is what the
    # demo writes and says; its signals and terminal are test_endings' and test_screens'.
    run = run_cli("demo", "--out", out, "--duration", DURATION_S, "--status", "off")
    assert run.returncode == 0, run.stdout + run.stderr
    text = run.stdout
    perf = read_performance(out / "performance.jsonl")
    play = read_performance(out / "playback.jsonl")
    for recording in (perf, play):
        assert recording.header.profile == "dxl_figure" and not recording.truncated
        # 100 Hz for DURATION_S, or until the watchdog stopped it: a stall on a busy machine
        # is a safe end the demo accepts (exit 0). Such a machine may drop a few ticks, never
        # most.
        assert recording.stop["stop"] in ("exit", "stall", "servo_late"), recording.stop
        end_s = DURATION_S if recording.stop["stop"] == "exit" else recording.stop["t"]
        assert 0.5 * end_s * 100 <= len(recording.ticks) <= end_s * 100 + 2
    assert perf.header.layers[0].input == "figure8"
    assert play.header.layers[0].input.startswith("recording:")
    # What its loops got, said as perform says it, once for both runs. The demo ran in this
    # process (same user, limits and nice), so it is granted the same.
    with realtime.loop_priority("auto") as priority:
        expected = f"spatialkey demo: loop at {priority.text} ..."
    assert [s for s in text.splitlines() if "loop at" in s] == [expected], text
    rate = float(re.search(r"loop rate achieved\s+([\d.]+) Hz of 100 Hz target", text)[1])
    assert 50.0 < rate <= 101.0, text
    p50, p99 = map(float, re.search(r"tick p50 / p99\s+([\d.]+) / ([\d.]+) ms \(write jitter "
                                    r"p99 [\d.]+ ms\)", text).groups())
    assert 0 < p50 <= p99, text
    error_deg = float(re.search(r"max tracking error\s+([\d.]+) deg", text)[1])
    assert np.isfinite(error_deg), text
    # Whether the playback got past the start ramp (always, unless a stall stopped it; the
    # test below has the runs that did not).
    if play.ticks[-1].t > SETTLE_S:
        assert re.search(r"playback vs record\s+goals within [\d.]+ deg after 1 s", text), text
    else:
        assert "playback vs record   nothing to compare after 1 s" in text, text
    # It opens no browser, but says how to watch it live on the stage (issue 11).
    assert not re.search(r"^view: http", text, re.M), text  # no stage, no page opened
    assert "watch it live        spatialkey demo --view" in text, text
    for name in ("performance.jsonl", "playback.jsonl", "servo-tracks.csv"):
        assert str(out / name) in text
    for name in ("keys_cursor_path.png", "goal_vs_present.png", "tracking_error.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert str(out / name) in text
    header, *rows = (out / "servo-tracks.csv").read_text().splitlines()
    assert header.split(",")[:2] == ["t_s", "neck_pan_deg"] and len(rows) == len(perf.ticks)


def test_a_run_the_watchdog_stopped_before_the_settling_time_is_summarised(tmp_path):
    # On a busy machine a stall may stop the demo's runs (the demo takes it as a safe end)
    # before SETTLE_S: its plots and summary have no steady figures to take, and say so
    # (the summary raised numpy's "zero-size array" instead).
    profile = figure_profile(tmp_path, stall_timeout_ms=STALL_MS)
    keys = keyset(profile)
    keys.save(tmp_path / "keys.json")
    runs = []
    with start_sim(profile) as sim:
        for name in ("perform", "playback"):
            path = tmp_path / f"{name}.jsonl"
            with rig_bus(profile, sim) as bus, BusyHost(profile, at_poll=40) as src:
                layers = [Layer("figure", keys, str(tmp_path / "keys.json"), src, src.kind)]
                loop = LiveLoop(profile, bus, layers, duration_s=5.0, observers=[
                    Recorder(PerformanceWriter(path, recording_header(profile, layers, 100.0)))])
                runs.append((loop.run(), read_performance(path)))
    (result, perf), (_, play) = runs
    assert {perf.stop["stop"], play.stop["stop"]} == {"stall"}
    assert perf.stop["t"] < SETTLE_S and play.stop["t"] < SETTLE_S
    goal_vs_present(tmp_path / "goals.png", profile, [("perform", perf), ("playback", play)],
                    settle_s=SETTLE_S)
    tracking_error(tmp_path / "tracking.png", profile, perf, settle_s=SETTLE_S)
    text = "\n".join(summary_lines(profile, perf, play, result, 1.0))
    assert re.search(r"loop rate achieved\s+[\d.]+ Hz of 100 Hz target", text), text
    reads = re.search(r"max tracking error\s+[\d.]+ deg \(goal vs present over (\d+) feedback "
                      rf"reads\); none after 1 s: \(the run stopped at {perf.stop['t']:.2f} s: "
                      r"stall\)", text)
    # Each read against the goals of the tick before it: the first tick's read has none.
    assert reads and int(reads[1]) == sum(1 for tk in perf.ticks[1:] if tk.present), text
    assert (f"playback vs record   nothing to compare after 1 s: the playback (the run "
            f"stopped at {play.stop['t']:.2f} s: stall)") in text

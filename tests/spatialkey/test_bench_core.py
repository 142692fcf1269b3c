"""The `core` bench section runs and reports what the issue asks for (no timing asserted)."""

import pytest

from driver.bench import core
from tests.bench_headlines import assert_headlines


@pytest.mark.slow
def test_core_section_reports_tick_baseline_and_ratio():
    figures = core.run(quick=True)
    assert_headlines(core, figures)  # what `spatialkey bench` prints first
    assert {"tick_us", "baseline_us", "ratio", "reference_us", "pose_at_us"} <= set(figures)
    assert figures["tick_us"] > 0 and figures["baseline_us"] > 0
    assert figures["ratio"] == figures["baseline_us"] / figures["tick_us"]
    # The compiled path and the scipy baseline compute the same poses.
    assert figures["max_diff_vs_baseline"] < 1e-9
    assert figures["keys"] == 32 and figures["joints"] == 20
    # The whole tick, cursor → servo ticks, is shown too, with its goal and baseline.
    pose, whole = assert_headlines(core, figures)
    assert pose.value == figures["tick_us"]
    assert whole.value == figures["whole_tick_us"] > 0 and whole.goal.limit == 10.0
    assert whole.ratio == pytest.approx(figures["whole_tick_us"] / figures["whole_tick_pose_us"])
    assert figures["whole_tick_servos"] == 35

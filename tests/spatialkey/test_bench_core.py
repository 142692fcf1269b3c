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

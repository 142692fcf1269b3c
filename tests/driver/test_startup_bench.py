"""The `startup` bench section runs real perform processes and reports its figures (the
times themselves are the bench's to show, not asserted: the machine is shared)."""

import pytest

from driver.bench import startup
from tests.bench_headlines import assert_headlines


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_startup_section_reports_cold_warm_and_the_tick():
    figures = startup.run(quick=True)
    assert_headlines(startup, figures)  # what `spatialkey bench` prints first
    for key in ("cold_first_goal_s", "warm_first_goal_s", "baseline_first_goal_s", "tick_us",
                "reference_tick_us", "cold_first_to_second_goal_ms"):
        assert figures[key] > 0, key
    # The cold run compiled (and said so once); the warm one loaded the cache silently.
    assert figures["printed_first_run_line_cold"] == 1
    assert figures["printed_first_run_line_warm"] == 0
    assert figures["cold_ratio"] == pytest.approx(figures["cold_first_goal_s"]
                                                  / figures["baseline_first_goal_s"])
    assert figures["tick_ratio"] == pytest.approx(figures["tick_us"] / figures["reference_tick_us"])

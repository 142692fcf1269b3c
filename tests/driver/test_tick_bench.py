"""The `tick` bench section runs and reports its figures (no timing asserted)."""

import pytest

from driver.bench import tick as rig
from tests.bench_headlines import assert_headlines


def test_rig_section_reports_the_tick_and_its_baselines():
    figures = rig.run(quick=True)
    assert_headlines(rig, figures)  # what `spatialkey bench` prints first
    assert (figures["joints"], figures["servos"], figures["keys"]) == (20, 35, 32)
    for key in ("pose_only_us", "full_tick_us", "two_call_tick_us", "euler_solve_us",
                "scipy_as_euler_us"):
        assert figures[key] > 0
    assert figures["ratio"] == pytest.approx(figures["full_tick_us"] / figures["pose_only_us"])
    assert figures["tick_share_of_wire_4mbps"] == pytest.approx(4 * figures["tick_share_of_wire_1mbps"])

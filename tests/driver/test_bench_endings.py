"""The `endings` bench section runs and reports what it says (no timing asserted: the
bench reports figures, tests do not judge them on a shared machine)."""

import math

from driver.bench import endings
from tests.bench_headlines import assert_headlines


def test_quick_run_reports_torque_off_before_exit():
    figures = endings.run(quick=True)
    assert_headlines(endings, figures)  # what `spatialkey bench` prints first
    assert figures["policy_wire_ms"] > 0
    off, gone = figures["sigterm_torque_off_ms"], figures["sigterm_exit_ms"]
    assert math.isfinite(off) and 0 < off <= gone  # the policy went out before the exit
    assert figures["ratio"] == off / figures["policy_wire_ms"]
    # The --sim orphan check runs in a quick run too, as a user's run does it: perform
    # prints progress lines before its first status line, and its simulator dies with it.
    assert math.isfinite(figures["sigkill_sim_gone_ms"]) and figures["sigkill_sim_gone_ms"] > 0

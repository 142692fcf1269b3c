"""The `hosts` bench section runs and reports what it says (no timing asserted: the
bench reports figures, tests do not judge them on a shared machine)."""

import pytest

from driver.bench import hosts
from tests.bench_headlines import assert_headlines

pytestmark = pytest.mark.slow


def test_quick_run_reports_latency_beside_hid_the_estop_the_cue_skew_and_the_rate():
    figures = hosts.run(quick=True)
    heads = assert_headlines(hosts, figures)
    assert heads[0].baseline == figures["hid_p99_ms"]
    assert figures["zenoh_samples"] > 20 and figures["hid_reports"] > 20
    assert 0 < figures["zenoh_p50_ms"] <= figures["zenoh_p99_ms"]
    assert figures["estop_stopped"] == figures["estop_trials"]  # every e-stop honoured
    # The sync write turns every servo off before the first servo's own write confirms it.
    assert 0 < figures["estop_p50_ms"] <= figures["estop_confirmed_p50_ms"]
    assert figures["sustained_sent"] >= 900  # a second at 1000 a second
    assert figures["sustained_dropped"] == 0  # every sample a good cursor
    assert figures["ratio"] == figures["sustained_rate_hz"] / figures["idle_rate_hz"]
    assert figures["skew_figures"] == hosts.SKEW_FIGURES_QUICK  # a master, two followers
    assert len(figures["skew_ms"]) == figures["skew_figures"] - 1  # each follower's
    assert figures["skew_max_ms"] == max(abs(s) for s in figures["skew_ms"])

"""The `osc` bench section runs and reports what it says (no timing asserted: the
bench reports figures, tests do not judge them on a shared machine)."""

import pytest

from driver.bench import osc
from tests.bench_headlines import assert_headlines

pytestmark = pytest.mark.slow


def test_quick_run_reports_osc_latency_beside_hid_and_the_sustained_rate():
    figures = osc.run(quick=True)
    heads = assert_headlines(osc, figures)
    assert heads[0].baseline == figures["hid_p99_ms"]
    assert figures["osc_datagrams"] > 20 and figures["hid_reports"] > 20
    assert 0 < figures["osc_p50_ms"] <= figures["osc_p99_ms"]
    assert figures["sustained_sent"] >= 900  # a second at 1000 a second
    assert figures["sustained_dropped"] == 0  # every datagram a good cursor
    assert figures["ratio"] == figures["sustained_rate_hz"] / figures["idle_rate_hz"]

"""The `scan` bench section runs and finds what is on its lines (no timing asserted)."""

import pytest

from driver.bench import scan
from tests.bench_headlines import assert_headlines


@pytest.mark.slow
def test_quick_scan_bench_finds_the_servos_at_its_two_rates():
    figures = scan.run(quick=True)
    assert_headlines(scan, figures)  # what `spatialkey bench` prints first
    assert figures["rates_searched"] == 2 and figures["servos_found"] == 2
    assert figures["scan_s"] > 0 and figures["ratio"] > 0
    # The factory AX-12A (1 Mbps) and MX-28 (57 600), at their two rates.
    assert figures["dxl1_rates_searched"] == 2 and figures["dxl1_servos_found"] == 2
    assert figures["dxl1_scan_s"] > 0 and figures["dxl1_ratio"] > 0

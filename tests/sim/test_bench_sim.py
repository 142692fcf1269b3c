"""The sim bench section runs, and its figures are consistent (no timing asserted)."""

from __future__ import annotations

import pytest

from driver.bench import sim as bench_sim
from tests.bench_headlines import assert_headlines


@pytest.mark.slow
def test_quick_run_reports_ratios_load_and_where_the_time_goes():
    figures = bench_sim.run(quick=True)
    assert_headlines(bench_sim, figures)  # what `spatialkey bench` prints first
    for label in ("1mbps", "4mbps"):
        # Never faster than the wire: the simulator writes replies no sooner than they'd arrive.
        assert 0 < figures[f"ratio_{label}_min"] <= figures[f"ratio_{label}"] \
            <= figures[f"ratio_{label}_max"] <= 1.02
        parts = [figures[f"{p}_us_per_cycle_{label}"] for p in ("wire", "server_late", "line_idle")]
        assert sum(parts) == pytest.approx(figures[f"wall_us_per_cycle_{label}"])
        # The bytes on the line are the wire limit's bytes.
        assert figures[f"wire_us_per_cycle_{label}"] == pytest.approx(
            1e6 / figures[f"wire_limit_per_s_{label}"], rel=1e-6)
        assert figures[f"server_cpu_us_per_cycle_{label}"] > 0
    assert figures["load_avg_1min"] >= 0 and figures["pty_handover_us"] >= 0
    # After a quiet line: the simulator's CPU per read is measured at every idle time, and
    # no reply beats the wire (each read that answered took at least its wire time).
    assert all(figures[f"idle_read_cpu_us_after_{idle:g}s"] > 0 for idle in bench_sim.IDLES_S)
    if figures["idle_read_failures"] < 2:  # the quick run tries twice
        assert figures["idle_read_wire_ms"] <= figures["idle_read_fastest_ms"] \
            <= figures["idle_read_worst_ms"]
    assert figures["idle_read_wire_ms"] < figures["idle_read_sdk_timeout_ms"]
    assert figures["ratio"] == figures["ratio_1mbps"]
    # Loaded: the 4 Mbps ratio at both priorities, and the outside clients' reads counted
    # and split; no reply was on the pty sooner than the wire allows.
    for priority in bench_sim.PRIORITIES:
        assert 0 < figures[f"ratio_4mbps_loaded_{priority}_min"] \
            <= figures[f"ratio_4mbps_loaded_{priority}_max"] <= 1.02
        for sdk in bench_sim.OUTSIDE:
            key = f"outside_{sdk}_{priority}"
            assert figures[f"{key}_reads"] == 15
            assert 0 <= figures[f"{key}_sdk_timeouts_reply_waiting"] \
                <= figures[f"{key}_sdk_timeouts"] <= 15
            assert 0 <= figures[f"{key}_sim_misses"] <= 15
            # From its reading of the request to its last reply: never under the wire time.
            assert figures[f"{key}_own_fastest_ms"] >= figures[f"outside_{sdk}_wire_ms"]
            assert figures[f"outside_{sdk}_wire_ms"] < figures[f"outside_{sdk}_timeout_ms"]
        assert figures[f"outside_dxl_{priority}_realtime"] in (0.0, 1.0)
    assert figures["outside_dxl_normal_realtime"] == 0.0
    # The flushing client (issue 20), quiet and loaded: packets counted, and no reply
    # sooner than the servo's Return Delay Time and the wire allow.
    for prefix in ("flush_", "flush_loaded_"):
        assert figures[f"{prefix}rounds"] == 40
        assert 0 <= figures[f"{prefix}lost"] <= 2 * 40
        assert 0 <= figures[f"{prefix}wrong"] <= 40
        assert figures[f"{prefix}rdt_ms"] == pytest.approx(0.5)  # an AX's factory 250 x 2 µs
        if figures[f"{prefix}wrong"] < 40:  # some read answered
            assert figures[f"{prefix}sim_late_worst_ms"] >= -0.01
            assert figures[f"{prefix}reply_worst_ms"] >= figures[f"{prefix}sim_late_worst_ms"]

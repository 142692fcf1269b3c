"""The `soak` bench section runs the real loop on the simulator and reports (no timing
asserted: the figures are the bench's to judge)."""

from driver.bench import soak
from tests.bench_headlines import assert_headlines


def test_soak_section_reports_first_against_last_window_cadence_and_memory():
    figures = soak.run(quick=True)
    heads = assert_headlines(soak, figures)
    assert [h.name.split(",")[0] for h in heads][:2] == ["tick p50", "tick p99"]
    assert figures["ticks"] >= 0.9 * figures["run_s"] * soak.RATE_HZ
    assert figures["recording_ticks"] == figures["run_s"] * soak.RATE_HZ
    # The status line is due once a second of the loop's (compressed) time.
    assert abs(figures["status_lines"] - figures["run_s"]) <= 3
    for key in ("tick_first_p50_ms", "tick_last_p99_ms", "poll_last_p50_us", "rss_start_mb",
                "path_whole_us", "path_former_us"):
        assert figures[key] > 0, key
    assert figures["tick_p50_ratio"] == figures["tick_last_p50_ms"] / figures["tick_first_p50_ms"]

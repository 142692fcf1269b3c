"""The `faults` bench section runs and reports what it says (no timing asserted: the
bench reports figures, tests do not judge them on a shared machine)."""

from driver.bench import faults
from tests.bench_headlines import assert_headlines


def test_quick_run_reports_each_fault_stopped_against_the_promised_figure():
    figures = faults.run(quick=True)
    assert_headlines(faults, figures)  # what `spatialkey bench` prints first
    assert figures["promised_ms"] == (figures["stall_timeout_ms"] + figures["read_interval_ms"]
                                      + figures["tick_ms"])
    for kind in faults.FAULTS:
        assert len(figures[f"{kind}_runs_ms"]) == 1 and figures[f"{kind}_stop_ms"] > 0
        # Each run stopped on the fault (not on reaching its duration, nor a stall).
        assert set(figures[f"{kind}_events"]) <= {"fault", "servo_late"}, figures
    worst = max(figures[f"{kind}_stop_ms"] for kind in faults.FAULTS)
    assert figures["ratio"] == worst / figures["promised_ms"]

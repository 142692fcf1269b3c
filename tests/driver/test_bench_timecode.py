"""The `timecode` bench section runs and reports what it says (no timing asserted)."""

from driver.bench import timecode
from driver.timecode.rates import RATES
from tests.bench_headlines import assert_headlines


def test_quick_run_reports_the_lock_error_and_lock_time_at_every_rate():
    figures = timecode.run(quick=True)
    heads = assert_headlines(timecode, figures)
    assert heads[0].value == figures["worst_p99_ms"] and heads[0].baseline == figures["frame_ms"]
    for kind in ("ltc", "mtc"):
        for rate in RATES:
            key = f"{kind}_{rate.name}"
            assert 0 <= figures[f"{key}_p50_ms"] <= figures[f"{key}_p99_ms"] \
                <= figures[f"{key}_max_ms"]
            # locks (two frames, or two MTC runs, in) well inside the 3 s run
            assert 0 < figures[f"{key}_lock_ms"] < 1000
    assert figures["ratio"] == figures["worst_p99_ms"] / figures["frame_ms"]

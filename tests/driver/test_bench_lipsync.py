"""The `lipsync` bench section runs and reports what it says (no timing asserted: the
bench reports figures, tests do not judge them on a shared machine)."""

import pytest

from driver.bench import lipsync
from tests.bench_headlines import assert_headlines

pytestmark = pytest.mark.slow


def test_quick_run_times_every_burst_from_its_first_sample_to_the_wire():
    figures = lipsync.run(quick=True)
    heads = assert_headlines(lipsync, figures)
    assert heads[0].value == figures["sound_to_wire_max_ms"]
    assert heads[0].baseline == figures["bound_ms"] == 20.0  # a 10 ms block, a 100 Hz tick
    assert figures["bursts_timed"] == figures["bursts"] == 5
    # Never before its sound: a burst's block is whole only after its first sample.
    assert 0 < figures["sound_to_wire_p50_ms"] <= figures["sound_to_wire_max_ms"]

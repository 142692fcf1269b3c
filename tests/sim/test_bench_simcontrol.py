"""The simcontrol bench section runs, and its figures are consistent (no timing asserted)."""

from __future__ import annotations

import pytest

from driver.bench import simcontrol
from tests.bench_headlines import assert_headlines


@pytest.mark.slow
def test_quick_run_reports_round_trips_and_the_busy_clients_cost():
    f = simcontrol.run(quick=True)
    assert_headlines(simcontrol, f)  # what `spatialkey bench` prints first
    assert f["move_pipe_us"] > 0 and 0 < f["move_socket_us"] <= f["move_socket_p99_us"]
    assert f["socket_vs_pipe"] == pytest.approx(f["move_socket_us"] / f["move_pipe_us"])
    # Never faster than the wire: 10 replies of 15 bytes and a 24-byte request at 1 Mbps.
    wire_us = (24 + 10 * 15) * 10
    assert f["read_quiet_us"] >= wire_us and f["read_busy_us"] >= wire_us
    assert f["ratio"] == pytest.approx(f["read_busy_us"] / f["read_quiet_us"])
    assert f["server_late_quiet_us"] >= 0 and f["server_late_busy_us"] >= 0
    assert f["busy_moves_per_s_upper"] > 0  # the busy client did push

"""The `osc` bench section runs and reports what it says (no timing asserted: the
bench reports figures, tests do not judge them on a shared machine); its client leaves
the machine to the loop between sends."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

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


def _cpu_s(pid: int) -> float:
    """User + system CPU of process `pid` so far (a zombie's too, until it is reaped)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_the_client_sleeps_between_sends_of_datagrams_built_before():
    # A client that spun for its sends took a share of one of the machine's two cores from
    # the loop and the simulator, and the bench timed that: at 1000 sends a second it must
    # sleep between them (a few percent of a core, not a quarter).
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        client = subprocess.Popen(
            [sys.executable, "-c", osc._CLIENT, str(rx.getsockname()[1]), "0", "0.001", "1.0"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert client.stdout.readline().strip() == "ready"
            before_s = _cpu_s(client.pid)
            client.stdin.write("go\n")
            client.stdin.flush()
            sent = json.loads(client.stdout.readline())
            used_s = _cpu_s(client.pid) - before_s
        finally:
            client.communicate(timeout=30)
        assert len(sent) == 1000 and sent == sorted(sent)
        span_s = sent[-1] - sent[0]
        assert used_s < 0.25 * span_s, f"the client used {used_s:.2f} s of CPU in {span_s:.2f} s"
        got = rx.recv(256)
        assert got.startswith(b"/spatialkey/cursor\0\0,fff\0")  # the far cursors, prebuilt

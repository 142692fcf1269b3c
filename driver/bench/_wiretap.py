"""A simulated bus that also reports when each request went on the wire (bench only).

`driver.bench.loop` measures latency up to the first byte of a SYNC_WRITE on the
wire. The simulator stamps every request with the arrival time of its first
byte and knows when the line was free, but its `stats()` give totals only; this
child process (``python -m driver.bench._wiretap CONFIG``) runs the unchanged
simulator server with `_serve` wrapped to keep ``(instruction, wire start, wire end)``
per request, answered by a ``requests`` control call (``packets``: with the servo id
and parameter bytes too). Its clock is
``time.perf_counter``, the same CLOCK_MONOTONIC the loop's ``time.monotonic``
reads, so the times compare across the two processes.
"""

from __future__ import annotations

import sys
from collections import deque

from sim import SimulatedBus, server


class TappedServer(server.BusServer):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.requests: deque = deque(maxlen=200_000)

    def _serve(self, req, *args) -> None:
        # The wire start: its first byte's arrival, or later if the line was busy; the
        # end: its last reply's last byte (the line free again).
        start_s = max(req.t_first_s, self.wire_free_s)
        super()._serve(req, *args)
        self.requests.append((req.instruction, start_s, self.wire_free_s, req.servo_id,
                              req.params[:64].hex()))

    def _op_requests(self, now, detail: bool = False):
        out, self.requests = list(self.requests), deque(maxlen=200_000)
        return out if detail else [r[:3] for r in out]


class TappedBus(SimulatedBus):
    """`SimulatedBus` whose child is the tapped server; ``requests()`` drains its log."""

    server_main = __name__

    def requests(self) -> list[tuple[int, float, float]]:
        """(instruction, wire start, wire end) of each request since the last call."""
        return [tuple(r) for r in self._call("requests")]

    def packets(self) -> list[tuple[int, float, float, int, bytes]]:
        """`requests`, each with its servo id (broadcast: the protocol's) and its first
        64 parameter bytes."""
        return [(*r[:4], bytes.fromhex(r[4])) for r in self._call("requests", detail=True)]


if __name__ == "__main__":
    server.BusServer = TappedServer  # main() builds its server by this name
    sys.exit(server.main(sys.argv[1:]))

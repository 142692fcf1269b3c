"""The e-stops every ``--zenoh`` run honours: ``spatialkey/estop`` and
``spatialkey/<figure>/estop``, whatever their payload, whoever sends them.

`EstopWatch` subscribes on the run's session; Zenoh's callback thread only sets an
event. The run hands the loop its layers' sources through `driver.hosts.run.with_estops`, so
an e-stop is the
``estop`` action of the next poll (the loop raises SafetyStop("estop") before that
tick's write, as for any input's e-stop), and its `sleep` to wait between ticks, which
an e-stop cuts short, so the stop does not wait out the rest of a tick period.
"""

from __future__ import annotations

import contextlib
import threading

from driver.zenoh import wire


class EstopWatch:
    """Subscribed to the e-stops of `figure` (None: the one for every figure) on `session`
    until `close`."""

    def __init__(self, session, figure: str | None):
        self.event = threading.Event()
        self.keys = (wire.ALL_ESTOP, *([wire.key(figure, wire.ESTOP)] if figure else ()))
        self.origin = ""  # the key the first e-stop came on
        self._subs = [session.declare_subscriber(k, self._on_sample) for k in self.keys]

    def _on_sample(self, sample) -> None:
        if not self.origin:
            self.origin = str(sample.key_expr)
        self.event.set()

    @property
    def pressed(self) -> bool:
        return self.event.is_set()

    def sleep(self, seconds: float) -> None:
        """`time.sleep`, returning at once on an e-stop."""
        self.event.wait(seconds)

    def close(self) -> None:
        subs, self._subs = self._subs, []
        for sub in subs:
            with contextlib.suppress(Exception):  # its session already closed
                sub.undeclare()

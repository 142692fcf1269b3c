"""The e-stops every ``--zenoh`` run honours: ``spatialkey/estop`` and
``spatialkey/<figure>/estop``, whatever their payload, whoever sends them.

`EstopWatch` subscribes on the run's session; Zenoh's callback thread only sets an
event. The run hands the loop its layers' sources through `wrap`, so an e-stop is the
``estop`` action of the next poll (the loop raises SafetyStop("estop") before that
tick's write, as for any input's e-stop), and its `sleep` to wait between ticks, which
an e-stop cuts short, so the stop does not wait out the rest of a tick period.
"""

from __future__ import annotations

import contextlib
import dataclasses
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

    def wrap(self, sources: list) -> list:
        """Each source (one wrapper per shared source) with the e-stop among its actions."""
        wrapped = {id(s): _WithEstop(s, self) for s in sources}
        return [wrapped[id(s)] for s in sources]

    def close(self) -> None:
        subs, self._subs = self._subs, []
        for sub in subs:
            with contextlib.suppress(Exception):  # its session already closed
                sub.undeclare()


class _WithEstop:
    """An input source, and the Zenoh e-stop as its ``estop`` action."""

    def __init__(self, source, watch: EstopWatch):
        self._source, self._watch = source, watch

    def __getattr__(self, name):
        return getattr(self._source, name)

    @property
    def description(self) -> str:
        if self._watch.pressed:
            return f"Zenoh {self._watch.origin}"
        return self._source.description

    def poll(self, now_s: float):
        state = self._source.poll(now_s)
        if self._watch.event.is_set():
            return dataclasses.replace(state, actions=(*state.actions, "estop"))
        return state

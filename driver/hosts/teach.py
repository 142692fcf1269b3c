"""``teach --zenoh``: a teach session published under ``spatialkey/<figure>/`` like a run.

`TeachPublisher` is teach's input with the figure published (teach has no live loop to
observe, so it works as `driver.osc_out.TeachFeedback` does): each poll, when a frame is
due (at most ``--zenoh-rate`` a second, `JOINTS_HZ` by default), one read of the servos'
present positions goes out on ``joints`` (present angles and ticks, the cursor; a read a
busy host lets time out is skipped), and ``status`` once a second and on every change
(``state`` "teaching", then "stopped"). ``events`` carries the input's actions, every
edit of the keys (``{"event": "key", "edit": "capture", "key": NAME, ...}``, from
`TeachSession.on_edit`) and the end (`finish`). The e-stops are `driver.hosts.run`'s.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from driver.hosts.publisher import STATUS_EVERY_S, ZenohPublisher
from driver.zenoh import wire
from spatialkey.performance import servo_key

if TYPE_CHECKING:
    from driver.zenoh.hosts import Host

#: Joints frames a second by default: enough to watch a hand pose the figure.
JOINTS_HZ = 10.0


class TeachPublisher:
    """`source` (teach's input) with `session` (a `TeachSession`) published on `host`."""

    def __init__(self, source, session, host: Host, figure: str, *,
                 joints_hz: float | None = None, wall=time.time, clock=time.monotonic):
        self.source, self.session = source, session
        self.out = ZenohPublisher(host, figure, wall=wall, clock=clock)
        self.wall, self.clock = wall, clock
        self.period_s = 1.0 / (joints_hz or JOINTS_HZ)
        profile = session.profile
        arrays = profile.servo_arrays
        self._names = arrays.names
        self._arrays = arrays
        self._keys = [servo_key(profile.servo(n).bus, profile.servo(n).id) for n in self._names]
        self._joints = [(j.name, j.servos) for j in profile.joints]
        self.start_s = clock()
        self.polls = 0
        self._due_s = self._status_due_s = -np.inf
        self._state = "teaching"
        session.on_edit.append(self._edited)
        self._status()

    def __getattr__(self, name):
        return getattr(self.source, name)

    def _t_s(self) -> float:
        return round(self.clock() - self.start_s, 6)

    def poll(self, now_s: float):
        from driver.errors import ServoTimeoutError

        state = self.source.poll(now_s)
        self.polls += 1
        for action in sorted(state.actions):
            self.out.put(wire.EVENTS, {"event": "action", "action": action, "t_s": self._t_s(),
                                     "time": self.wall()})
        if now_s >= self._due_s:
            self._due_s = max(self._due_s + self.period_s, now_s + self.period_s / 2)
            try:
                present = self.session.watched_positions(now_s, self.period_s)
            except ServoTimeoutError:  # teach's own reads (a capture) still say so
                present = None
            if present is not None:
                self.out.put(wire.JOINTS, self.joints_payload(present, state.cursor))
        if now_s >= self._status_due_s:
            self._status()
        return state

    def joints_payload(self, present: dict[str, int], cursor) -> dict:
        ticks = np.array([present[n] for n in self._names], dtype=float)
        by_name = dict(zip(self._names, self._arrays.ticks_to_angles(ticks).tolist(),
                           strict=True))
        return {"t_s": self._t_s(), "time": self.wall(), "ticks": self.polls,
                "cursors": [np.asarray(cursor, dtype=float).tolist()],
                "joints": {j: [round(by_name[s], 4) for s in servos] for j, servos in self._joints},
                "present": {k: int(present[n]) for k, n in zip(self._keys, self._names,
                                                                 strict=True)}}

    def _status(self, stop: str | None = None, message: str = "") -> None:
        self._status_due_s = self.clock() + STATUS_EVERY_S
        session = self.session
        payload = {"figure": self.out.figure, "state": self._state, "mode": "teach",
                   "host": self.out.host.zid, "time": self.wall(), "t_s": self._t_s(),
                   "ticks": self.polls, "rate_hz": 1.0 / self.period_s,
                   "layers": [session.path.stem], "inputs": [self.source.kind],
                   "servos": self._keys, "taught": list(session.limp),
                   "keys": list(session.keys.names)}
        if stop is not None:
            payload |= {"stop": stop, "message": message}
        self.out.put(wire.STATUS, payload, last=stop is not None)

    def _edited(self, edit: str, name: str | None, what: str) -> None:
        self.out.put(wire.EVENTS, {"event": "key", "edit": edit, "key": name, "what": what,
                                 "keys": list(self.session.keys.names), "t_s": self._t_s(),
                                 "time": self.wall()})
        self._status()  # its keys changed

    def finish(self, event: str, message: str = "") -> None:
        """The end: a stop event (`event`, one of `driver.events.EVENTS`) and the last status."""
        self.out.put(wire.EVENTS, {"event": "stop", "stop": event, "message": message,
                                 "t_s": self._t_s(), "time": self.wall()}, last=True)
        self._state = "stopped"
        self._status(event, message)

    def close(self) -> None:
        """Its publishers undeclared (the source is its opener's to close)."""
        if self._edited in self.session.on_edit:
            self.session.on_edit.remove(self._edited)
        self.out.close()


def teach_publisher(run_hosts, session, source):
    """`source` published, when teach has ``--zenoh`` (`run_hosts`, else itself)."""
    if run_hosts is None:
        return source
    return TeachPublisher(source, session, run_hosts.host, run_hosts.figure,
                          joints_hz=run_hosts.joints_hz)

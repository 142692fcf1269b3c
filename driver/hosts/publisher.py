"""`ZenohPublisher`: a loop observer publishing a figure under ``spatialkey/<figure>/``.

In the loop's slack (``every_tick = False``), never waiting: each put is dropped rather
than queued when the link is congested (`zenoh.CongestionControl.DROP`), and a payload
is a few hundred bytes of JSON made from the tick's own arrays. The stop event and the last
status are the exception: sent once the torque policy has gone out, they wait for room
(`zenoh.CongestionControl.BLOCK`), so a monitor never misses that the figure stopped.

- ``joints``: each tick (or at most ``joints_hz``): ``t_s``, ``time`` (the tick's start
  on the host's wall clock), ``ticks``, ``cursors`` (one per layer), ``joints`` (each joint's servo angles,
  degrees, from the goals), ``goal`` and ``present`` (ticks by ``BUS:ID``; present as
  last read).
- ``status``: once a second and on every change of state: ``state`` ("running",
  "stopped"), the run's layers, rate and servos, its stop.
- ``events``: the inputs' actions (``record`` starts or stops a take) and the stop
  (``{"event": "stop", "stop": EVENT, "message": ...}``; a fault is a stop's event).
"""

from __future__ import annotations

import contextlib
import time
from typing import TYPE_CHECKING

from driver.observers import LoopObserver, RunInfo, Stop, Tick
from driver.zenoh import wire

if TYPE_CHECKING:
    from driver.zenoh.hosts import Host

STATUS_EVERY_S = 1.0


class ZenohPublisher(LoopObserver):
    """Publishes the run of `figure` on `host`'s session."""

    every_tick = False

    def __init__(self, host: Host, figure: str, *, joints_hz: float | None = None,
                 wall=time.time, clock=time.monotonic):
        import zenoh

        self.host, self.figure = host, wire.figure_key(figure)
        self.joints_every_s = 0.0 if not joints_hz else 1.0 / joints_hz
        self.wall, self.clock = wall, clock
        session = host.session
        drop, self._block = zenoh.CongestionControl.DROP, zenoh.CongestionControl.BLOCK
        self._keys = {name: wire.key(figure, name) for name in (wire.JOINTS, wire.STATUS,
                                                                  wire.EVENTS)}
        self._pubs = {name: session.declare_publisher(key, congestion_control=drop, express=True)
                      for name, key in self._keys.items()}
        self._joints_due_s = self._status_due_s = -1.0
        self._run: RunInfo | None = None
        self._joints: list[tuple[str, tuple[str, ...]]] = []
        self._state = ""
        self.sent = dict.fromkeys(self._pubs, 0)

    def put(self, name: str, payload: dict, *, last: bool = False) -> None:
        """`payload` on the figure's key `name` (`wire.JOINTS`, `STATUS` or `EVENTS`).
        `last`: the run's ending (its stop event, its last status), which waits for room on
        a congested link rather than being dropped (at most the session's
        ``wait_before_close``); never for a tick's."""
        if last:
            self.host.session.put(self._keys[name], wire.encode(payload),
                                  congestion_control=self._block, express=True)
        else:
            self._pubs[name].put(wire.encode(payload))
        self.sent[name] += 1

    def on_start(self, run: RunInfo) -> None:
        self._run = run
        index = {n: i for i, n in enumerate(run.names)}
        self._joints = [(j.name, j.servos) for j in run.profile.joints]
        self._arrays = run.profile.servo_arrays
        self._perm = [index[n] for n in self._arrays.names]
        self._state = "running"
        self._status(run.tick, None)

    def on_tick(self, tick: Tick) -> None:
        now_s = tick.now_s
        for action in sorted(tick.actions):
            self.put(wire.EVENTS, {"event": "action", "action": action, "t_s": tick.t_s,
                                    "time": self.wall()})
        if now_s >= self._joints_due_s:
            self._joints_due_s = now_s + self.joints_every_s
            self.put(wire.JOINTS, self.joints_payload(tick))
        if now_s >= self._status_due_s:
            self._status(tick, None)

    def joints_payload(self, tick: Tick) -> dict:
        goals = tick.command_ticks
        angles = self._arrays.ticks_to_angles(goals[self._perm])
        by_name = dict(zip(self._arrays.names, angles.tolist(), strict=True))
        return {
            # the tick's start on the wall clock (not this call's, later in the slack)
            "t_s": round(tick.t_s, 6), "time": self.wall() - (self.clock() - tick.now_s),
            "ticks": tick.ticks,
            "cursors": tick.cursors.tolist(),
            "joints": {j: [round(by_name[s], 4) for s in servos]
                       for j, servos in self._joints},
            "goal": tick.goals(), "present": tick.present or {},
        }

    def _status(self, tick: Tick, stop: Stop | None) -> None:
        run = self._run
        self._status_due_s = tick.now_s + STATUS_EVERY_S
        payload = {"figure": self.figure, "state": self._state, "host": self.host.zid,
                   "time": self.wall(), "t_s": round(tick.t_s, 6), "ticks": tick.ticks}
        if run is not None:
            payload |= {"rate_hz": run.rate_hz, "layers": [la.name for la in run.layers],
                        "inputs": [la.input_spec for la in run.layers], "servos": tick.keys,
                        "torque_on": tick.torque_on is not None and bool(tick.torque_on)}
        if stop is not None:
            payload |= {"stop": stop.event, "message": stop.message}
        self.put(wire.STATUS, payload, last=stop is not None)

    def on_stop(self, stop: Stop) -> None:
        tick = self._run.tick if self._run is not None else None
        self.put(wire.EVENTS, {"event": "stop", "stop": stop.event, "message": stop.message,
                                "t_s": round(stop.t_s, 6), "time": self.wall()}, last=True)
        self._state = "stopped"
        if tick is not None:
            self._status(tick, stop)

    def close(self) -> None:
        pubs, self._pubs = self._pubs, {}
        for pub in pubs.values():
            with contextlib.suppress(Exception):  # its session already closed
                pub.undeclare()

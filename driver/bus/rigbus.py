"""`RigBus`: every bus of a rig profile, addressed by servo (or joint) name.

A tick's work (the goal writes, the feedback read in two halves) runs on every bus
from the caller's thread, with no hand-off: each bus's requests go out back to back,
the busiest bus's first, and the replies of all buses are waited for together, in one
`select` over every port that wakes only when a port holds all its replies
(`transport.replies_in`); each bus is collected, decoded or written the moment its line
is free. So a tick costs its busiest bus plus the host's work per bus
(`spatialkey bench --only buses`; why not a thread per bus: docs/design/buses.md).

Connect, torque, reboot and `read_positions` (a start's, not a tick's) keep one worker
thread per bus: they are many unicast round trips, which wait in turn on each line.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import TYPE_CHECKING

from driver.bus.base import BusStats, Feedback, FeedbackFault, FeedbackTimeout, ServoBus
from driver.bus.servoconfig import ServoConfigError
from driver.bus.transport import replies_in
from driver.errors import BusError

if TYPE_CHECKING:
    from driver.profile import Profile


class RigBus:
    def __init__(self, profile: Profile, **options):
        from driver.bus import open_bus

        self.profile = profile
        self.buses: dict[str, ServoBus] = {
            b.name: open_bus(b, profile.servos_on(b.name), **options) for b in profile.buses
        }
        for bus in self.buses.values():
            bus.profile_path = str(profile.path)
        self._where = {s.name: (s.bus, s.id) for s in profile.servos}
        self._names = {(s.bus, s.id): s.name for s in profile.servos}
        self._names_on: dict[str, dict[int, str]] = {b: {} for b in self.buses}  # by bus, id
        for s in profile.servos:
            self._names_on[s.bus][s.id] = s.name
        self._pool = (ThreadPoolExecutor(len(self.buses), thread_name_prefix="bus")
                      if len(self.buses) > 1 else None)
        self._closed = False
        self._in_flight: list[str] = []  # buses with a begin_feedback read to collect
        # begin_feedback's buses and its calls, by the names it was given.
        self._feedback_plans: dict[tuple[str, ...] | None,
                                   tuple[list[str], dict[str, Callable],
                                         dict[str, Callable]]] = {}
        # write_goals' (bus, names, ids) on each bus, by the servo names it was given
        self._goal_plans: dict[tuple[str, ...], list[tuple[str, tuple, tuple]]] = {}
        self._finish_calls: dict[str, Callable] = {}  # the finish_feedback of each of those
        self._read_buses: list[str] = []  # those of the last finish_feedback
        self._deadline_s = math.inf  # that of the begin_feedback being sent

    # ----------------------------------------------------------------- lifecycle

    def connect(self) -> RigBus:
        """Connect every bus. Servos not set up as the profile needs, on any bus, are
        named together in one ServoConfigError whose fix names this profile."""
        try:
            _, errors = self._gather({name: bus.connect for name, bus in self.buses.items()})
            if errors:
                refusals = [e for e in errors.values() if isinstance(e, ServoConfigError)]
                if len(refusals) == len(errors):
                    raise ServoConfigError.merged(refusals, str(self.profile.path)) from None
                raise self._combined(errors)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Close every bus; idempotent. Any later call raises BusError."""
        self._closed = True
        for bus in self.buses.values():
            bus.close()
        if self._pool is not None:
            self._pool.shutdown(wait=True)

    def __enter__(self) -> RigBus:
        return self.connect()

    def __exit__(self, *exc_info) -> None:
        self.close()

    @property
    def stats(self) -> dict[str, BusStats]:
        return {name: bus.stats for name, bus in self.buses.items()}

    @property
    def warnings(self) -> list[str]:
        return [f"bus {name!r}: {w}" for name, bus in self.buses.items() for w in bus.warnings]

    # ----------------------------------------------------------------- per tick

    def write_goals(self, goals: Mapping[str, int]) -> None:
        """Goal ticks by servo name: one SYNC_WRITE per bus, each sent as soon as its
        line is free. Every goal is checked before any bus is written, so a refused goal
        moves nothing."""
        names = tuple(goals)
        plan = self._goal_plans.get(names)
        if plan is None:  # the live loop writes the same servos tick after tick
            per_bus: dict[str, tuple[list[str], list[int]]] = {}
            for name in names:
                bus, servo_id = self._locate(name)
                on_bus = per_bus.setdefault(bus, ([], []))
                on_bus[0].append(name)
                on_bus[1].append(servo_id)
            plan = [(b, tuple(n), tuple(i)) for b, (n, i) in per_bus.items()]
            if len(self._goal_plans) < 64:  # a caller making up new groups gains nothing
                self._goal_plans[names] = plan
        buses = self.buses
        checked = {b: buses[b].checked_goals(dict(zip(ids, map(goals.__getitem__, on_bus),
                                                      strict=True)))
                   for b, on_bus, ids in plan}
        # The busiest bus's first, where lines are free: its wire is the tick's longest.
        order = sorted(checked, key=lambda b: -len(checked[b]))
        self._run({b: partial(buses[b]._write_checked, checked[b]) for b in order},
                  partial(self._as_ready, order=checked))

    def read_feedback(self, names: Iterable[str] | None = None) -> dict[str, Feedback]:
        """Feedback by servo name. A FeedbackTimeout or FeedbackFault from any bus is
        raised with `by_name`: everything read on every bus, by servo name."""
        self.begin_feedback(names)
        return self.finish_feedback()

    def read_positions(self, names: Iterable[str] | None = None) -> dict[str, int]:
        per_bus = self._split(names)
        return self._merged({b: partial(self.buses[b].read_positions, ids)
                             for b, ids in per_bus.items()}, self._gather)

    def begin_feedback(self, names: Iterable[str] | None = None,
                       deadline_s: float = math.inf) -> None:
        """`read_feedback` in two halves (`ServoBus.begin_feedback`): send the requests on
        every bus and return; `finish_feedback` collects the replies, by servo name.
        Retries of servos that missed it end by `deadline_s` (monotonic), on every bus."""
        key = None if names is None else tuple(names)
        plan = self._feedback_plans.get(key)
        if plan is None:  # the live loop asks for the same groups tick after tick
            per_bus = self._split(key)
            # The busiest bus's request first: the others' replies end before its own anyway.
            order = sorted(per_bus, key=lambda b: -self.buses[b].feedback_wire_s(len(per_bus[b])))
            plan = (list(per_bus),
                    {b: partial(self._begin_on, b, tuple(per_bus[b])) for b in order},
                    {b: self.buses[b].finish_feedback for b in per_bus})
            if len(self._feedback_plans) < 64:  # a caller making up new groups gains nothing
                self._feedback_plans[key] = plan
        buses, calls, self._finish_calls = plan
        self._in_flight, self._deadline_s = buses, deadline_s
        self._run(calls, partial(self._as_ready, order=buses))

    def _begin_on(self, bus: str, ids: tuple[int, ...]) -> None:
        self.buses[bus].begin_feedback(ids, self._deadline_s)

    def collect_feedback(self) -> None:
        """Take in the replies of the `begin_feedback` read on every bus, each as soon as its
        line holds them all (`ServoBus.collect_feedback`), undecoded: the live loop polls
        its input after this, and the write computed from it goes out at once."""
        self._run({b: self.buses[b].collect_feedback for b in self._in_flight}, self._as_ready)

    def finish_feedback(self) -> dict[str, Feedback]:
        self._read_buses, self._in_flight = self._in_flight, []
        calls, self._finish_calls = self._finish_calls, {}  # those of `_in_flight`
        return self._merged(calls, self._as_ready)

    @property
    def late(self) -> tuple[str, ...]:
        """Servos (names, with bus and id) whose replies to the last feedback read came
        late: the first one a sync read missed, answering the retry after it."""
        return tuple(f"bus {b!r} servo {i} ({self._names[(b, i)]})"
                     for b in self._read_buses for i in self.buses[b].late_ids)

    def set_torque(self, names: Iterable[str] | None = None, on: bool = True) -> None:
        """Torque of servos or joints (by name; default all) on or off, every bus and servo
        tried. A failure is raised with `failures` {servo name: error} from every bus."""
        per_bus = self._split(names)
        _, errors = self._gather({b: partial(self.buses[b].set_torque, ids, on)
                                  for b, ids in per_bus.items()})
        if errors:
            failures = {self._names[(b, i)]: e for b, exc in errors.items()
                        for i, e in getattr(exc, "failures", dict.fromkeys(per_bus[b], exc)).items()}
            first = self._combined(errors)
            first.failures = failures
            raise first

    def read_torque(self, names: Iterable[str] | None = None) -> dict[str, bool]:
        """Torque Enable read back (`ServoBus.read_torque`), by servo name, of servos or
        joints (default all); a servo that gave no reply, or sits on a bus that failed
        (a vanished port), is left out: its torque is not known."""
        per_bus = self._split(names)
        results, errors = self._gather({b: partial(self.buses[b].read_torque, ids)
                                        for b, ids in per_bus.items()})
        bugs = [e for e in errors.values() if not isinstance(e, BusError)]
        if bugs:
            raise bugs[0]
        return {self._names[(b, i)]: on for b, got in results.items() for i, on in got.items()}

    def reboot(self, name: str) -> None:
        bus, servo_id = self._locate(name)
        self.buses[bus].reboot(servo_id)

    # ----------------------------------------------------------------- machinery

    def _locate(self, name: str) -> tuple[str, int]:
        try:
            return self._where[name]
        except KeyError:
            raise BusError(f"no servo named {name!r} in profile {self.profile.path}; servos: "
                           f"{', '.join(self._where)}") from None

    def _split(self, names: Iterable[str] | None) -> dict[str, list[int]]:
        """{bus: ids} for servo or joint names, in profile order."""
        if names is None:
            servos = list(self._where)
        else:
            joints = {j.name: j.servos for j in self.profile.joints}
            servos = [s for n in names for s in joints.get(n, (n,))]
        per_bus: dict[str, list[int]] = {}
        for servo in servos:
            bus, servo_id = self._locate(servo)
            per_bus.setdefault(bus, []).append(servo_id)
        return per_bus

    def _merged(self, calls: Mapping[str, Callable], run: Callable) -> dict:
        """One read per bus (by `run`); results by servo name, or the first error with
        `by_name`."""
        results, errors = run(calls)
        names = self._names_on
        merged = {}
        for b, r in results.items():
            on_bus = names[b]
            for i, v in r.items():
                merged[on_bus[i]] = v
        for b, exc in errors.items():
            if isinstance(exc, FeedbackTimeout):
                merged.update({names[b][i]: v for i, v in exc.received.items()})
            elif isinstance(exc, FeedbackFault):
                merged.update({names[b][i]: v for i, v in exc.feedback.items()})
        if errors:
            first = next(iter(errors.values()))
            first.by_name = merged
            raise self._combined(errors)
        return merged

    def _run(self, calls: Mapping[str, Callable], run: Callable | None = None) -> dict:
        results, errors = (run or self._gather)(calls)
        if errors:
            raise self._combined(errors)
        return results

    def _require_open(self) -> None:
        if self._closed:  # else the shut-down pool says "cannot schedule new futures"
            raise BusError(f"the buses of profile {self.profile.path} were closed; open a new "
                           "RigBus")

    def _as_ready(self, calls: Mapping[str, Callable], order: Iterable[str] | None = None
                  ) -> tuple[dict, dict[str, BaseException]]:
        """Run one call per bus in this thread, in `calls`' order on the buses whose line
        is free, then on each bus with a read in flight as soon as its replies are in,
        so no bus waits behind another's replies. Results and errors in `order` (default
        `calls`' order), so the first error is the same whatever came in first."""
        self._require_open()
        results, errors = {}, {}
        busy = {}
        buses = self.buses
        for bus, call in calls.items():
            link = buses[bus]._link
            pending = link.pending
            if pending is not None and pending.replies is None:  # link.in_flight
                busy[link] = bus
                continue
            try:
                results[bus] = call()
            except Exception as exc:
                errors[bus] = exc
        if busy:
            for link in replies_in(busy):
                bus = busy[link]
                try:
                    results[bus] = calls[bus]()
                except Exception as exc:
                    errors[bus] = exc
        elif order is None and not errors:
            return results, errors  # already in `calls`' order
        order = calls if order is None else order
        return ({b: results[b] for b in order if b in results},
                {b: errors[b] for b in order if b in errors})

    def _gather(self, calls: Mapping[str, Callable]) -> tuple[dict, dict[str, BaseException]]:
        """Run one call per bus (on a worker thread each when there are several); wait for
        all."""
        self._require_open()
        results, errors = {}, {}
        if self._pool is None or len(calls) == 1:
            for bus, call in calls.items():
                try:
                    results[bus] = call()
                except Exception as exc:
                    errors[bus] = exc
            return results, errors
        futures = {bus: self._pool.submit(call) for bus, call in calls.items()}
        for bus, future in futures.items():
            exc = future.exception()
            if exc is None:
                results[bus] = future.result()
            else:
                errors[bus] = exc
        return results, errors

    @staticmethod
    def _combined(errors: Mapping[str, BaseException]) -> BaseException:
        first, *others = errors.values()
        for other in others:
            first.add_note(f"also: {other}")
        return first

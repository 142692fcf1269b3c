"""``zenoh[:KEY]``: a layer's cursor from another host over Zenoh (docs/hosts.md).

Without KEY the figure's own keys (`driver.zenoh.wire`): ``spatialkey/<figure>/cursor``
(the run's first zenoh source has it, and the actions ``spatialkey/<figure>/action/
<name>``) and ``spatialkey/<figure>/<layer>/cursor`` for each layer it drives; with KEY,
cursor samples on that key expression only. The e-stops ``spatialkey/estop`` and
``spatialkey/<figure>/estop`` are always this input's ``estop``.

Each cursor key's samples go to a Zenoh ring channel of one (Zenoh's own thread keeps the
newest there, in Rust: no Python runs and no GIL is taken per sample), which the poll
empties without waiting (`try_recv`, well under a microsecond) and parses; actions and
the keys of no layer queue in channels of `MAX_ACTIONS`, newest kept. The cursor slews to the newest target at most
``speed_box_per_s`` (4 box widths a second unless ``[input.zenoh]`` says), clamped to the
box. No sample for ``stale_after_s`` (``[input]``, default 0.5 s) leaves the cursor where
it is, said once; ``[input.zenoh] on_stale = "fault"`` ends the run instead. A
performer's host that goes away (its liveliness token, ``inputs/<zid>``, is gone) is
said by name. Bad samples are counted by kind (`driver.zenoh.wire.BAD_KINDS`), the first
of each said once; none moves a servo. The session is the run's (`driver.zenoh.hosts`).
"""

from __future__ import annotations

import collections
import contextlib
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from driver.errors import InputError, ProfileError
from driver.input import mapping
from driver.input.base import InputSource, InputState
from driver.input.config import InputConfig

SPEC = "zenoh[:KEY]"
#: Actions kept between two polls at most (a flood of presses is not a performer).
MAX_ACTIONS = 64
ON_STALE = ("hold", "fault")
_TABLE_KEYS = ("on_stale", "speed_box_per_s")


def make(arg: str, config: InputConfig, clock: Callable[[], float], backend) -> InputSource:
    on_stale, speed = _table(config.tables.get("zenoh", {}), config.path)
    settings = config.settings_for("zenoh")
    settings = replace(settings, mode="rate",
                       speed_box_per_s=settings.speed_box_per_s if speed is None else speed)
    if not arg and not config.figure:
        raise InputError("zenoh: give the key to listen on (--input zenoh:spatialkey/NAME/"
                         "cursor): no figure is named here")
    return ZenohSource(settings, clock, figure=config.figure, key=arg,
                       layers=config.layers or (), stale_after_s=config.stale_after_for("zenoh"),
                       on_stale=on_stale)


def _table(table: Mapping[str, Any], path: str | None) -> tuple[str, float | None]:
    for key in table:
        if key not in _TABLE_KEYS:
            raise ProfileError(f"unknown key {key!r}; known keys: {', '.join(_TABLE_KEYS)}",
                               path=path, key=f"input.zenoh.{key}")
    on_stale = table.get("on_stale", "hold")
    if on_stale not in ON_STALE:
        raise ProfileError(f"expected \"hold\" (the cursor stays) or \"fault\" (the run stops), "
                           f"got {on_stale!r}", path=path, key="input.zenoh.on_stale")
    speed = table.get("speed_box_per_s")
    if speed is not None:
        if (not isinstance(speed, int | float) or isinstance(speed, bool)
                or not 0 < speed <= 100):
            raise ProfileError(f"expected a number above 0, at most 100, got {speed!r}",
                               path=path, key="input.zenoh.speed_box_per_s")
        speed = float(speed)
    return on_stale, speed


def _say(text: str) -> None:
    from driver import signals

    signals.printed(text, file=sys.stderr)


class ZenohSource(InputSource):
    """A layer's (or several layers') cursor from Zenoh samples."""

    kind = "zenoh"

    def __init__(self, settings: mapping.MapSettings, clock: Callable[[], float], *,
                 figure: str = "", key: str = "", layers: Iterable[str] = (),
                 stale_after_s: float = 0.5, on_stale: str = "hold",
                 say: Callable[[str], None] = _say, host=None):
        from driver.zenoh import hosts, wire
        from driver.zenoh.estop import EstopWatch

        super().__init__(settings, clock)
        self.say, self.stale_after_s, self.on_stale = say, stale_after_s, on_stale
        self.stats.update(dict.fromkeys(wire.BAD_KINDS, 0), samples=0, lost=0)
        self.first: dict[str, str] = {}
        self._reported: set[str] = set()
        self.target = self.state.cursor
        self._lost: collections.deque[str] = collections.deque(maxlen=16)
        self._sample_s: float | None = None  # when the newest sample was polled
        self._stale = False
        self._subs: list = []
        self._cursors: list = []  # ring channels of one: the newest sample of each key
        self._queues: list = []  # (FIFO channel, what its samples are): actions, others
        self.host = host or hosts.open_host()
        try:
            self._open(wire, figure, key, tuple(layers))
            self.estops = EstopWatch(self.host.session, figure or None)
        except BaseException:
            self.close()
            raise

    def _open(self, wire, figure: str, key: str, layers: tuple[str, ...]) -> None:
        import zenoh

        from driver.input.mapping import ACTIONS

        session = self.host.session
        self._wire, self._actions_known = wire, frozenset(ACTIONS)
        newest = zenoh.handlers.RingChannel
        if key:
            self.keys: tuple[str, ...] = (key,)
            self._cursors.append(session.declare_subscriber(key, newest(1)))
        else:
            base = wire.key(figure)
            claimed = self.host.claimed
            first = base not in claimed
            own = [f"{base}/{n}/cursor" for n in layers]
            if first:
                own.insert(0, f"{base}/cursor")
                claimed.add(base)
            claimed.update(own)
            self.keys = tuple(own)
            self._base, self._first = base, first
            self._cursors += [session.declare_subscriber(k, newest(1)) for k in own]
            if first:  # the actions, and the keys of no layer, counted
                self._queues += [
                    (session.declare_subscriber(f"{base}/action/*", newest(MAX_ACTIONS)),
                     self._action),
                    (session.declare_subscriber(f"{base}/*/cursor", newest(MAX_ACTIONS)),
                     self._other)]
                self._subs.append(session.liveliness().declare_subscriber(
                    f"{base}/{wire.INPUTS}/*", self._on_liveliness, history=True))
        self._subs += self._cursors + [q for q, _ in self._queues]
        self._description = f"Zenoh {self.keys[0]}" + (
            f" (+{len(self.keys) - 1})" if len(self.keys) > 1 else "")

    @property
    def description(self) -> str:
        """The cursor's keys; once an e-stop came, the key it came on (as a run's own watch
        names it, whichever of the two saw it first)."""
        estops = getattr(self, "estops", None)
        if estops is not None and estops.pressed and estops.origin:
            return f"Zenoh {estops.origin}"
        return getattr(self, "_description", "Zenoh")

    @description.setter
    def description(self, text: str) -> None:
        self._description = text

    def _bad(self, kind: str, detail: str) -> None:
        text = f"{self._wire.BAD_KINDS[kind]} ({detail})"
        self.stats[kind] += 1
        self.stats["skipped"] += 1
        self.stats["last_error"] = text
        self.first.setdefault(kind, text)

    def _action(self, sample, actions: list[str]) -> None:
        name = str(sample.key_expr).rpartition("/")[2]
        if name not in self._actions_known:
            return self._bad("action", f"{name!r} on {sample.key_expr}")
        self.stats["reports"] += 1
        actions.append(name)
        return None

    def _other(self, sample, actions: list[str]) -> None:
        key = str(sample.key_expr)
        if key not in self.host.claimed:
            self._bad("unknown", f"{key}: no layer of this run is called "
                                 f"{key.split('/')[-2]!r}")

    def _on_liveliness(self, sample) -> None:  # Zenoh's thread: rare, a host's coming or going
        import zenoh

        if sample.kind == zenoh.SampleKind.DELETE:
            self.stats["lost"] += 1
            self._lost.append(str(sample.key_expr).rpartition("/")[2])

    def _newest(self) -> tuple[float, float, float] | None:
        """The newest good cursor sample since the last poll, if any (each key's channel
        holds its newest only; a bad one is counted and moves nothing)."""
        got = None
        for sub in self._cursors:
            sample = sub.try_recv()
            if sample is None:
                continue
            try:
                got = self._wire.cursor_of(sample.payload.to_bytes())
            except self._wire.BadSample as exc:
                self._bad(exc.kind, f"{exc.detail} on {sample.key_expr}")
                continue
            self.stats["samples"] += 1
            self.stats["reports"] += 1
        return got

    # -- the loop's side ---------------------------------------------------------------

    def poll(self, now_s: float) -> InputState:
        if self.host is None:
            raise InputError(f"{self.description}: polled after close()")
        taken: list[str] = []
        for queue, handle in self._queues:
            for _ in range(MAX_ACTIONS):
                sample = queue.try_recv()
                if sample is None:
                    break
                handle(sample, taken)
        actions = tuple(taken)
        if self.estops.pressed:
            actions = (*actions, "estop")
        if len(self.first) > len(self._reported):
            self._report()
        while self._lost:
            zid = self._lost.popleft()
            self.say(f"{self.description}: the input host {zid[:8]} went away (its session "
                     "closed or its link dropped); the cursor stays where it was")
        cursor, goal = self._newest(), self.target
        if cursor is not None:
            self._sample_s = now_s
            goal = mapping.clamp(np.array(cursor), self.settings)
            if self._stale:
                self._stale = False
                self.say(f"{self.description}: samples again")
        elif (self._sample_s is not None and not self._stale and self.stale_after_s > 0
              and now_s - self._sample_s > self.stale_after_s):
            self._stale = True
            self.stats["stale"] += 1
            goal = self.state.cursor  # where it is, not where it was going
            if self.on_stale == "fault":
                raise InputError(f"{self.description}: no sample for {self.stale_after_s:g} s "
                                 "([input] stale_after_s); [input.zenoh] on_stale = \"fault\" "
                                 "stops the run")
            self.say(f"{self.description}: no sample for {self.stale_after_s:g} s; the cursor "
                     "stays where it was")
        return self._slew(now_s, goal, actions)

    @property
    def estop(self) -> str:
        return "spatialkey/estop on Zenoh"

    def _report(self) -> None:
        for kind, text in list(self.first.items()):
            if kind not in self._reported:
                self._reported.add(kind)
                self.say(f"{self.description}: dropped {text}; more are counted, not shown")

    def close(self) -> None:
        host, self.host = self.host, None
        if host is None:
            return
        estops = getattr(self, "estops", None)
        if estops is not None:
            estops.close()
        for sub in self._subs:
            with contextlib.suppress(Exception):  # its session already closed
                sub.undeclare()
        for k in getattr(self, "keys", ()):
            host.claimed.discard(k)
        if getattr(self, "_first", False):
            host.claimed.discard(self._base)
        host.release()
        if self.stats["skipped"]:
            from driver.zenoh.wire import BAD_KINDS

            kinds = ", ".join(f"{self.stats[k]} {k}" for k in BAD_KINDS if self.stats[k])
            self.say(f"{self.description}: {self.stats['samples']} sample(s) taken, "
                     f"{self.stats['skipped']} dropped ({kinds})")

"""``zenoh[:KEY]``: a layer's cursor from another host over Zenoh (docs/hosts.md).

Without KEY the figure's own keys (`driver.zenoh.wire`): ``spatialkey/<figure>/cursor``
(the run's first zenoh source has it, and the actions ``spatialkey/<figure>/action/
<name>``) and ``spatialkey/<figure>/<layer>/cursor`` for each layer it drives; with KEY,
cursor samples on that key expression only. The e-stops ``spatialkey/estop`` and
``spatialkey/<figure>/estop`` are always this input's ``estop``.

Zenoh's callback thread parses each sample and leaves the newest cursor in a slot (one
reference, swapped whole: the loop's poll never takes a lock or waits); actions queue,
at most `MAX_ACTIONS`. The cursor slews to the newest target at most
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
        self._slot: tuple[int, tuple[float, float, float]] | None = None  # (seq, cursor)
        self._seen = 0
        self._actions: collections.deque[str] = collections.deque(maxlen=MAX_ACTIONS)
        self._lost: collections.deque[str] = collections.deque(maxlen=16)
        self._sample_s: float | None = None  # when the newest sample was polled
        self._stale = False
        self._subs: list = []
        self.host = host or hosts.open_host()
        try:
            self._open(wire, figure, key, tuple(layers))
            self.estops = EstopWatch(self.host.session, figure or None)
        except BaseException:
            self.close()
            raise

    def _open(self, wire, figure: str, key: str, layers: tuple[str, ...]) -> None:
        from driver.input.mapping import ACTIONS

        session = self.host.session
        self._wire, self._actions_known = wire, frozenset(ACTIONS)
        if key:
            self.keys: tuple[str, ...] = (key,)
            self._routes: dict[str, str] = {}
            self._subs.append(session.declare_subscriber(key, self._on_cursor))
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
            subs = [(k, self._on_cursor) for k in own]
            if first:  # the actions, and the keys of no layer, counted
                subs += [(f"{base}/action/*", self._on_action),
                         (f"{base}/*/cursor", self._on_other)]
            for k, callback in subs:
                self._subs.append(session.declare_subscriber(k, callback))
            if first:
                self._subs.append(session.liveliness().declare_subscriber(
                    f"{base}/{wire.INPUTS}/*", self._on_liveliness, history=True))
        self.description = f"Zenoh {self.keys[0]}" + (
            f" (+{len(self.keys) - 1})" if len(self.keys) > 1 else "")

    # -- Zenoh's thread ----------------------------------------------------------------

    def _bad(self, kind: str, detail: str) -> None:
        text = f"{self._wire.BAD_KINDS[kind]} ({detail})"
        self.stats[kind] += 1
        self.stats["skipped"] += 1
        self.stats["last_error"] = text
        self.first.setdefault(kind, text)

    def _on_cursor(self, sample) -> None:
        try:
            cursor = self._wire.cursor_of(sample.payload.to_bytes())
        except self._wire.BadSample as exc:
            return self._bad(exc.kind, f"{exc.detail} on {sample.key_expr}")
        self.stats["samples"] += 1
        self.stats["reports"] += 1
        seq = self._slot[0] + 1 if self._slot is not None else 1
        self._slot = (seq, cursor)  # one reference swapped whole: the loop takes the newest
        return None

    def _on_action(self, sample) -> None:
        name = str(sample.key_expr).rpartition("/")[2]
        if name not in self._actions_known:
            return self._bad("action", f"{name!r} on {sample.key_expr}")
        self.stats["reports"] += 1
        self._actions.append(name)
        return None

    def _on_other(self, sample) -> None:
        key = str(sample.key_expr)
        if key not in self.host.claimed:
            self._bad("unknown", f"{key}: no layer of this run is called "
                                 f"{key.split('/')[-2]!r}")

    def _on_liveliness(self, sample) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.DELETE:
            self.stats["lost"] += 1
            self._lost.append(str(sample.key_expr).rpartition("/")[2])

    # -- the loop's side ---------------------------------------------------------------

    def poll(self, now_s: float) -> InputState:
        if self.host is None:
            raise InputError(f"{self.description}: polled after close()")
        actions: tuple[str, ...] = ()
        while self._actions:
            actions = (*actions, self._actions.popleft())
        if self.estops.pressed:
            actions = (*actions, "estop")
        if len(self.first) > len(self._reported):
            self._report()
        while self._lost:
            zid = self._lost.popleft()
            self.say(f"{self.description}: the input host {zid[:8]} went away (its session "
                     "closed or its link dropped); the cursor stays where it was")
        slot, goal = self._slot, self.target
        if slot is not None and slot[0] != self._seen:
            self._seen, self._sample_s = slot[0], now_s
            goal = mapping.clamp(np.array(slot[1]), self.settings)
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

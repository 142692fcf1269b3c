"""``osc[:[HOST:]PORT]``: Open Sound Control over UDP from a touch surface, a sequencer or
any OSC client; default 127.0.0.1:9000.

The address space and its rules are `driver.input.sources._osc`'s (and docs/osc.md):
``/spatialkey/cursor fff`` and ``/spatialkey/<layer>/cursor fff``, one fader per axis
``/spatialkey/axis/x f`` (0..1 across the box), ``/spatialkey/action/<name>`` and
``/spatialkey/estop``. Several ``--input osc`` of one run (one per layer) share one
socket. The cursor slews to where it is sent at most ``speed_box_per_s`` box widths a
second (2 unless ``[input.osc]`` says), clamped to the box; a sender that goes quiet
leaves it where it is. ``[input.osc] allow = ["ADDR", ...]`` drops datagrams from any
other sender. OSC over UDP has no authentication: it listens on loopback unless a host is
given.
"""

from __future__ import annotations

import ipaddress
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from driver.errors import InputError, ProfileError
from driver.input import mapping
from driver.input.base import InputSource, InputState
from driver.input.config import InputConfig
from driver.input.sources import _osc

SPEC = "osc[:[HOST:]PORT]"
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 9000
_TABLE_KEYS = ("allow", "speed_box_per_s")


def make(arg: str, config: InputConfig, clock: Callable[[], float], backend) -> InputSource:
    host, port = parse_address(arg)
    allow, speed = _table(config.tables.get("osc", {}), config.path)
    settings = config.settings_for("osc")
    settings = replace(settings, mode="rate",
                       speed_box_per_s=settings.speed_box_per_s if speed is None else speed)
    return OscSource(settings, clock, host, port, allow, config.layers)


def split_address(arg: str) -> tuple[str, str]:
    """``PORT``, ``HOST:PORT`` or ``[V6HOST]:PORT`` → (host, the port's text); no host is
    DEFAULT_HOST (loopback). Also `driver.osc_out`'s."""
    host, sep, port_text = arg.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    return host.removeprefix("[").removesuffix("]") or DEFAULT_HOST, port_text


def parse_address(arg: str) -> tuple[str, int]:
    """``""``, ``PORT``, ``HOST:PORT`` or ``[V6HOST]:PORT`` → (host, port)."""
    host, port_text = split_address(arg)
    if not port_text:
        port = DEFAULT_PORT
    elif port_text.isdigit() and int(port_text) < 65536:
        port = int(port_text)
    else:
        raise InputError(f"osc:{arg}: give a UDP port (osc:9000) or HOST:PORT "
                         "(osc:0.0.0.0:9000)")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if host != "localhost":
            raise InputError(f"osc:{arg}: {host!r} is no IP address; give this machine's "
                             "address to listen on (127.0.0.1, 0.0.0.0, ::1)") from None
    return host, port


def _table(table: Mapping[str, Any], path: str | None) -> tuple[tuple[str, ...] | None,
                                                                float | None]:
    """[input.osc]'s allow list and speed, checked."""
    for key in table:
        if key not in _TABLE_KEYS:
            raise ProfileError(f"unknown key {key!r}; known keys: {', '.join(_TABLE_KEYS)}",
                               path=path, key=f"input.osc.{key}")
    allow = table.get("allow")
    if allow is not None:
        if not isinstance(allow, list) or not all(isinstance(a, str) for a in allow):
            raise ProfileError(f"expected a list of IP addresses like [\"127.0.0.1\"], got "
                               f"{allow!r}", path=path, key="input.osc.allow")
        for a in allow:
            try:
                _osc._normal(a)
            except ValueError:
                raise ProfileError(f"{a!r} is no IP address (a sender's address, such as "
                                   "192.168.1.20; no names, no ranges)", path=path,
                                   key="input.osc.allow") from None
        allow = tuple(allow)
    speed = table.get("speed_box_per_s")
    if speed is not None:
        if (not isinstance(speed, int | float) or isinstance(speed, bool)
                or not 0 < speed <= 100):
            raise ProfileError(f"expected a number above 0, at most 100, got {speed!r}",
                               path=path, key="input.osc.speed_box_per_s")
        speed = float(speed)
    return allow, speed


def _say(text: str) -> None:
    from driver import signals

    signals.printed(text, file=sys.stderr)


class OscSource(InputSource):
    """A layer's (or several layers') cursor from OSC; the socket is the receiver's."""

    kind = "osc"
    estop = _osc.ESTOP

    def __init__(self, settings: mapping.MapSettings, clock: Callable[[], float], host: str,
                 port: int, allow: Iterable[str] | None = None, layers: Iterable[str] = (),
                 say: Callable[[str], None] = _say):
        super().__init__(settings, clock)
        self._receiver: _osc.OscReceiver | None = _osc.receiver(host, port, allow)
        self._inbox = self._receiver.attach(layers, settings.lo, settings.hi)
        self.port = self._receiver.port
        self.where = f"udp {host}:{self.port}"
        self.description = f"OSC on {self.where}"
        self.stats = self._receiver.stats  # the socket's: shared by its layers
        self.target = self.state.cursor
        self._estops = self._receiver._estops
        self.say = say

    def poll(self, now_s: float) -> InputState:
        receiver = self._receiver
        if receiver is None:
            raise InputError(f"{self.description}: polled after close()")
        target, actions, estops = receiver.collect(self._inbox)
        if estops != self._estops:
            self._estops = estops
            actions = (*actions, "estop")
        if len(receiver.first) > len(receiver.reported):
            self._report(receiver)
        goal = self.target
        if target is not None:
            goal = mapping.clamp(np.array([goal[i] if v is None else v
                                           for i, v in enumerate(target)]), self.settings)
        return self._slew(now_s, goal, actions)

    def _report(self, receiver: _osc.OscReceiver) -> None:
        """Each kind of bad input once, the first time it comes."""
        for kind, text in list(receiver.first.items()):
            if kind not in receiver.reported:
                receiver.reported.add(kind)
                self.say(f"osc {self.where}: dropped {text}; more are counted, not shown")

    def close(self) -> None:
        receiver, self._receiver = self._receiver, None
        if receiver is None:
            return
        _osc.release(receiver)
        if receiver.users == 0 and receiver.stats["skipped"]:
            kinds = ", ".join(f"{receiver.stats[k]} {k}" for k in _osc.PROBLEMS
                              if receiver.stats[k])
            self.say(f"osc {self.where}: {receiver.stats['reports']} message(s) taken, "
                     f"{receiver.stats['skipped']} dropped ({kinds})")

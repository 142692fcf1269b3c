"""The simulator's control channel: JSON Lines over a Unix stream socket.

``sim serve --control SOCKET`` listens at SOCKET. A request is one JSON object
per line, ``{"op": OP, ...}``; the reply is one line, ``{"ok": true,
"result": ...}`` or ``{"ok": false, "error": "..."}``. Several requests may
follow each other on one connection, and several clients may be connected at
once; requests are answered in the order they arrive.

| op | arguments | result |
| --- | --- | --- |
| ``move`` | ``id``, ``ticks`` (present-position ticks) or ``deg`` (from the middle of the turn) | ``{"present_position": int}`` |
| ``inject`` | ``fault``, optional ``id`` (none: every servo), the fault's parameters | ``null`` |
| ``clear`` | optional ``id`` (none: every servo) | ``null`` |
| ``peek`` | ``id``, ``field`` (snake_case control-table name) | int |
| ``poke`` | ``id``, ``field``, ``value`` | ``null`` |
| ``state`` | — | ``{"buses": {NAME: {"protocol", "baudrate", "port", "servos": [...]}}}`` |
| ``stats`` | — | ``{"buses": {NAME: SimulatedBus.stats()}}``: packets, bytes, wire time, lateness |

Every op takes an optional ``bus``. Without it an id is looked up on every
bus; it must be on exactly one. `inject` and `clear` without ``id`` or
``bus`` act on every servo of every bus.

The socket belongs to the ``sim serve`` process, which owns one `SimulatedBus`
child per bus (so the buses of a rig are served in parallel, as `RigBus`
works them). Each request is executed by its bus's `BusServer.control`,
inside that child's serve loop and between wire transactions, over the same
pipe `SimulatedBus`'s own methods use: one dispatch, two transports. This is
written on the standard library's `socket` and `select` because what it
needs is a dozen lines of framing around that dispatch.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import socket
import stat
from collections.abc import Mapping

from sim.bus import SimulatedBus

MAX_LINE_BYTES = 1 << 20
_SEND_TIMEOUT_S = 2.0  # a client that stops reading its replies is dropped after this
_ARGS = {  # op: (required, optional) arguments besides "op" and "bus"
    "move": ({"id"}, {"ticks", "deg"}),
    "inject": ({"fault"}, {"id"}),  # and the fault's own parameters
    "clear": (set(), {"id"}),
    "plug": (set(), {"slot"}),
    "unplug": (set(), {"slot"}),
    "peek": ({"id", "field"}, set()),
    "poke": ({"id", "field", "value"}, set()),
    "state": (set(), set()),
    "stats": (set(), set()),
}
OPS = tuple(sorted(_ARGS))


class ControlError(ValueError):
    """A request that cannot be carried out; the message is the reply's ``error``."""


def handle(buses: Mapping[str, SimulatedBus], request) -> object:
    """Carry out one request on `buses` (name → running bus); the result, or ControlError."""
    if not isinstance(request, dict):
        raise ControlError('a request is one JSON object per line, e.g. {"op": "state"}')
    req = dict(request)
    op = req.pop("op", None)
    if op not in _ARGS:
        raise ControlError(f"unknown op {op!r}; use one of {', '.join(OPS)}")
    bus_name = req.pop("bus", None)
    required, optional = _ARGS[op]
    missing = required - set(req)
    if missing:
        raise ControlError(f"op {op!r} needs {', '.join(sorted(missing))}")
    if op != "inject":
        extra = set(req) - required - optional
        if extra:
            raise ControlError(f"op {op!r} takes {', '.join(sorted(required | optional | {'bus'}))}"
                               f"; got {', '.join(sorted(extra))}")
    servo_id = req.pop("id", None)
    if servo_id is not None and (not isinstance(servo_id, int) or isinstance(servo_id, bool)):
        raise ControlError(f"servo id must be an integer, got {servo_id!r}")
    if op == "state":
        return {"buses": {name: _bus_state(bus) for name, bus in _pick(buses, bus_name).items()}}
    if op == "stats":
        return {"buses": {name: bus.stats() for name, bus in _pick(buses, bus_name).items()}}
    if op in ("plug", "unplug"):
        slot = req.get("slot")
        if slot is not None and (not isinstance(slot, int) or isinstance(slot, bool)):
            raise ControlError(f"slot must be an integer, got {slot!r}")
        chosen = _pick(buses, bus_name)
        if slot is not None and len(chosen) > 1:
            raise ControlError(f"slot {slot} of which bus? name it ({', '.join(chosen)})")
        try:
            for bus in chosen.values():
                (bus.plug if op == "plug" else bus.unplug)(slot)
        except ValueError as exc:
            raise ControlError(str(exc)) from None
        return None
    if servo_id is None and op in ("inject", "clear"):
        targets = list(_pick(buses, bus_name).values())
    else:
        targets = [_locate(buses, bus_name, servo_id)]
    try:
        if op == "move":
            if ("ticks" in req) == ("deg" in req):
                raise ControlError("op 'move' needs ticks or deg (one of them)")
            if "ticks" in req:
                present = targets[0].move(servo_id, _number(req, "ticks", int))
            else:
                present = targets[0].move(servo_id, angle_deg=_number(req, "deg", float))
            return {"present_position": present}
        if op == "inject":
            fault = req.pop("fault")
            for bus in targets:
                bus.inject(fault, servo_id, **req)
            return None
        if op == "clear":
            for bus in targets:
                bus.clear_faults(servo_id)
            return None
        if op == "peek":
            return targets[0].peek(servo_id, str(req["field"]))
        targets[0].poke(servo_id, str(req["field"]), _number(req, "value", int))
        return None
    except (KeyError, ValueError, TypeError) as exc:
        if isinstance(exc, ControlError):
            raise
        raise ControlError(exc.args[0] if exc.args else str(exc)) from None


def _number(req: dict, key: str, kind: type):
    value = req[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            kind is int and value != int(value)):
        raise ControlError(f"{key} must be {'an integer' if kind is int else 'a number'}, "
                           f"got {value!r}")
    return kind(value)


def _pick(buses: Mapping[str, SimulatedBus], name: str | None) -> dict[str, SimulatedBus]:
    if name is None:
        return dict(buses)
    if name not in buses:
        raise ControlError(f"no bus {name!r}; this simulator serves {_names(buses)}")
    return {name: buses[name]}


def _locate(buses: Mapping[str, SimulatedBus], name: str | None, servo_id: int) -> SimulatedBus:
    """The one bus that has `servo_id` (asked of the buses: ID writes renumber servos)."""
    if name is not None or len(buses) == 1:
        return next(iter(_pick(buses, name).values()))
    ids = {n: bus.ids() for n, bus in buses.items()}
    holders = [n for n, found in ids.items() if servo_id in found]
    if not holders:
        listing = "; ".join(f"bus {n!r}: {', '.join(map(str, sorted(set(i))))}"
                            for n, i in ids.items())
        raise ControlError(f"no servo with id {servo_id} on any bus ({listing})")
    if len(holders) > 1:
        raise ControlError(f"servo id {servo_id} is on buses {_names(holders)}; say which "
                           f'with "bus" (on the command line: {holders[0]}:{servo_id})')
    return buses[holders[0]]


def _names(names) -> str:
    return ", ".join(repr(n) for n in names)


def _bus_state(bus: SimulatedBus) -> dict:
    return {"protocol": bus.protocol, "baudrate": bus.baudrate, "port": bus.port,
            "servos": bus.state()}


class ControlSocket:
    """The listening socket and its clients; `serve_ready` is called from the owner's loop
    with what `select` found readable among `fds()`."""

    def __init__(self, path: str | os.PathLike, buses: Mapping[str, SimulatedBus]):
        self.path = os.fspath(path)
        self.buses = buses
        _clear_stale(self.path)
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._listener.bind(self.path)
        except OSError as exc:
            self._listener.close()
            raise OSError(f"control socket {self.path}: cannot listen there ({exc.strerror or exc}); "
                          "choose a path in a writable directory, at most ~100 characters"
                          ) from None
        self._listener.listen(16)
        self._listener.setblocking(False)
        self._clients: dict[socket.socket, bytearray] = {}

    def fds(self) -> list[socket.socket]:
        return [self._listener, *self._clients]

    def poll(self, timeout_s: float) -> None:
        """Wait up to `timeout_s` for requests and answer them."""
        self.serve_ready(select.select(self.fds(), [], [], timeout_s)[0])

    def serve_ready(self, readable) -> None:
        for sock in readable:
            if sock is self._listener:
                with contextlib.suppress(BlockingIOError, InterruptedError):
                    client, _ = self._listener.accept()
                    client.settimeout(_SEND_TIMEOUT_S)
                    self._clients[client] = bytearray()
            elif sock in self._clients:
                self._read(sock)

    def _read(self, client: socket.socket) -> None:
        try:
            chunk = client.recv(65536)
        except OSError:
            chunk = b""
        if not chunk:
            self._drop(client)
            return
        buf = self._clients[client]
        buf += chunk
        while b"\n" in buf:
            line, _, rest = bytes(buf).partition(b"\n")
            buf[:] = rest
            if line.strip() and not self._answer(client, line):
                return
        if len(buf) > MAX_LINE_BYTES:
            self._send(client, {"ok": False, "error": f"request longer than {MAX_LINE_BYTES} "
                                                      "bytes without a newline"})
            self._drop(client)

    def _answer(self, client: socket.socket, line: bytes) -> bool:
        try:
            reply = {"ok": True, "result": handle(self.buses, json.loads(line))}
        except json.JSONDecodeError as exc:
            reply = {"ok": False, "error": f"a request is one JSON object per line: {exc}"}
        except ControlError as exc:
            reply = {"ok": False, "error": str(exc)}
        except (RuntimeError, OSError) as exc:  # a bus process stopped or hung: say so, serve on
            reply = {"ok": False, "error": str(exc)}
        return self._send(client, reply)

    def _send(self, client: socket.socket, reply: dict) -> bool:
        try:
            client.sendall((json.dumps(reply) + "\n").encode())
            return True
        except OSError:  # gone, or not reading its replies
            self._drop(client)
            return False

    def _drop(self, client: socket.socket) -> None:
        self._clients.pop(client, None)
        client.close()

    def close(self) -> None:
        """Disconnect every client and remove the socket file (idempotent)."""
        for client in list(self._clients):
            self._drop(client)
        if self._listener.fileno() >= 0:
            self._listener.close()
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)

    def __enter__(self) -> ControlSocket:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _clear_stale(path: str) -> None:
    """Remove a socket file left by a simulator that died; refuse anything else."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(mode):
        raise OSError(f"control socket {path}: a file that is not a socket is there; "
                      "remove it or choose another path")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(path)
    except OSError:
        os.unlink(path)  # nobody listens: left behind
    else:
        raise OSError(f"control socket {path}: another simulator is listening there; "
                      "stop it or choose another path")
    finally:
        probe.close()

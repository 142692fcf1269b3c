"""`SimControl`: the client of a simulator's control socket (``sim serve --control SOCKET``).

What a person does to the simulated figure, from the driver's side: turn a
horn by hand, inject a fault, read or set a register, list every servo. The
driver never imports `sim`; this speaks the socket's JSON Lines protocol
(one request object per line, one ``{"ok": ..., "result" | "error": ...}``
reply per line; see ``sim/control.py`` for the table of operations).

Errors: a socket that cannot be reached, or that stops answering, is a
`PortError` naming SOCKET; a request the simulator refuses (unknown servo id,
field or fault, an ambiguous id) is a `SimControlError` (a `BusError` and a
`ValueError`) carrying the simulator's message, which names the bus and
servo id.
"""

from __future__ import annotations

import json
import os
import socket
import threading

from driver.errors import BusError, PortError


class SimControlError(BusError, ValueError):
    """The simulator refused a control request; the message says why."""


class SimControl:
    """One connection to the control socket; safe to share between threads (requests
    take turns)."""

    def __init__(self, socket_path: str | os.PathLike, timeout_s: float = 5.0):
        self.path = os.fspath(socket_path)
        self.timeout_s = timeout_s
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout_s)
        try:
            self._sock.connect(self.path)
        except OSError as exc:
            self._sock.close()
            raise PortError(f"simulator control socket {self.path}: cannot connect "
                            f"({exc.strerror or exc}); start the simulator with "
                            f"`spatialkey sim serve ... --control {self.path}`") from None
        self._pending = b""
        self._lock = threading.Lock()  # one request and its reply at a time per connection

    def __enter__(self) -> SimControl:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._sock.close()

    # --- operations -------------------------------------------------------------------------
    def move(self, servo_id: int, position_ticks: int, *, bus: str | None = None) -> int:
        """Turn the horn by hand to `position_ticks` (free with torque off; against the
        motor, which holds on until `clear`, with torque on). Returns the present position."""
        return self.request("move", id=servo_id, ticks=int(position_ticks),
                            bus=bus)["present_position"]

    def move_deg(self, servo_id: int, angle_deg: float, *, bus: str | None = None) -> int:
        """`move` to `angle_deg` from the middle of the encoder's turn (2048 of 4096 ticks)."""
        return self.request("move", id=servo_id, deg=float(angle_deg), bus=bus)["present_position"]

    def inject(self, fault: str, servo_id: int | None = None, *, bus: str | None = None,
               **params) -> None:
        self.request("inject", fault=fault, id=servo_id, bus=bus, **params)

    def clear(self, servo_id: int | None = None, *, bus: str | None = None) -> None:
        self.request("clear", id=servo_id, bus=bus)

    def plug(self, slot: int | None = None, *, bus: str | None = None) -> None:
        """Plug in the servo in bus order `slot` (1-based; None: all): it powers up."""
        self.request("plug", slot=slot, bus=bus)

    def unplug(self, slot: int | None = None, *, bus: str | None = None) -> None:
        self.request("unplug", slot=slot, bus=bus)

    def peek(self, servo_id: int, field: str, *, bus: str | None = None) -> int:
        return self.request("peek", id=servo_id, field=field, bus=bus)

    def poke(self, servo_id: int, field: str, value: int, *, bus: str | None = None) -> None:
        self.request("poke", id=servo_id, field=field, value=int(value), bus=bus)

    def state(self) -> dict:
        """``{"buses": {NAME: {"protocol", "baudrate", "port", "servos": [{...}, ...]}}}``."""
        return self.request("state")

    # --- the wire ---------------------------------------------------------------------------
    def request(self, op: str, **args):
        """One round trip; arguments that are None are left out."""
        body = {"op": op, **{k: v for k, v in args.items() if v is not None}}
        with self._lock:
            return self._round_trip(op, body)

    def _round_trip(self, op: str, body: dict):
        try:
            self._sock.sendall((json.dumps(body) + "\n").encode())
            while b"\n" not in self._pending:
                chunk = self._sock.recv(65536)
                if not chunk:
                    raise PortError(f"simulator control socket {self.path}: the simulator "
                                    "closed the connection (did it stop?)")
                self._pending += chunk
        except TimeoutError:
            raise PortError(f"simulator control socket {self.path}: no reply to {op!r} "
                            f"within {self.timeout_s:g} s") from None
        except OSError as exc:
            if isinstance(exc, PortError):
                raise
            raise PortError(f"simulator control socket {self.path}: {exc.strerror or exc}"
                            ) from None
        line, self._pending = self._pending.split(b"\n", 1)
        reply = json.loads(line)
        if not reply.get("ok"):
            raise SimControlError(reply.get("error", f"the simulator refused {op!r}"))
        return reply.get("result")

"""The project's error tree for everything that touches a rig.

One root, `RigError`. Each class also derives from the stdlib type a caller
would naturally catch (python-can style), so ``except ValueError`` still works
for a malformed profile and ``except TimeoutError`` for a silent servo.
Messages name the file, key path, port or servo id, and say what to do.
"""

from __future__ import annotations

from driver.events import EVENTS, OFFENDING


class RigError(Exception):
    """Root of every error raised by `driver`."""


class ProfileError(RigError, ValueError):
    """A rig profile is malformed. Carries the file and the dotted key path."""

    def __init__(self, message: str, *, path: str | None = None, key: str | None = None):
        self.path = path
        self.key = key
        where = ", ".join(p for p in (path, f"key {key!r}" if key else None) if p)
        super().__init__(f"{where}: {message}" if where else message)


class InputError(RigError, ValueError):
    """An input device, descriptor, report or cursor script is unusable."""


class ExportRefused(RigError, ValueError):
    """A show or profile an exported player cannot run (too big for the board, a feature
    the player lacks); the message says why and what to do."""


class HostsError(RigError, ValueError):
    """A Zenoh config is unusable, or a session cannot open: names the file and what to do."""


class BusError(RigError, OSError):
    """Communication with a bus or one servo on it failed."""

    def __init__(self, message: str, *, bus: str | None = None, servo_id: int | None = None):
        self.bus = bus
        self.servo_id = servo_id
        where = " ".join(
            p for p in (f"bus {bus!r}" if bus else None,
                        f"servo {servo_id}" if servo_id is not None else None) if p
        )
        super().__init__(f"{where}: {message}" if where else message)


class PortError(BusError):
    """The serial port is missing, busy, or vanished."""


class ServoTimeoutError(BusError, TimeoutError):
    """A servo did not answer within the retry budget."""


class OutOfTimeError(ServoTimeoutError):
    """A request not tried (again): the time allowed for it (a running loop's stall budget)
    would have run out first. `tries` were made before."""

    def __init__(self, message: str, *, bus: str | None = None, servo_id: int | None = None,
                 tries: int = 0):
        self.tries = tries
        super().__init__(message, bus=bus, servo_id=servo_id)


class ServoFaultError(BusError):
    """A servo reports a latched hardware error. `status_bits` holds the raw bits."""

    def __init__(self, message: str, *, bus: str | None = None, servo_id: int | None = None,
                 status_bits: int = 0, names: tuple[str, ...] = ()):
        self.status_bits = status_bits
        self.names = names
        super().__init__(message, bus=bus, servo_id=servo_id)


class SafetyStop(RigError):
    """The live loop stopped for safety (stall, fault, e-stop). `reason` says which: one
    of `driver.events.EVENTS`, each explained there. `servos`: the servos (names) the stop
    is about, which the stop switches off whatever the policy (`driver.events.OFFENDING`)."""

    def __init__(self, reason: str, message: str, servos: tuple[str, ...] = ()):
        if reason not in EVENTS:
            raise ValueError(f"unknown stop event {reason!r}; add it to driver.events "
                             f"(known: {', '.join(EVENTS)})")
        if servos and reason not in OFFENDING:
            raise ValueError(f"a {reason!r} stop names no servos to switch off; only "
                             f"{', '.join(OFFENDING)} do")
        self.reason = reason
        self.servos = tuple(servos)
        super().__init__(message)

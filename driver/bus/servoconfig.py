"""What a servo must hold for the profile's goals to mean what the profile thinks.

The profile says where each servo may go in ticks and at which speed; the servo
itself decides what a goal means: its operating mode, its own position limits,
its Homing Offset and reverse bit (which shift and mirror every angle), whether it
has any torque to give, which faults cut that torque, and whether it answers at
all. `review` turns one servo's registers (as read, one block per servo) into
`Finding`s:

- REFUSE: goals would not mean what the profile thinks, or the servo would not
  protect itself; `ServoBus.connect` refuses to start (nothing moves, torque is
  never turned on) and names every such register of every servo at once, with
  `spatialkey configure PROFILE` as the fix.
- WARN: the figure runs, but not as well as it could (a servo-side speed cap
  below the profile's, an unprotected overheating); printed at connect.
- WIDE: a WARN said once per bus, naming every such servo: the servo's own position
  limits are wider than the profile's range. They are its last guard against a goal
  corrupted on the wire that passed the checksum, so `configure` sets them to exactly
  that range.
- CHANGE: fine as it is, but `configure` sets it to the profile's value anyway
  (Return Delay Time 0).

Each finding carries the value `configure` writes. The table of what refuses and
what warns is tabled in docs/safety.md. Pure functions, no I/O: the bus
backends read and write, this module only judges.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from driver.errors import BusError
from driver.protocols import get_protocol
from driver.protocols.review import (
    CHANGE,
    REFUSE,
    WARN,
    WIDE,
    Finding,
    Review,
    changes,
    label,
)

__all__ = ["CHANGE", "REFUSE", "WARN", "WIDE", "Finding", "ServoConfigError",
           "ServoConfigWarning", "ServoReport", "changes", "configure_command", "label",
           "review", "wide_limits_warning"]

@dataclass(frozen=True)
class ServoReport:
    """The findings of one servo, for a message naming bus, id and name."""

    bus: str
    servo_id: int
    name: str
    findings: tuple[Finding, ...]
    torque_on: bool = False  # found with torque on (left so by an earlier run or tool)

    def line(self, severity: str) -> str:
        chosen = [str(f) for f in self.findings if f.severity == severity]
        torque = " (its torque was already on before this start, and is left so)" if (
            self.torque_on and severity == REFUSE) else ""
        return (f"bus {self.bus!r} servo {self.servo_id} ({self.name}): {'; '.join(chosen)}"
                f"{torque}")


def configure_command(profile: str = "PROFILE") -> str:
    return f"spatialkey configure {profile}"


class ServoConfigError(BusError):
    """Servos hold settings that make goals mean something other than the profile says
    (or leave them unprotected); nothing was moved and torque was not turned on.
    `reports` lists every such servo with its findings, across every bus."""

    def __init__(self, reports: Sequence[ServoReport], profile: str = "PROFILE"):
        self.reports = tuple(reports)
        self.profile = profile
        lines = [r.line(REFUSE) for r in self.reports]
        count = len(lines)
        super().__init__(
            f"refusing to start: {count} servo{'s' if count > 1 else ''} "
            f"{'are' if count > 1 else 'is'} not set up the way the profile needs; nothing "
            "was moved and torque was not turned on.\n  " + "\n  ".join(lines)
            + f"\nFix: run `{configure_command(profile)}`: it shows every register it would "
            "change and asks before writing them (with torque off)")
        first = self.reports[0]
        self.bus, self.servo_id = first.bus, first.servo_id

    @classmethod
    def merged(cls, errors: Sequence[ServoConfigError], profile: str) -> ServoConfigError:
        return cls([r for e in errors for r in e.reports], profile)


def wide_limits_warning(protocol: str, bus: str, wide: Sequence[tuple[int, str, tuple[int, int],
                                                                      tuple[int, int]]],
                        address: Mapping[str, int], profile: str = "PROFILE") -> str:
    """The one warning for every servo of a bus whose own position limits are wider than
    the profile's range: `wide` holds (id, name, its limits as read, the profile's)."""
    low, high = get_protocol(protocol).limit_registers
    names = f"{label(low).split()[0]}/{label(high)}"  # "Min/Max Position Limit"
    servos = ", ".join(f"{i} ({name}) {lo}..{hi} for {want_lo}..{want_hi}"
                       for i, name, (lo, hi), (want_lo, want_hi) in wide)
    many = len(wide) > 1
    return (f"bus {bus!r}: {len(wide)} servo{'s' if many else ''} hold{'' if many else 's'} "
            f"{'their' if many else 'its'} own {names} (registers {address[low]}, "
            f"{address[high]}) wider than the profile's range, in ticks: {servos}; a servo's own "
            "limits are its last guard against a goal corrupted on the wire past the checksum. "
            f"`{configure_command(profile)}` sets them to the profile's range")


class ServoConfigWarning(UserWarning):
    """A servo setting that lets the figure run, but not as the profile intends."""


def review(protocol: str, servo, limits: tuple[int, int], values: Mapping[str, int] | None,
           address: Mapping[str, int]) -> list[Finding]:
    """The findings for one servo (a `profile.ServoSpec`) whose goals must stay within
    `limits` (ticks), from its registers `values` (None: it answered PING but not a
    READ). `address` gives each register's address, for the messages."""
    if values is None:
        name, level = get_protocol(protocol).status_level
        return [Finding(name, address[name], None, "unreadable (the servo answers PING, not "
                        "READ)", f"{level} (a reply to every instruction)", REFUSE, level,
                        "a status level of 0 does that, and configure can write it unanswered")]
    return get_protocol(protocol).review(Review(servo, limits, values, address))

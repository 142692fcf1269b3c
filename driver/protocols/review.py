"""Judging a servo's own settings against the profile: the shapes every protocol unit's
`settings.review` fills in, and what `configure` does with them.

A unit's ``review(r: Review) -> list[Finding]`` turns one servo's registers (as read,
one block per servo) into `Finding`s, each with the value `configure` writes:

- REFUSE: goals would not mean what the profile thinks, or the servo would not
  protect itself; connect refuses to start (nothing moves, torque is never turned on)
  and names every such register of every servo at once, with `spatialkey configure
  PROFILE` as the fix.
- WARN: the figure runs, but not as well as it could (a servo-side speed cap below the
  profile's, an unprotected overheating); printed at connect.
- WIDE: a WARN said once per bus, naming every such servo: the servo's own position
  limits are wider than the profile's range (its last guard against a goal corrupted
  on the wire that passed the checksum); `configure` sets them to exactly that range.
- CHANGE: fine as it is, but `configure` sets it anyway (Return Delay Time 0).

Pure functions, no I/O: the bus backends read and write, the units only judge. The
table of what refuses and what warns is in docs/safety.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

REFUSE = "refuse"
WARN = "warn"
WIDE = "wide"
CHANGE = "change"

# Hardware error bits of Dynamixel Shutdown / Hardware Error Status and Feetech
# Unloading Condition / Status alike (see ControlTable.fault_bits).
OVERLOAD = 0x20
OVERHEATING = 0x04

_LABELS = {"pwm_limit": "PWM Limit", "max_torque_limit": "Max Torque",
           "cw_angle_limit": "CW Angle Limit", "ccw_angle_limit": "CCW Angle Limit"}


def label(register: str) -> str:
    """A control-table name as the vendor's manual writes it."""
    return _LABELS.get(register, register.replace("_", " ").title())


@dataclass(frozen=True)
class Finding:
    register: str  # control-table name
    address: int
    value: int | None  # as read; None when the servo would not answer a read
    found: str  # the value in words ("1 (velocity control)")
    needs: str  # what the profile needs, in words
    severity: str  # REFUSE | WARN | WIDE | CHANGE
    target: int  # what `configure` writes
    why: str = ""  # what the value does to the figure

    @property
    def label(self) -> str:
        return label(self.register)

    def __str__(self) -> str:
        why = f": {self.why}" if self.why else ""
        return f"{self.label} (register {self.address}) is {self.found}, needs {self.needs}{why}"


class Review:
    """One servo's registers and what the profile expects of them."""

    def __init__(self, servo, limits, values, address):
        self.servo, self.limits, self.values, self.address = servo, limits, values, address
        self.findings: list[Finding] = []

    def __getitem__(self, name: str) -> int:
        return self.values[name]

    def add(self, name: str, found: str, needs: str, severity: str, target: int,
            why: str = "") -> None:
        self.findings.append(Finding(name, self.address[name], self.values[name], found, needs,
                                     severity, target, why))

    def mode(self, name: str, modes: Mapping[int, str], wanted: int, why: Mapping[int, str]):
        mode = self[name]
        if mode != wanted:
            self.add(name, f"{mode} ({modes.get(mode, 'unknown mode')})",
                     f"{wanted} ({modes[wanted]})", REFUSE, wanted,
                     why.get(mode, "goals would not be positions"))

    def level(self, name: str, wanted: int, found: str) -> None:
        if self[name] != wanted:
            self.add(name, found, f"{wanted} (a reply to every instruction)", REFUSE, wanted,
                     "writes such as torque on would go unconfirmed")

    def position_limits(self, low_name: str, high_name: str, multi_turn: bool = False,
                        special: str = "", special_why: str = "") -> None:
        """The servo's own limits must contain the profile's range, and should be exactly
        it (WIDE when wider): the servo then refuses a goal past the profile's limits that
        got corrupted on the wire; configure sets them to exactly that range.
        `multi_turn`: both limits 0 (Feetech), which means no limits at all. `special`:
        the pair means a mode that is not position control (Protocol 1.0 and SCS: both 0
        is wheel mode), named in the findings with `special_why`."""
        low, high = self.limits
        for name, tick, ok in ((high_name, high, self[high_name] >= high),
                               (low_name, low, self[low_name] <= low)):
            if self[name] == tick:
                continue
            angle = round(self.servo.ticks_to_angle(tick), 1)
            bound = "at least" if name == high_name else "at most"
            if special:
                why = special_why
                ok = False
            elif ok:
                why = "wider than the profile's range"
            elif multi_turn:
                why = "positions count whole turns and no limit applies"
            else:
                why = "the servo refuses goals past it, so the joint would stop short"
            note = f" ({special})" if special else (
                " (both angle limits 0: multi-turn)" if multi_turn else "")
            found = f"{self[name]}{note}"
            self.add(name, found if name == high_name else str(self[name]),
                     f"{bound} {tick} (the profile's {angle:g} deg)", WIDE if ok else REFUSE,
                     tick, why)

    def homing_offset(self) -> None:
        offset, wanted = self["homing_offset"], self.servo.homing_offset
        if offset != wanted:
            shift = (offset - wanted) / self.servo.ticks_per_deg
            self.add("homing_offset", str(offset), f"{wanted} (the profile's homing_offset)", REFUSE,
                     wanted, f"every angle would be {shift:+.1f} deg off")

    def protection(self, name: str) -> None:
        bits = self[name]
        wanted = bits | OVERLOAD | OVERHEATING
        if not bits & OVERLOAD:
            self.add(name, f"{bits:#04x} (no overload bit)", f"the overload bit {OVERLOAD:#04x} "
                     "set", REFUSE, wanted, "a blocked horn would push at full torque until the "
                     "motor burns, instead of cutting its torque")
        elif not bits & OVERHEATING:
            self.add(name, f"{bits:#04x} (no overheating bit)", f"the overheating bit "
                     f"{OVERHEATING:#04x} set", WARN, wanted,
                     "an overheating servo would keep its torque on")

    def speed_cap(self, name: str, speed_dps: float, found: str) -> None:
        wanted = self.servo.max_speed_dps
        if 0 < speed_dps < wanted:
            self.add(name, found, f"0 (no cap) or at least the profile's max_speed_dps "
                     f"{wanted:g}", WARN, 0, f"it caps the servo at {speed_dps:.0f} deg/s, so it "
                     "would lag its goals")

    def return_delay(self) -> None:
        if self["return_delay_time"]:
            self.add("return_delay_time", f"{self['return_delay_time']} "
                     f"({2 * self['return_delay_time']} us)", "0", CHANGE, 0)


def changes(findings: Sequence[Finding]) -> dict[str, tuple[int | None, int]]:
    """{register: (old, new)} that `configure` writes for these findings, in order."""
    return {f.register: (f.value, f.target) for f in findings if f.value != f.target}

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

REFUSE = "refuse"
WARN = "warn"
WIDE = "wide"
CHANGE = "change"

# Hardware error bits of Dynamixel Shutdown / Hardware Error Status and Feetech
# Unloading Condition / Status alike (see ControlTable.fault_bits).
OVERLOAD = 0x20
OVERHEATING = 0x04
# Dynamixel X: PWM Limit's full scale (885 = 100 %); Feetech STS: Max Torque's (1000 = 100 %).
DXL_FULL_PWM = 885
STS_FULL_TORQUE = 1000
DXL_RPM_PER_VELOCITY_UNIT = 0.229
DXL_TIME_BASED_PROFILE = 0x04  # Drive Mode bit 2
DXL_REVERSE = 0x01  # Drive Mode bit 0
DXL_TORQUE_ON_BY_GOAL = 0x08  # Drive Mode bit 3: a goal written turns torque on

# Protocol 1.0 Moving Speed unit, rev/min (AX 0.111, MX 0.114: the e-manual pages).
DXL1_RPM_PER_SPEED_UNIT = {"AX": 0.111, "MX": 0.114}
DXL1_FULL_TORQUE = 1023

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
    judge = {"dynamixel2": _dynamixel, "feetech-sts": _feetech, "dynamixel1": _dynamixel1,
             "feetech-scs": _feetech_scs}[protocol]
    return judge(_Review(servo, limits, values, address))


class _Review:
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


def _dynamixel(r: _Review) -> list[Finding]:
    level = r["status_return_level"]
    r.level("status_return_level", 2, f"{level} (replies to PING{' and READ' if level else ''} "
                                      "only)" if level in (0, 1) else str(level))
    ignored = "goals are ignored and the servo drives its Goal {} instead, so it may move as soon as "
    r.mode("operating_mode", get_protocol("dynamixel2").mode_names, 3, {
        0: ignored.format("Current") + "torque is on",
        1: ignored.format("Velocity") + "torque is on",
        16: ignored.format("PWM") + "torque is on",
        4: "positions count whole turns and the servo's own limits do not apply",
        5: "positions count whole turns and the servo's own limits do not apply"})
    r.position_limits("min_position_limit", "max_position_limit")
    drive = r["drive_mode"]
    wanted = DXL_REVERSE if r.servo.drive_reverse else 0
    target = drive & ~(DXL_REVERSE | DXL_TORQUE_ON_BY_GOAL) | wanted  # both fixed in one write
    if drive & DXL_REVERSE != wanted:
        state = "set" if drive & DXL_REVERSE else "clear"
        r.add("drive_mode", f"{drive:#04x} (reverse bit {state})",
              f"the reverse bit {'set' if wanted else 'clear'} (the profile's drive_reverse = "
              f"{'true' if wanted else 'false'})", REFUSE, target,
              "every angle would be mirrored, so the servo would turn the other way")
    if drive & DXL_TORQUE_ON_BY_GOAL:
        r.add("drive_mode", f"{drive:#04x} (bit 3 set: Torque On by Goal Update)",
              "bit 3 clear", REFUSE, target, "a goal written to the servo while it is limp "
              "would turn its torque on, so a servo the torque policy left off could move")
    r.homing_offset()
    r.protection("shutdown")
    if r["pwm_limit"] == 0:
        r.add("pwm_limit", "0", f"more than 0 ({DXL_FULL_PWM} is full power)", REFUSE,
              DXL_FULL_PWM, "the motor gets no power, so the joint would hang limp")
    watchdog = r["bus_watchdog"]
    if watchdog:
        tripped = watchdog > 127
        r.add("bus_watchdog", "255 (tripped)" if tripped else f"{watchdog} ({20 * watchdog} ms)",
              "0 (off)", REFUSE, 0,
              "the servo refuses every goal until it is written 0" if tripped else
              "a host pause longer than that would freeze the figure with nothing reporting it")
    velocity = r["profile_velocity"]
    if velocity and drive & DXL_TIME_BASED_PROFILE:
        r.add("profile_velocity", f"{velocity} ms (time-based profile, Drive Mode bit 2)",
              "0 (no profile)", WARN, 0,
              f"every goal becomes a move lasting {velocity} ms, so the servo would lag its goals")
    elif velocity:
        dps = velocity * DXL_RPM_PER_VELOCITY_UNIT * 6.0
        r.speed_cap("profile_velocity", dps, f"{velocity} ({dps:.0f} deg/s)")
    r.return_delay()
    return r.findings


def _feetech(r: _Review) -> list[Finding]:
    r.level("response_status_level", 1, "0 (replies to PING and READ only)"
            if r["response_status_level"] == 0 else str(r["response_status_level"]))
    r.mode("operating_mode", get_protocol("feetech-sts").mode_names, 0, {
        1: "goals are ignored and the servo spins at its Goal Speed as soon as torque is on",
        2: "goals are ignored and the servo drives open loop",
        3: "every goal is a move relative to wherever the horn is"})
    r.position_limits("min_angle_limit", "max_angle_limit",
                      multi_turn=r["min_angle_limit"] == r["max_angle_limit"] == 0)
    r.homing_offset()
    top = r["max_torque_limit"]
    if top == 0:
        r.add("max_torque_limit", "0", f"more than 0 ({STS_FULL_TORQUE} is full torque)",
              REFUSE, STS_FULL_TORQUE, "the servo has no torque at power-on, so the joint "
              "would hang limp")
    if r["torque_limit"] == 0:
        r.add("torque_limit", "0", f"more than 0 (Max Torque, {top or STS_FULL_TORQUE})",
              REFUSE, top or STS_FULL_TORQUE, "the servo has no torque, so the joint would hang limp")
    r.protection("unloading_condition")
    speed = abs(r["goal_speed"])
    if speed:
        dps = speed / r.servo.ticks_per_deg
        r.speed_cap("goal_speed", dps, f"{r['goal_speed']} ticks/s ({dps:.0f} deg/s)")
    r.return_delay()
    return r.findings


def _dynamixel1(r: _Review) -> list[Finding]:
    level = r["status_return_level"]
    r.level("status_return_level", 2, f"{level} (replies to PING{' and READ' if level else ''} "
                                      "only)" if level in (0, 1) else str(level))
    cw, ccw = r["cw_angle_limit"], r["ccw_angle_limit"]
    top = r.servo.model_info.max_position_ticks
    if cw == ccw == 0:
        special, why = ("both angle limits 0: wheel mode", "goals are ignored and the servo "
                        "spins at its Moving Speed as soon as torque is on")
    elif cw == ccw == top:
        special, why = (f"both angle limits {top}: multi-turn mode", "positions count whole "
                        "turns and the servo's own limits do not apply")
    else:
        special = why = ""
    r.position_limits("cw_angle_limit", "ccw_angle_limit", special=special, special_why=why)
    r.protection("alarm_shutdown")
    if r["max_torque"] == 0:
        r.add("max_torque", "0", f"more than 0 ({DXL1_FULL_TORQUE} is full torque)", REFUSE,
              DXL1_FULL_TORQUE, "the servo has no torque at power-on, so the joint would hang "
              "limp")
    if r["torque_limit"] == 0:
        top_torque = r["max_torque"] or DXL1_FULL_TORQUE
        r.add("torque_limit", "0", f"more than 0 (Max Torque, {top_torque})", REFUSE,
              top_torque, "the servo has no torque, so the joint would hang limp")
    speed = r["moving_speed"] & 0x3FF
    if speed:
        unit = DXL1_RPM_PER_SPEED_UNIT.get(r.servo.model[:2], 0.111)
        dps = speed * unit * 6.0
        r.speed_cap("moving_speed", dps, f"{r['moving_speed']} ({dps:.0f} deg/s)")
    r.return_delay()
    return r.findings


def _feetech_scs(r: _Review) -> list[Finding]:
    r.level("response_status_level", 1, "0 (replies to PING and READ only)"
            if r["response_status_level"] == 0 else str(r["response_status_level"]))
    pwm = r["min_angle_limit"] == r["max_angle_limit"] == 0
    r.position_limits("min_angle_limit", "max_angle_limit",
                      special="both angle limits 0: PWM mode" if pwm else "",
                      special_why="goals are ignored and the servo drives open loop at its "
                                  "Goal Time duty as soon as torque is on")
    if r["max_torque_limit"] == 0:
        r.add("max_torque_limit", "0", f"more than 0 ({STS_FULL_TORQUE} is full torque)",
              REFUSE, STS_FULL_TORQUE, "the servo has no torque, so the joint would hang limp")
    r.protection("unloading_condition")
    speed = r["goal_speed"]
    if speed:
        dps = speed / r.servo.ticks_per_deg
        r.speed_cap("goal_speed", dps, f"{speed} ticks/s ({dps:.0f} deg/s)")
    r.return_delay()
    return r.findings


def changes(findings: Sequence[Finding]) -> dict[str, tuple[int | None, int]]:
    """{register: (old, new)} that `configure` writes for these findings, in order."""
    return {f.register: (f.value, f.target) for f in findings if f.value != f.target}

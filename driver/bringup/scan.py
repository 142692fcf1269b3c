"""`scan_port`: every servo on a port, across the four protocols and their usual baud rates.

Dynamixel 2.0 lines are searched with one broadcast PING per baud rate. Protocol 1.0
(AX, MX), Feetech STS and Feetech SCS lines are searched by pinging each id with a
short timeout (see `line.py`): a Feetech servo does not answer a broadcast PING, and
1.0 servos, which do (the RX-28 manual: a PING is answered "regardless of whether the
Broadcasting ID is used"), all answer at once, with no per-id reply slot as in 2.0, so
their replies collide. Each servo found is then read with the product's normal timeouts:
model, firmware, operating mode (on 1.0 and the SCS the angle-limit pair is the mode:
both 0 is wheel / PWM mode), position limits, homing offset where the servo has one,
present position and any latched hardware error (1.0: the bits of its status packets'
error byte). A servo is reported at a baud rate only if its own Baud Rate register says
that rate: a servo can decode a neighbouring rate now and then, and then it would be
listed twice.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field

from driver.bringup.line import Line, model_name
from driver.bus import portlock
from driver.errors import BusError, PortError
from driver.models import PROTOCOLS

# Factory rates first, then the common fast ones, the slowest (the longest to search) last.
# Rates the SDK cannot drive stay listed, so a scan says it skipped them.
BAUDS: dict[str, tuple[int, ...]] = {
    "dynamixel2": (57_600, 1_000_000, 115_200, 2_000_000, 3_000_000, 4_000_000, 9600),
    "feetech-sts": (1_000_000, 500_000, 250_000, 128_000, 115_200, 76_800, 57_600, 38_400),
    # The 1.0 e-manual's usual Baud Rate values and the MX's 3M, 2.5M and 2.25M;
    # dynamixel_sdk drives 1M, 57600, 115200, 3M, 2.5M, 500k, 19200 and 9600 of them
    # (not 2.25M, 400k, 250k, 200k).
    "dynamixel1": (1_000_000, 57_600, 115_200, 3_000_000, 2_500_000, 2_250_000, 500_000,
                   400_000, 250_000, 200_000, 19_200, 9600),
    "feetech-scs": (1_000_000, 500_000, 250_000, 128_000, 115_200, 76_800, 57_600, 38_400),
}
# How servos leave the factory: id 1 at these rates (1.0: the AX at 1 Mbps, the MX at 57 600).
FACTORY_BAUDS: dict[str, tuple[int, ...]] = {
    "dynamixel2": (57_600,), "feetech-sts": (1_000_000,), "dynamixel1": (1_000_000, 57_600),
    "feetech-scs": (1_000_000,)}
FACTORY_ID = 1

OPERATING_MODES = {
    "dynamixel2": {0: "current", 1: "velocity", 3: "position", 4: "extended position",
                   5: "current-based position", 16: "PWM"},
    "feetech-sts": {0: "position", 1: "wheel", 2: "PWM", 3: "step"},
}
LIMIT_REGISTERS = {"dynamixel2": ("min_position_limit", "max_position_limit"),
                   "feetech-sts": ("min_angle_limit", "max_angle_limit"),
                   "dynamixel1": ("cw_angle_limit", "ccw_angle_limit"),
                   "feetech-scs": ("min_angle_limit", "max_angle_limit")}
# The registers naming the firmware, where a PING does not carry it.
FIRMWARE_REGISTERS = {"dynamixel2": ("firmware_version",), "dynamixel1": ("firmware_version",),
                      "feetech-sts": ("firmware_major_version", "firmware_minor_version"),
                      "feetech-scs": ("firmware_major_version", "firmware_minor_version")}


# A Protocol 1.0 servo at Status Return Level 0 answers PING and nothing else (the e-manual).
PING_ONLY = ("answers PING but no READ: its Status Return Level (register 16) is 0; set it to 2 "
             "with a tool that writes unconfirmed (e.g. ROBOTIS' Dynamixel Wizard), then scan "
             "again")

# Protocols whose packets are byte for byte alike (Protocol 1.0's framing, which Feetech
# copied): a servo of one answers the others' PING and READ, from its own register layout.
SAME_FRAMING = {"dynamixel2": (), "dynamixel1": ("feetech-sts", "feetech-scs"),
                "feetech-sts": ("dynamixel1", "feetech-scs"),
                "feetech-scs": ("dynamixel1", "feetech-sts")}


def mode_from_limits(protocol: str, low: int | None, high: int | None) -> str:
    """The mode a 1.0 or SCS servo is in, which its angle-limit pair says (no mode register):
    both 0 is wheel mode (the SCS's PWM mode), both 4095 the MX's multi-turn mode, anything
    else the e-manual's joint mode (Feetech's position mode)."""
    if low is None or high is None:
        return ""
    if low == high == 0:
        return "wheel" if protocol == "dynamixel1" else "PWM"
    if protocol == "dynamixel1" and low == high == 4095:
        return "multi-turn"
    return "joint" if protocol == "dynamixel1" else "position"


@dataclass(frozen=True)
class Found:
    port: str
    protocol: str
    baud: int
    id: int
    model: str  # the name profiles use, or "model number N" for one driver.models lacks
    model_number: int
    firmware: str
    operating_mode: int | None = None  # None where the mode is the angle-limit pair (1.0, SCS)
    operating_mode_name: str = ""
    min_limit_ticks: int | None = None
    max_limit_ticks: int | None = None
    homing_offset: int | None = None
    drive_mode: int | None = None  # Dynamixel only: bit 0 reverses the servo's direction
    present_position: int | None = None
    hardware_error: int = 0
    errors: tuple[str, ...] = ()
    note: str = ""  # what could not be read

    def as_json(self) -> dict:
        out = asdict(self)
        out["errors"] = list(self.errors)
        return out


@dataclass
class ScanReport:
    ports: list[str]
    found: list[Found] = field(default_factory=list)
    elapsed_s: float = 0.0
    tried: list[tuple[str, str, int]] = field(default_factory=list)  # (port, protocol, baud)
    skipped: list[str] = field(default_factory=list)  # rates the SDK cannot drive, and why
    garbled: dict[tuple[str, str, int], int] = field(default_factory=dict)

    def collisions(self) -> list[str]:
        """What the garbled replies suggest, one line per (port, protocol, baud)."""
        return [f"{n} garbled repl{'y' if n == 1 else 'ies'} on {port} ({protocol} at {baud} "
                "baud): two servos with one id answer at once. Connect them one at a time and "
                "give each its own id with `spatialkey setup`"
                for (port, protocol, baud), n in self.garbled.items() if n]


def plan(protocols: Sequence[str] | None = None, bauds: Sequence[int] | None = None
         ) -> list[tuple[str, int]]:
    """(protocol, baud) pairs to search, in order; a baud no protocol asked for uses is an error."""
    protocols = list(protocols or BAUDS)
    for p in protocols:
        if p not in PROTOCOLS:
            raise BusError(f"unknown protocol {p!r}; use one of {', '.join(PROTOCOLS)}")
    pairs = [(p, b) for p in protocols for b in BAUDS[p] if bauds is None or b in bauds]
    for b in bauds or ():
        if not any(b == pb for _, pb in pairs):
            known = sorted({x for p in protocols for x in BAUDS[p]})
            raise BusError(f"no {' or '.join(protocols)} servo runs at {b} baud; use one of "
                           f"{', '.join(map(str, known))}")
    return pairs


def serial_ports() -> list[str]:
    """Every serial adapter the OS lists (pyserial's list_ports)."""
    from serial.tools import list_ports

    return sorted(p.device for p in list_ports.comports())


def scan(ports: Iterable[str], protocols: Sequence[str] | None = None,
         bauds: Sequence[int] | None = None, *, ids: Sequence[int] | None = None,
         progress: Callable[[str], None] | None = None,
         clock: Callable[[], float] = time.monotonic) -> ScanReport:
    """Search every port for servos at every (protocol, baud) of `plan`. `ids` limits an
    id-by-id sweep (1.0 and Feetech; default every unicast id)."""
    pairs = plan(protocols, bauds)
    report = ScanReport(list(ports))
    start = clock()
    for port in report.ports:
        with portlock.hold(port):  # ours from the first rate to the last
            for protocol, baud in pairs:
                if progress:
                    progress(f"{port}: {protocol} at {baud} baud")
                try:
                    line = Line(port, protocol, baud)
                except PortError:
                    raise
                except BusError:  # the vendor SDK cannot drive this rate
                    report.skipped.append(f"{protocol} at {baud} baud (its vendor SDK cannot "
                                          "drive that rate)")
                    continue
                with line:
                    report.tried.append((port, protocol, baud))
                    report.found.extend(search(line, ids))
                    report.garbled[port, protocol, baud] = line.garbled
    report.elapsed_s = clock() - start
    return report


def search(line: Line, ids: Sequence[int] | None = None) -> list[Found]:
    """The servos answering on an open `line`, each described (see `describe`)."""
    max_id = PROTOCOLS[line.protocol].max_id
    if line.protocol == "dynamixel2":
        pinged = line.broadcast_ping()
        answered = sorted(pinged)
    else:
        pinged = {}
        answered = sorted(line.sweep(range(max_id + 1) if ids is None else ids))
    found = []
    for servo_id in answered:
        servo = describe(line, servo_id, pinged.get(servo_id))
        if servo is not None:
            found.append(servo)
    return found


def describe(line: Line, servo_id: int, ping: tuple[int, int] | None = None) -> Found | None:
    """What `servo_id` on `line` says about itself, or None when its Baud Rate register
    names another rate (it answered a rate it is not set to) or it stopped answering."""
    protocol, table = line.protocol, line.table

    def model_and_baud() -> tuple[int, int]:
        number = line.read(servo_id, "model_number") if ping is None else ping[0]
        return number, line.read(servo_id, "baud_rate")

    try:
        number, code = model_and_baud()
    except BusError:
        if protocol != "dynamixel1" or not line.answers_ping_only(servo_id):
            return None
        try:  # it answers PING: once more, in case those READs were lost to a loaded host
            number, code = model_and_baud()
        except BusError:
            return Found(port=line.port, protocol=protocol, baud=line.baudrate, id=servo_id,
                         model="unknown", model_number=0, firmware="?", note=PING_ONLY)
    if table.baud_codes.get(code) not in (line.baudrate, None):
        return None
    model = model_name(protocol, number)
    if model is None and _belongs_elsewhere(line, servo_id):
        return None
    model = model or f"model number {number}"
    values: dict[str, int] = {}
    note = ""
    low, high = LIMIT_REGISTERS[protocol]
    names = [low, high, "present_position", table.hardware_error]
    names += [n for n in ("operating_mode", "homing_offset", "drive_mode") if n in table.registers]
    if ping is None:
        names += FIRMWARE_REGISTERS[protocol]
    for name in names:
        try:
            values[name] = line.read(servo_id, name)
        except BusError as exc:
            note = f"could not read {name}: {exc}"
            break
    if ping is not None:
        firmware = str(ping[1])
    else:
        parts = [values.get(n) for n in FIRMWARE_REGISTERS[protocol]]
        firmware = "?" if None in parts else ".".join(map(str, parts))
    mode = values.get("operating_mode")
    if protocol in OPERATING_MODES:
        mode_name = OPERATING_MODES[protocol].get(mode, "" if mode is None else "unknown")
    else:
        mode_name = mode_from_limits(protocol, values.get(low), values.get(high))
    bits = values.get(table.hardware_error, 0)
    return Found(
        port=line.port, protocol=protocol, baud=line.baudrate, id=servo_id, model=model, model_number=number,
        firmware=firmware, operating_mode=mode, operating_mode_name=mode_name,
        min_limit_ticks=values.get(low), max_limit_ticks=values.get(high),
        homing_offset=values.get("homing_offset"), drive_mode=values.get("drive_mode"),
        present_position=values.get("present_position"),
        hardware_error=bits, errors=table.fault_names(bits), note=note)


def _belongs_elsewhere(line: Line, servo_id: int) -> bool:
    """Whether a servo whose model number this protocol does not know reads as a known model
    of a protocol with the same framing (an STS found by a 1.0 or SCS search reads its
    firmware bytes, or its model number byte-swapped, as a model number): that protocol's
    search lists it, with the right model."""
    for other in SAME_FRAMING[line.protocol]:
        try:
            number = line.read_as(servo_id, other, "model_number")
        except BusError:
            continue
        if model_name(other, number) is not None:
            return True
    return False


def render(report: ScanReport) -> str:
    lines = []
    for port in report.ports:
        here = [f for f in report.found if f.port == port]
        lines.append(f"{port}: {len(here)} servo{'' if len(here) == 1 else 's'}")
        for f in here:
            limits = ("?" if f.min_limit_ticks is None
                      else f"{f.min_limit_ticks}..{f.max_limit_ticks}")
            error = ", ".join(f.errors) if f.errors else ("none" if not f.hardware_error
                                                          else hex(f.hardware_error))
            at = "?" if f.present_position is None else f.present_position
            lines.append(f"  {f.protocol:<11} {f.baud:>7} baud  id {f.id:>3}  {f.model:<11} "
                         f"fw {f.firmware:<5} mode {f.operating_mode_name or '?':<9} "
                         f"limits {limits:<10} at {at}  error {error}"
                         + (f"  ({f.note})" if f.note else ""))
    lines.extend(f"warning: {c}" for c in report.collisions())
    for s in report.skipped:
        lines.append(f"skipped {s}")
    searched = len(report.tried)
    lines.append(f"scanned {searched} protocol/baud combination{'' if searched == 1 else 's'} "
                 f"on {len(report.ports)} port{'' if len(report.ports) == 1 else 's'} in "
                 f"{report.elapsed_s:.1f} s")
    return "\n".join(lines)


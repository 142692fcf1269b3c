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
from driver.protocols import PROTOCOLS, same_framing

FACTORY_ID = 1

# A Protocol 1.0 servo at Status Return Level 0 answers PING and nothing else (the e-manual).
PING_ONLY = ("answers PING but no READ: its Status Return Level (register 16) is 0; set it to 2 "
             "with a tool that writes unconfirmed (e.g. ROBOTIS' Dynamixel Wizard), then scan "
             "again")


@dataclass(frozen=True)
class Found:
    port: str
    protocol: str
    baud: int
    id: int
    model: str  # the name profiles use, or "model number N" for one driver.protocols lacks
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
    # (port, protocol, baud) where a ping of the factory id came back garbled: several
    # servos answer as that id at once (a bag of factory-fresh servos).
    shared_factory_id: set[tuple[str, str, int]] = field(default_factory=set)

    def collisions(self) -> list[str]:
        """What the garbled replies suggest, one line per (port, protocol, baud)."""
        out = []
        for (port, protocol, baud), n in self.garbled.items():
            if (port, protocol, baud) in self.shared_factory_id:
                out.append(f"several servos answer as id {FACTORY_ID} on {port} ({protocol} at "
                           f"{baud} baud), as servos fresh from the factory all do: their "
                           "replies collide, so none can be told apart. Connect them one at a "
                           f"time and give each its own id (`spatialkey setup {port} --id N`), "
                           "or let `spatialkey setup PROFILE` walk the figure servo by servo")
            elif n:
                out.append(f"{n} garbled repl{'y' if n == 1 else 'ies'} on {port} ({protocol} "
                           f"at {baud} baud): two servos with one id answer at once. Connect "
                           "them one at a time and give each its own id with `spatialkey setup`")
        return out


def plan(protocols: Sequence[str] | None = None, bauds: Sequence[int] | None = None
         ) -> list[tuple[str, int]]:
    """(protocol, baud) pairs to search, in order; a baud no protocol asked for uses is an error."""
    protocols = list(protocols or PROTOCOLS)
    for p in protocols:
        if p not in PROTOCOLS:
            raise BusError(f"unknown protocol {p!r}; use one of {', '.join(PROTOCOLS)}")
    pairs = [(p, b) for p in protocols for b in PROTOCOLS[p].scan_bauds
             if bauds is None or b in bauds]
    for b in bauds or ():
        if not any(b == pb for _, pb in pairs):
            known = sorted({x for p in protocols for x in PROTOCOLS[p].scan_bauds})
            raise BusError(f"no {' or '.join(protocols)} servo runs at {b} baud; use one of "
                           f"{', '.join(map(str, known))}")
    return pairs


def serial_ports() -> tuple[list[str], list[str]]:
    """(USB serial adapters, other serial ports) the OS lists (pyserial's list_ports). A
    servo adapter (U2D2, URT-1, a Feetech or Waveshare board, any FTDI/CH340/CP210x cable)
    is a USB device; a port with no USB ids is a motherboard UART or a console (/dev/ttyS0),
    which a scan would spend half a minute on for nothing unless it is named."""
    from serial.tools import list_ports

    usb, other = [], []
    for p in list_ports.comports():
        (usb if p.vid is not None else other).append(p.device)
    return sorted(usb), sorted(other)


def estimate_s(ports: Sequence[str], protocols: Sequence[str] | None = None,
               bauds: Sequence[int] | None = None, ids: Sequence[int] | None = None) -> float:
    """About how long `scan` takes on these ports if nothing answers (`line.search_s` for
    each protocol and rate the SDKs can drive)."""
    from driver.bringup.line import search_s

    return sum(search_s(port, p, b, None if ids is None else len(ids))
               for port in ports for p, b in plan(protocols, bauds))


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
                    found = search(line, ids)
                    report.found.extend(found)
                    if line.garbled and FACTORY_ID not in {f.id for f in found}:
                        before = line.garbled
                        line.sweep([FACTORY_ID])
                        if line.garbled > before:
                            report.shared_factory_id.add((port, protocol, baud))
                    report.garbled[port, protocol, baud] = line.garbled
    report.elapsed_s = clock() - start
    return report


def search(line: Line, ids: Sequence[int] | None = None) -> list[Found]:
    """The servos answering on an open `line`, each described (see `describe`)."""
    max_id = PROTOCOLS[line.protocol].max_id
    if PROTOCOLS[line.protocol].broadcast_ping:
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
    spec = PROTOCOLS[protocol]

    def model_and_baud() -> tuple[int, int]:
        number = line.read(servo_id, "model_number") if ping is None else ping[0]
        return number, line.read(servo_id, "baud_rate")

    try:
        number, code = model_and_baud()
    except BusError:
        if not spec.ping_answers_silent_level or not line.answers_ping_only(servo_id):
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
    low, high = spec.limit_registers
    names = [low, high, "present_position", table.hardware_error]
    names += [n for n in ("operating_mode", "homing_offset", "drive_mode") if n in table.registers]
    if ping is None:
        names += spec.firmware_registers
    for name in names:
        try:
            values[name] = line.read(servo_id, name)
        except BusError as exc:
            note = f"could not read {name}: {exc}"
            break
    if ping is not None:
        firmware = str(ping[1])
    else:
        parts = [values.get(n) for n in spec.firmware_registers]
        firmware = "?" if None in parts else ".".join(map(str, parts))
    mode = values.get("operating_mode")
    mode_name = spec.mode_name(mode, values.get(low), values.get(high))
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
    for other in same_framing(line.protocol):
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


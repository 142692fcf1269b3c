"""`setup_servo`: give the one servo on a line its id and baud rate, as LeRobot's
setup-motors does (one servo connected at a time, daisy-chained after).

The line is searched first (`scan.search` at the asked protocol and rates, the
factory rate first) until a rate where servos answer; there exactly one servo must
answer, and no garbled reply may be heard (two servos sharing an id collide), else
nothing is written. Servos at other rates cannot hear the writes; the one rate that
matters besides, the new one, is checked for a servo already answering as the new id. The ID is
written first (acknowledged under the old id), then the Baud Rate (after which the
servo is at the new rate); then the servo is looked for at the new id and rate.
Feetech EEPROM (STS and SCS) needs Lock 0 while it is written and 1 after, Dynamixel
EEPROM needs torque off (Protocol 1.0 takes EEPROM writes with torque on, but its Lock
(47) once set holds until a power cycle and is never written here): the backend's
`EEPROM_GUARD` register is dropped for the writes and set back at the new id and rate.
The ID and Baud Rate registers are each protocol's own (1.0: 3 and 4, its baud codes
2 000 000 / (value + 1); STS and SCS: 5 and 6); a rate the vendor SDK cannot open is
refused before anything is written.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from driver.bringup.line import Line
from driver.bringup.scan import Found, describe, plan, search
from driver.bus import portlock
from driver.errors import BusError, ServoTimeoutError
from driver.protocols import MODELS, PROTOCOLS, get_model

SETTLE_S = 0.05  # an EEPROM write, then the servo listening at its new rate
ANSWER_TIMEOUT_S = 2.0  # how long the servo may take to answer at its new id and rate


class SetupError(BusError):
    """Not exactly one servo on the line, or it did not take its new id / rate."""


@dataclass(frozen=True)
class SetupResult:
    before: Found
    after: Found


def find_one(port: str, protocols: Sequence[str] | None = None,
             bauds: Sequence[int] | None = None,
             progress: Callable[[str], None] | None = None) -> Found:
    """The single servo on `port`, searched rate by rate (the factory rates first) up to the
    first rate where anything answers; SetupError (naming what answered) if none or several."""
    found: list[Found] = []
    garbled: list[str] = []
    for protocol, baud in _factory_first(plan(protocols, bauds)):
        if found or garbled:
            break  # a servo is found: one at another rate cannot hear this one's writes
        if progress:
            progress(f"{protocol} at {baud} baud")
        try:
            line = Line(port, protocol, baud)
        except BusError as exc:
            if "cannot drive" in str(exc):
                continue
            raise
        with line:
            found += search(line)
            if line.garbled:
                garbled.append(f"{protocol} at {baud} baud")
    where = f"on {port}"
    if garbled:
        raise SetupError(
            f"garbled replies {where} ({', '.join(garbled)}): more than one servo answers as one "
            "id. Nothing was written; connect only the servo to set up, then run setup again")
    if not found:
        raise SetupError(
            f"no servo answers {where}; connect one servo (and only one), power it (it needs "
            "its own supply), and check the cable. Nothing was written")
    if len(found) > 1:
        listed = "; ".join(f"id {f.id} {f.model} ({f.protocol} at {f.baud} baud)" for f in found)
        raise SetupError(
            f"{len(found)} servos answer {where} ({listed}); nothing was written. Connect only "
            "the servo to set up (unplug the others), then run setup again")
    return found[0]


def setup_servo(port: str, new_id: int, new_baud: int | None = None, *,
                protocol: str | None = None, baud: int | None = None,
                model: str | None = None,
                progress: Callable[[str], None] | None = None) -> SetupResult:
    """Set the one servo on `port` to `new_id` at `new_baud` (default: keep its rate).
    `protocol`/`baud` narrow the search; `model`, if given, must be what answers. The
    port is this process's from the search to the check after the writes."""
    with portlock.hold(port):
        return _setup_servo(port, new_id, new_baud, protocol=protocol, baud=baud, model=model,
                            progress=progress)


def _setup_servo(port: str, new_id: int, new_baud: int | None, *, protocol: str | None,
                 baud: int | None, model: str | None,
                 progress: Callable[[str], None] | None) -> SetupResult:
    before = find_one(port, [protocol] if protocol else None, [baud] if baud else None,
                      progress)
    if model is not None and before.model != model:
        raise SetupError(f"the servo on {port} is a {before.model} (id {before.id}), not the "
                         f"{model} the profile expects; connect the right servo, or fix the "
                         "profile's model")
    proto = PROTOCOLS[before.protocol]
    if not 0 <= new_id <= proto.max_id:
        raise SetupError(f"id {new_id} is outside 0..{proto.max_id} for {before.protocol}")
    target_baud = before.baud if new_baud is None else new_baud
    known = (get_model(before.model).baudrates if before.model in MODELS
             else PROTOCOLS[before.protocol].scan_bauds)
    if target_baud not in known:
        raise SetupError(f"a {before.model} cannot run at {target_baud} baud; use one of "
                         f"{', '.join(map(str, known))}")
    if target_baud != before.baud:
        _check_drivable(port, before.protocol, target_baud, known)
    if (new_id, target_baud) != (before.id, before.baud):
        _check_free(port, before.protocol, new_id, target_baud)
    with Line(port, before.protocol, before.baud) as line:
        code = line.baud_code(target_baud)
        if line.bus.EEPROM_GUARD != "lock" and "lock" in line.table.registers and line.read(
                before.id, "lock"):
            # Protocol 1.0: Lock 1 refuses every EEPROM write until a power cycle, and the ID
            # write goes unacknowledged, so without this it would look like a lost servo.
            raise SetupError(
                f"the {before.model} on {port} (id {before.id}) has its EEPROM locked (Lock, "
                "register 47, is 1 until its power is cycled); cycle its power, then run setup "
                "again. Nothing was written")
        guard = line.bus.EEPROM_GUARD  # Torque Enable / Lock: 0 while EEPROM is written
        guarded = line.read(before.id, guard)
        if guarded:
            line.write(before.id, guard, 0)
        # Neither write waits for its acknowledgement: the servo may send it under the
        # old id, at the old rate, or (Status Return Level) not at all. The search after
        # is the check.
        if new_id != before.id:
            line.send_write(before.id, "id", new_id)
        if target_baud != before.baud:
            line.send_write(new_id, "baud_rate", code)
    time.sleep(SETTLE_S)
    with Line(port, before.protocol, target_baud) as line:
        try:
            number = _ping_until(line, new_id, ANSWER_TIMEOUT_S)
        except ServoTimeoutError:
            raise SetupError(
                f"the servo does not answer as id {new_id} at {target_baud} baud after the "
                f"change; run `spatialkey scan {port}` to see where it is, and check its "
                "power") from None
        if number != before.model_number:
            raise SetupError(f"id {new_id} at {target_baud} baud answers as model number "
                             f"{number}, not the {before.model} set up; is another servo "
                             "connected?")
        if guarded:
            line.write(new_id, guard, 1)  # 1, the one valid "on" (see ServoBus._write_eeprom)
        after = describe(line, new_id)
        if after is None:
            raise SetupError(f"servo {new_id} stopped answering on {port}; check its power")
    return SetupResult(before, after)


def _check_drivable(port: str, protocol: str, baudrate: int, known: Sequence[int]) -> None:
    """Refuse, before anything is written, a rate the vendor SDK cannot open the port at:
    a servo moved there could not be reached again by spatialkey (dynamixel_sdk drives no
    250 000, 400 000 or 200 000 baud, all of them Protocol 1.0 rates)."""
    if _drivable(port, protocol, baudrate):
        return
    usable = [b for b in known if b != baudrate and _drivable(port, protocol, b)]
    raise SetupError(f"the {protocol} vendor SDK cannot drive {baudrate} baud, so the servo "
                     "could not be reached there; nothing was written. Choose one of "
                     f"{', '.join(map(str, usable))} with --baud")


def _check_free(port: str, protocol: str, servo_id: int, baudrate: int) -> None:
    """Refuse, before anything is written, an id and rate another servo on the line already
    answers as: the two would collide there."""
    with Line(port, protocol, baudrate) as line:
        answered = line.sweep([servo_id])
        if answered or line.garbled:
            raise SetupError(f"another servo already answers as id {servo_id} at {baudrate} "
                             f"baud on {port}; nothing was written. Unplug it (connect only "
                             "the servo to set up), or choose another id")


def _drivable(port: str, protocol: str, baudrate: int) -> bool:
    try:
        Line(port, protocol, baudrate).close()
    except BusError as exc:
        if "cannot drive" not in str(exc):
            raise
        return False
    return True


def _ping_until(line: Line, servo_id: int, timeout_s: float) -> int:
    """Ping until the servo answers (an EEPROM write can keep it busy for a moment)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return line.ping(servo_id)
        except ServoTimeoutError:
            if time.monotonic() > deadline:
                raise


def _factory_first(pairs: list[tuple[str, int]]) -> list[tuple[str, int]]:
    return sorted(pairs, key=lambda pb: pb[1] not in PROTOCOLS[pb[0]].factory_bauds)


"""`ServoBus`: the work every servo bus backend shares (python-can style).

The base owns the servo level: the id → model lookup, units, limits,
statistics, the connect sequence (open, latency check, ping, model check, the
servos' own settings read and judged by `servoconfig.review`, Return Delay Time
0 where no held servo's torque must drop for it: connect never turns torque off or
on), the writes of `spatialkey configure`, feedback decoding, torque, reboot,
the context manager and an idempotent `close()`. A backend (`dynamixel.py`,
`feetech.py`) supplies a port handler and a few primitives over its vendor SDK
(the `transport.Wire` framing ones, and the rest below the "backend
primitives" line); the SDKs' camelCase API stays inside those adapter modules
and `sdkport.py`.

Traps of both SDKs' port handling (timeouts sized for a 16 ms latency timer, a
wall clock, a busy poll, Feetech's clearPort) are handled in `sdkport.py`, those
of their receive paths in `transport.py`: the line itself (the port, reply
matching, retries, draining, a split-phase read in flight) is a `Transport`,
which the bus drives; the bus owns what the bytes mean.
"""

from __future__ import annotations

import logging
import math
import shlex
import time
import warnings
import weakref
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import ClassVar

from driver.bus.sdkport import (
    PORT_ERRORS,
    PTY_SLACK_MS,
    SERIAL_SLACK_MS,
    is_pty,
    latency_advice,
    latency_timer_ms,
    reply_latency_ms,
)
from driver.bus.servoconfig import (
    REFUSE,
    WARN,
    WIDE,
    Finding,
    ServoConfigError,
    ServoConfigWarning,
    ServoReport,
    configure_command,
    review,
    wide_limits_warning,
)
from driver.bus.transport import NOISE, Transport
from driver.errors import BusError, PortError, SafetyStop, ServoFaultError, ServoTimeoutError
from driver.protocols import MODELS, ServoModel, get_protocol
from driver.protocols.table import ControlTable

log = logging.getLogger(__name__)

REBOOT_TIMEOUT_S = 2.0
BITS_PER_BYTE = 10  # start, 8 data, stop
# Reads more of a servo's settings (after the bus's own retries), when its replies came
# corrupted, before it is diagnosed: on a noisy line, at a bit error rate of 7e-4, a
# Protocol 1.0 settings reply comes whole about 3 times in 4.
SETTINGS_TRIES = 8
_CORRUPT = object()  # `_read_again`: every reply came corrupted
#: How much longer than a tick's reads a torque read-back waits for replies (`read_torque`):
#: a stop confirms what it did, and a servo answering late (a busy line, a slow adapter)
#: has still done it.
READBACK_SLACK_MS = 500.0
#: A hardware error's torque, as the same feedback read found it: a servo cuts its torque
#: only for the errors its Shutdown mask (Feetech: Unloading Condition) names.
_TORQUE_AS_READ = {True: ", torque read still on (its shutdown mask does not cut torque "
                         "for this error)",
                   False: ", torque read off", None: " (torque not read)"}


@dataclass(frozen=True)
class Feedback:
    position_ticks: int
    load: float  # signed fraction of the model's full-scale load (see ServoModel.load_full_scale)
    temperature_c: int
    hardware_error: int  # latched hardware error bits; 0 when healthy
    torque_on: bool | None = None  # Torque Enable as read with the rest (None: not read)
    # The servo's RAM was reset since connect (a brown-out, a power cycle): its feedback
    # mapping is gone, so nothing but `torque_on` (off) is known until it is set up again.
    reset: bool = False


@dataclass(frozen=True)
class BusStats:
    """Counters since connect. Retries and failures count attempts, not calls."""

    sync_writes: int = 0
    sync_reads: int = 0
    transactions: int = 0  # unicast request/reply exchanges
    retries: int = 0
    timeouts: int = 0  # replies that never came
    corrupt: int = 0  # replies cut short or failing their checksum
    stale: int = 0  # late replies to an earlier request, recognised and skipped
    faults: int = 0  # feedback reads that found a latched hardware error


class FeedbackTimeout(ServoTimeoutError):
    """Some servos did not answer a sync read. `received` holds what the others sent;
    `late_ids` are the missing servos that did answer, after the reply timeout."""

    def __init__(self, message: str, *, bus: str, missing_ids: tuple[int, ...], received: Mapping,
                 late_ids: tuple[int, ...] = (), named: bool = True):
        self.missing_ids = missing_ids
        self.received = dict(received)
        self.late_ids = late_ids
        # `named`: the message can name a servo (not so when none could be told apart).
        super().__init__(message, bus=bus, servo_id=missing_ids[0] if named else None)


class FeedbackFault(ServoFaultError):
    """Feedback was read, and some servos report a latched hardware error.

    `feedback` holds every servo's reading; `faults` maps id → error bits."""

    def __init__(self, message: str, *, bus: str, faults: Mapping[int, int], names: tuple[str, ...],
                 feedback: Mapping):
        self.faults = dict(faults)
        self.feedback = dict(feedback)
        first = min(faults)
        super().__init__(message, bus=bus, servo_id=first, status_bits=faults[first], names=names)


class ServoBus:
    """One serial bus of smart servos. Subclasses set the class attributes and
    implement the primitives below the "backend primitives" line."""

    protocol: ClassVar[str]
    table: ClassVar[ControlTable]
    COMM_SUCCESS: ClassVar[int]
    COMM_RX_TIMEOUT: ClassVar[int]
    COMM_RX_CORRUPT: ClassVar[int]
    # What clears a latched hardware error, as an instruction to the user; ``{profile}``
    # is the profile's path (`clear_fault`).
    # The register that must be 0 for an EEPROM write to take (see `_write_eeprom`).
    EEPROM_GUARD: ClassVar[str]
    # Whether `write_settings` sets the guard back to 1 after (Feetech's Lock: yes;
    # Dynamixel's Torque Enable: no, configure leaves torque off).
    EEPROM_RELOCK: ClassVar[bool] = False
    # Whether EEPROM takes writes only with torque off (Dynamixel X), so connect, which
    # never turns a held servo's torque off, leaves such registers of a held servo alone.
    EEPROM_TORQUE_OFF: ClassVar[bool] = False
    # A status packet's first bytes, up to its sender's id (which follows).
    STATUS_HEAD: ClassVar[bytes]

    # Buses connected and not yet closed; the tests fail any test that leaks one.
    open_buses: ClassVar[weakref.WeakSet] = weakref.WeakSet()

    def __init__(self, spec, servos: Iterable, *, retries: int = 2,
                 timeout_slack_ms: float | None = None, check_settings: bool = True):
        if spec.protocol != self.protocol:
            raise ValueError(f"bus {spec.name!r} speaks {spec.protocol!r}, not {self.protocol!r}")
        self.spec = spec
        self.name = spec.name
        self.port = spec.port
        self.retries = retries
        self.timeout_slack_ms = timeout_slack_ms
        # False (for `configure`): connect pings and checks models only, and writes nothing.
        self.check_settings = check_settings
        self.profile_path = "PROFILE"  # named in the fix of its messages (RigBus sets it)
        self.latency_timer_ms: int | None = None
        self.warnings: list[str] = []
        self._servos = {}
        self._models: dict[int, ServoModel] = {}
        self._limits: dict[int, tuple[int, int]] = {}
        self._range: dict[int, tuple[int, int]] = {}  # the model's position range
        self._measured: dict[int, int] = {}  # present position as last read
        for servo in servos:
            if servo.bus != spec.name:
                raise ValueError(f"servo {servo.name!r} is on bus {servo.bus!r}, not {spec.name!r}")
            if servo.id in self._servos:
                raise ValueError(f"bus {spec.name!r}: servos {self._servos[servo.id].name!r} and "
                                 f"{servo.name!r} share id {servo.id}")
            traits = MODELS.get(servo.model)
            if traits is None or traits.protocol != self.protocol:
                raise ValueError(f"bus {spec.name!r}: no {self.protocol} control table for model "
                                 f"{servo.model!r} (servo {servo.name!r})")
            model = servo.model_info
            self._servos[servo.id] = servo
            self._models[servo.id] = traits
            self._range[servo.id] = (model.min_position_ticks, model.max_position_ticks)
            self._limits[servo.id] = servo.tick_limits
        self.ids = tuple(sorted(self._servos))
        # The line: port, lock, retries, reply matching, a read in flight (`transport.py`).
        self._link = Transport(self, spec.name, spec.port, retries)
        self._lock = self._link.lock
        self._connected = False
        self.late_ids: tuple[int, ...] = ()  # servos that answered the last feedback read late
        # Where a feedback read finds its registers (a backend may map them more compactly
        # at connect, see `DynamixelBus`): the layout, and the address to read, by id.
        self._fb_layout = self.table.direct_layout()
        # (layout, its `ControlTable.unpacker`, where it puts each value, load scale by
        # id): `_feedback_unpacker`
        self._fb_unpack: tuple = (None,)
        self._fb_at: dict[int, int] = dict.fromkeys(self.ids, self.table.feedback_block()[0])

    # ----------------------------------------------------------------- lifecycle

    def connect(self) -> ServoBus:
        """Open the port, ping every servo and check its model, read and check its own
        settings (`servoconfig`: a ServoConfigError names every servo that is not set up
        as the profile needs, and nothing is written), set Return Delay Time to 0 (not on
        a servo found with torque on whose EEPROM needs torque off: a warning says so)."""
        with self._lock:
            if self._link.closed:
                raise BusError("this bus was closed; open a new one", bus=self.name)
            if self._connected:
                return self
            pty = is_pty(self.port)
            self.latency_timer_ms = None if pty else latency_timer_ms(self.port)
            latency = reply_latency_ms(self.port, self.latency_timer_ms)
            slack = self.timeout_slack_ms
            if slack is None:
                slack = PTY_SLACK_MS if pty else SERIAL_SLACK_MS
            try:
                self._open_port(latency, slack)
                self._link.quiet_s = (2.0 * latency + slack) / 1000.0
            except PORT_ERRORS as exc:
                if isinstance(exc, BusError):
                    raise
                raise PortError(
                    f"cannot open port {self.port!r} ({exc}); check that the USB adapter is "
                    "plugged in and the path is right, that you may use it (on Linux: the "
                    "dialout group), or run with --sim to use the simulator", bus=self.name,
                ) from exc
            ServoBus.open_buses.add(self)
            try:
                advice = latency_advice(self.port, self.latency_timer_ms)
                if advice:
                    log.warning("bus %r: %s", self.name, advice)
                    self.warnings.append(advice)
                self._check_servos()
                if self.check_settings:
                    settings = self._check_settings()
                    for servo_id in self.ids:
                        self._zero_return_delay(servo_id, settings[servo_id])
                self._after_connect()
            except BaseException:
                self.close()
                raise
            self._link.counts.clear()  # the stats count from here: "since connect"
            self._connected = True
        return self

    def close(self) -> None:
        """Close the port. Safe to call twice, or on a bus that never connected."""
        with self._lock:
            if self._link.closed:
                return
            self._connected = False
            ServoBus.open_buses.discard(self)
            self._link.close()

    def __enter__(self) -> ServoBus:
        return self.connect()

    def __exit__(self, *exc_info) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._link.closed else "connected" if self._connected else "new"
        return f"<{type(self).__name__} {self.name!r} {self.port} ids={list(self.ids)} {state}>"

    @property
    def stats(self) -> BusStats:
        return BusStats(**{f.name: self._link.counts[f.name] for f in fields(BusStats)})

    @property
    def clear_fault(self) -> str:
        """How to clear a latched hardware error: a REBOOT with this bus's profile named (a
        command the user can paste), or, where the protocol has no REBOOT, a power cycle."""
        protocol = get_protocol(self.protocol)
        if protocol.reboot:
            return (f"clear it with `spatialkey reboot {shlex.quote(self.profile_path)}` "
                    "(reboots the servo)")
        return f"clear it by cycling the servo's power ({protocol.label} has no reboot)"

    def servo_name(self, servo_id: int) -> str:
        return self._servos[servo_id].name

    def tick_limits(self, servo_id: int) -> tuple[int, int]:
        return self._limits[servo_id]

    # ----------------------------------------------------------------- every tick

    def write_goals(self, goals: Mapping[int, int]) -> None:
        """One SYNC_WRITE of goal positions. Refuses (SafetyStop, nothing sent) any
        goal outside the servo's limits (the profile's angles within the model's range),
        widened only to where the servo was last read: a servo found outside (sagged,
        nudged by hand) is commanded from where it is and back in, never further out."""
        self._write_checked(self.checked_goals(goals))

    def _write_checked(self, checked: Mapping[int, int]) -> None:
        """`write_goals` of goals `checked_goals` returned (RigBus checks every bus's
        before it writes any, and does not check them twice)."""
        if not checked:
            return
        with self._lock:
            self._require_connected()
            self._link.collect_pending()
            self._link.guard(self._send_goals, checked)
            self._link.counts["sync_writes"] += 1

    def checked_goals(self, goals: Mapping[int, int]) -> dict[int, int]:
        """`goals` as ints, each known and within its servo's limits, or SafetyStop."""
        checked = {}
        limits_of = self._limits
        for servo_id, ticks in goals.items():
            limits = limits_of.get(servo_id)
            if limits is None:
                raise BusError(f"no servo with id {servo_id} on this bus (ids {list(self.ids)})",
                               bus=self.name, servo_id=servo_id)
            if type(ticks) is int:  # the tick's usual case: nothing to convert
                value = ticks
            else:
                # NaN or inf (a broken pose) would make int() fail with no bus or servo named.
                value = int(ticks) if math.isfinite(ticks) else None
                if value != ticks:
                    raise ValueError(
                        f"bus {self.name!r} servo {servo_id} ({self.servo_name(servo_id)}): goal "
                        f"{ticks!r} is not a whole number of ticks; nothing was sent. Round goals "
                        "and pass them through driver.safety.step")
            low, high = limits
            if not low <= value <= high:  # within its limits is within them widened, too
                measured = self._measured.get(servo_id)
                if measured is not None:
                    floor, ceiling = self._range[servo_id]
                    low, high = max(min(low, measured), floor), min(max(high, measured), ceiling)
                if not low <= value <= high:
                    seen = ("" if (low, high) == limits else f" ({measured} as last read)")
                    raise SafetyStop("limit", (
                        f"bus {self.name!r} servo {servo_id} ({self.servo_name(servo_id)}): goal "
                        f"{value} ticks is outside its limits {limits[0]}..{limits[1]}{seen}; "
                        "nothing was sent"))
            checked[servo_id] = value
        return checked

    def read_feedback(self, ids: Sequence[int] | None = None) -> dict[int, Feedback]:
        """Present position, load, temperature and hardware error of `ids` (default all),
        by one sync read. Raises FeedbackTimeout naming the servos that did not answer
        and FeedbackFault naming those with a latched hardware error; both carry what
        was read."""
        with self._lock:
            self.begin_feedback(ids)
            return self.finish_feedback()

    def begin_feedback(self, ids: Sequence[int] | None = None,
                       deadline_s: float = math.inf) -> None:
        """The first half of `read_feedback`: send its sync read request and return while
        the replies come in (the live loop tells its observers of the tick meanwhile).
        Any other call on the bus first collects them, since the line is the servos' until
        they are done; `finish_feedback` returns them. Servos that miss it are retried only
        as long as each retry can end by `deadline_s` (monotonic), then reported missing."""
        ids = self._ids(ids)
        at, size = self._fb_at, self._fb_layout.size
        with self._lock:
            self._require_connected()
            self._link.begin_sync_read(at, size, ids, deadline_s)

    def collect_feedback(self) -> None:
        """Take in the replies of the read `begin_feedback` sent (the line is the servos'
        until they are done) and leave them for `finish_feedback` to decode and check: the
        next write then goes out with no wait."""
        with self._lock:
            self._require_connected()
            self._link.collect_pending()

    def feedback_wire_s(self, n_servos: int) -> float:
        """Wire time of one feedback read of `n_servos`: request, then replies."""
        return self.feedback_bytes(n_servos) * BITS_PER_BYTE / self.spec.baudrate

    def goal_write_wire_s(self, n_servos: int) -> float:
        """Wire time of one goal SYNC_WRITE to `n_servos`."""
        return get_protocol(self.protocol).sync_write_bytes(n_servos) * BITS_PER_BYTE / self.spec.baudrate

    def feedback_bytes(self, n_servos: int) -> int:
        """Bytes on the wire of one feedback read of `n_servos` (request and replies)."""
        return self._sync_read_bytes(self._fb_layout.size, n_servos)

    def finish_feedback(self) -> dict[int, Feedback]:
        """The second half of `read_feedback` (same results and errors): collect the
        replies of the request `begin_feedback` sent."""
        with self._lock:
            read = self._link.take_pending()
            if read is None:
                raise BusError("no feedback read is in flight; call begin_feedback first",
                               bus=self.name)
            ids, missing = read.ids, read.missing
            feedback = self._decode_replies(ids, read.replies)
            measured, faults = self._measured, {}
            for i, f in feedback.items():
                if not f.reset:
                    measured[i] = f.position_ticks
                if f.hardware_error:
                    faults[i] = f.hardware_error
            # Only the first servo found late is named: the replies of those after it in
            # the chain (and of their retries) wait for its replies, so they come late too.
            late_seen = self._link.late
            self.late_ids = next(((i,) for i in ids if i in late_seen), ()) if late_seen else ()
        if missing:
            late = tuple(i for i in missing if i in self.late_ids)
            raise self._timeout(missing, feedback, late, read.unasked, read.cut)
        if faults:
            self._link.counts["faults"] += 1
            names = tuple(dict.fromkeys(n for bits in faults.values()
                                        for n in self.table.fault_names(bits)))
            detail = "; ".join(f"servo {i} ({self.servo_name(i)}): "
                               f"{', '.join(self.table.fault_names(b)) or hex(b)}"
                               f"{_TORQUE_AS_READ[feedback[i].torque_on]}"
                               for i, b in sorted(faults.items()))
            raise FeedbackFault(
                f"hardware error latched ({detail}). Remove the cause (load, heat, supply "
                f"voltage), then {self.clear_fault}",
                bus=self.name, faults=faults, names=names, feedback=feedback)
        return feedback

    def read_positions(self, ids: Sequence[int] | None = None) -> dict[int, int]:
        """Present position of `ids` (default all) in ticks, by one sync read."""
        ids = self._ids(ids)
        reg = self.table["present_position"]
        with self._lock:
            self._require_connected()
            got, missing = self._link.sync_read(reg.address, reg.size, ids)
        positions = {i: self.table.decode("present_position", got[i][0]) for i in ids if i in got}
        self._measured.update(positions)
        if missing:
            raise self._timeout(missing, positions)
        return positions

    def read_torque(self, ids: Sequence[int] | None = None) -> dict[int, bool]:
        """Torque Enable of `ids` (default all) as read back, servo by servo, each reply given
        `READBACK_SLACK_MS` more than a tick's (with the usual retries); a servo that gave
        no reply is left out. Unicast, not a sync read: in a sync read each servo answers
        after the one before it, so late servos add up, and the read-back is for a stop,
        when a few round trips cost nothing."""
        ids = self._ids(ids)
        got = {}
        with self._lock:
            self._require_connected()
            port = self._link.port
            slack_ms = port.slack_ms
            port.slack_ms = max(slack_ms, READBACK_SLACK_MS)
            try:
                for servo_id in ids:
                    try:
                        got[servo_id] = bool(self._read_register(servo_id, "torque_enable"))
                    except PortError:
                        raise
                    except BusError:  # silent, or refusing: not known
                        continue
            finally:
                port.slack_ms = slack_ms
        return got

    # ----------------------------------------------------------------- on request

    def set_torque(self, ids: Sequence[int] | None = None, on: bool = True) -> None:
        """Torque on or off, servo by servo, each write confirmed. Every servo is tried
        even when one fails (turning torque off must reach as many as it can); then the
        first failure is raised, with `failures` {id: error} of every servo that failed
        (a dead port fails them all at once). Turning off first sends one SYNC_WRITE of
        Torque Enable 0 to them all (`_all_torque_off`), so the last servo is off one
        packet after the first, not a round trip per servo later. Turning on is read
        back: a servo with a latched hardware error refuses, which is a ServoFaultError."""
        ids = self._ids(ids)
        failures: dict[int, BusError] = {}
        with self._lock:
            if not on:
                self._all_torque_off(ids)
            for servo_id in ids:
                try:
                    self._write_register(servo_id, "torque_enable", int(on))
                    if on and not self._read_register(servo_id, "torque_enable"):
                        bits = self._read_register(servo_id, self.table.hardware_error)
                        names = self.table.fault_names(bits)
                        raise ServoFaultError(
                            f"refused torque on: hardware error {', '.join(names) or hex(bits)} "
                            f"is latched; {self.clear_fault}", bus=self.name,
                            servo_id=servo_id, status_bits=bits, names=names)
                except PortError as exc:
                    exc.failures = dict.fromkeys(ids, exc) | failures
                    raise
                except BusError as exc:
                    failures[servo_id] = exc
        if failures:
            first = next(iter(failures.values()))
            first.failures = failures
            for other in list(failures.values())[1:]:
                first.add_note(f"also: {other}")
            raise first

    def _all_torque_off(self, ids: Sequence[int]) -> None:
        """One SYNC_WRITE of Torque Enable 0 to `ids` (no reply; sent at once, as a goal
        write is). Only a head start: `set_torque` still writes and confirms each servo
        (a servo that missed it, a silent one, one at Status Return Level 0 or 1), and
        names those failures; a dead port is found again by the first of those writes."""
        if not ids:
            return
        reg = self.table["torque_enable"]
        off = self.table.encode("torque_enable", 0)
        try:
            self._link.require_open()
            self._link.collect_pending()
            self._link.guard(self._send_sync_write, reg.address, reg.size,
                             dict.fromkeys(ids, off))
        except BusError as exc:
            log.info("bus %r: the sync write of torque off failed (%s); each servo's own "
                     "write follows", self.name, exc)
        except Exception:  # a head start only: whatever it met, the writes below must go
            log.warning("bus %r: the sync write of torque off failed; each servo's own "
                        "write follows", self.name, exc_info=True)

    # ----------------------------------------------------------------- servo settings

    def read_settings(self, ids: Sequence[int] | None = None) -> dict[int, dict[str, int] | None]:
        """The registers `servoconfig` judges, of `ids` (default all), by one sync read:
        {id: {register: value}}, None for a servo that answered no read (a Dynamixel at
        Status Return Level 0 answers PING only). A servo whose replies come corrupted is
        read again, up to `SETTINGS_TRIES` times; if none comes whole, a BusError names
        every such servo and says so (noise is not a setting `configure` can fix)."""
        ids = self._ids(ids)
        names = get_protocol(self.protocol).settings_registers
        start, size = self.table.block(names)
        noisy = []
        with self._lock:
            self._link.require_open()  # also inside connect, which reads them
            got, missing = self._link.sync_read(start, size, ids)
            for servo_id in missing:
                reply = self._read_again(servo_id, start, size)
                if reply is _CORRUPT:
                    noisy.append(servo_id)
                elif reply is not None:
                    got[servo_id] = reply
        if noisy:
            servos = ", ".join(f"{i} ({self.servo_name(i)})" for i in noisy)
            raise BusError(f"servo(s) {servos}: no read of their settings came whole in "
                           f"{self.retries + 1 + SETTINGS_TRIES} tries: {NOISE}", bus=self.name,
                           servo_id=noisy[0])
        return {i: ({n: self.table.decode(n, got[i][0], self.table[n].address - start)
                     for n in names} if i in got else None) for i in ids}

    def _read_again(self, servo_id: int, start: int, size: int):
        """A settings read that failed, tried again: its (data, error byte); None when the
        servo stays silent (no corrupted reply in as many tries as the bus retries); else
        `_CORRUPT` once `SETTINGS_TRIES` tries brought no whole reply."""
        silent = corrupt = 0
        for _ in range(SETTINGS_TRIES):
            try:
                return self._link.transact("read of its settings", servo_id,
                                           lambda: self._link.read(servo_id, start, size),
                                           attempts=1, retrying=True)
            except ServoTimeoutError:
                silent += 1
            except PortError:
                raise
            except BusError:
                corrupt += 1
            if not corrupt and silent > self.retries:
                return None
        return _CORRUPT if corrupt else None

    def review_settings(self, settings: Mapping[int, Mapping[str, int] | None]
                        ) -> dict[int, list[Finding]]:
        """`servoconfig.review` of each servo's `settings` (as `read_settings` gives)."""
        address = {n: self.table[n].address
                   for n in get_protocol(self.protocol).settings_registers}
        return {i: review(self.protocol, self._servos[i], self._limits[i], values, address)
                for i, values in settings.items()}

    def report(self, servo_id: int, findings: Sequence[Finding],
               settings: Mapping[str, int] | None = None) -> ServoReport:
        torque_on = bool(settings and settings["torque_enable"])
        return ServoReport(self.name, servo_id, self.servo_name(servo_id), tuple(findings),
                           torque_on)

    def write_settings(self, servo_id: int, values: Mapping[str, int], *,
                       replies: bool = True) -> None:
        """Write `values` {register: value} into one servo, in order, with torque off:
        torque goes off and the EEPROM guard (Torque Enable, or Feetech's Lock) to 0 first,
        and Lock back to 1 afterwards, whatever happens in between. `replies=False`: the
        servo's status level says it does not confirm writes, so those first writes and the
        status level go out unanswered (the rest is then confirmed)."""
        self._ids([servo_id])
        guard = self.EEPROM_GUARD
        level = get_protocol(self.protocol).status_level[0]
        first = dict.fromkeys(("torque_enable", guard), 0)
        with self._lock:
            done = False
            try:
                for name, value in first.items():
                    if replies:
                        self._write_register(servo_id, name, value)
                    else:
                        self._write_blind(servo_id, name, value)
                if not replies and level in values:
                    self._write_blind(servo_id, level, values[level])
                for name, value in values.items():
                    if name not in first and (replies or name != level):
                        self._write_register(servo_id, name, value)
                done = True
            finally:
                if self.EEPROM_RELOCK:
                    try:
                        self._write_register(servo_id, guard, 1)
                    except BusError:
                        if done:  # else the first failure is the one to report
                            raise

    def reboot(self, servo_id: int) -> None:
        """REBOOT one servo (clears a latched hardware error; torque comes back off),
        and wait until it answers again."""
        self._ids([servo_id])
        with self._lock:
            self._link.transact("reboot", servo_id, lambda: self._link.exchange(
                self._send_reboot(servo_id), servo_id, 0))
            deadline = time.monotonic() + REBOOT_TIMEOUT_S
            while True:
                try:
                    self._link.transact("ping after reboot", servo_id,
                                        lambda: self._ping(servo_id), attempts=1)
                    self._after_reset(servo_id)
                    return
                except ServoTimeoutError:
                    if time.monotonic() > deadline:
                        raise ServoTimeoutError(
                            f"did not answer within {REBOOT_TIMEOUT_S} s of a reboot; check "
                            "its power", bus=self.name, servo_id=servo_id) from None

    # ----------------------------------------------------------------- shared machinery

    def _ids(self, ids: Sequence[int] | None) -> tuple[int, ...]:
        if ids is None or ids == self.ids:  # all of them (a tuple; a list is checked)
            return self.ids
        unknown = [i for i in ids if i not in self._servos]
        if unknown:
            raise BusError(f"no servo with id {unknown[0]} on this bus (ids {list(self.ids)})",
                           bus=self.name, servo_id=unknown[0])
        return tuple(ids)

    @property
    def _port(self):
        """The SDK PortHandler the backend's primitives talk through (the link's)."""
        return self._link.port

    def _require_connected(self) -> None:
        self._link.require_open()
        if not self._connected:
            raise BusError("not connected; call connect() first", bus=self.name)

    def _read_register(self, servo_id: int, name: str) -> int:
        reg = self.table[name]
        data, _ = self._link.transact(f"read of {name}", servo_id,
                                      lambda: self._link.read(servo_id, reg.address, reg.size))
        return self.table.decode(name, data)

    def _write_register(self, servo_id: int, name: str, value: int) -> None:
        reg = self.table[name]
        data = self.table.encode(name, value)
        self._link.transact(f"write of {name}={value}", servo_id,
                            lambda: self._link.write(servo_id, reg.address, data))

    def _write_blind(self, servo_id: int, name: str, value: int) -> None:
        """A WRITE that expects no reply (the servo's status level says none comes); should
        one come after all, the next request lets the line go quiet first."""
        reg = self.table[name]
        self._link.write_blind(servo_id, reg.address, self.table.encode(name, value))

    def _write_eeprom(self, servo_id: int, name: str, value: int) -> None:
        """Write an EEPROM register past Feetech's Lock: 0 for the write and back to 1
        after (1, the one valid "on", not whatever odd value was read), however the write
        ends. Torque is never touched: where the EEPROM needs it off (`EEPROM_TORQUE_OFF`)
        the caller checked that it is."""
        guard = self.EEPROM_GUARD
        guarded = guard != "torque_enable" and self._read_register(servo_id, guard)
        done = False
        try:
            if guarded:
                self._write_register(servo_id, guard, 0)
            self._write_register(servo_id, name, value)
            done = True
        finally:
            if guarded:
                try:
                    self._write_register(servo_id, guard, 1)
                except BusError:
                    if done:  # else the first failure is the one to report
                        raise

    def _sync_read_rx(self, start, size: int, ids: Sequence[int], sent: int):
        """The replies to one SYNC_READ (`Transport.collect_replies`); a backend with
        another reply format (Dynamixel's Fast Sync Read) overrides it."""
        return self._link.collect_replies(size, ids, sent)

    def _decode_replies(self, ids: Sequence[int], got: Mapping[int, tuple[bytes, int]]
                        ) -> dict[int, Feedback]:
        """Feedback {id: Feedback} from a feedback read's replies `got` {id: (data, error
        byte)}, in `ids`' order (those that replied)."""
        unpack, at, load_scale = self._feedback_unpacker()
        position, load, temperature, error_at, torque_at = at
        reset = self._reset_data()
        alert = self._alert
        feedback = {}
        for servo_id in ids:
            reply = got.get(servo_id)
            if reply is None:
                continue
            data, error = reply
            if data == reset:
                feedback[servo_id] = Feedback(0, 0.0, 0, 0, torque_on=False, reset=True)
                continue
            values = unpack(data)
            if error_at is not None:
                hardware_error = values[error_at]
            elif alert(error):
                hardware_error = self._read_register(servo_id, self.table.hardware_error)
            else:
                hardware_error = 0
            feedback[servo_id] = Feedback(
                values[position], values[load] / load_scale[servo_id], values[temperature],
                hardware_error, None if torque_at is None else bool(values[torque_at]))
        return feedback

    def _feedback_unpacker(self) -> tuple:
        """(`ControlTable.unpacker` of the feedback layout's registers in its order, where
        it puts position, load, temperature, hardware error and Torque Enable (None: not in
        the layout), {id: load full scale}): built once per layout (connect may remap it)."""
        layout, *unpacker = self._fb_unpack
        if layout is not self._fb_layout:
            layout = self._fb_layout
            wanted = ["present_position", "present_load", "present_temperature",
                      self.table.hardware_error, "torque_enable"]
            names = sorted((n for n in wanted if n in layout.offsets), key=layout.offsets.get)
            at = tuple(names.index(n) if n in names else None for n in wanted)
            unpacker = [self.table.unpacker(layout, names), at,
                        {i: model.load_full_scale for i, model in self._models.items()}]
            self._fb_unpack = (layout, *unpacker)
        return unpacker

    def _timeout(self, missing: Sequence[int], received: Mapping, late: Sequence[int] = (),
                 unasked: Sequence[int] = (), cut: bool = False) -> FeedbackTimeout:
        """`unasked`: missing servos the read's deadline left no retry for; `cut`: it cut
        the read's retries short, so the others had fewer tries than the bus's."""
        if cut and not received and len(unasked) == len(missing):
            return FeedbackTimeout(
                "no servo's reply to the feedback read came within its reply timeout, and the "
                "time given to the read ran out before a retry could tell which servo is silent "
                "or late; check power and cable", bus=self.name, missing_ids=tuple(missing),
                received=received, named=False)
        tries = "the tries there was time for" if cut else f"{self.retries + 1} tries"
        in_a_row = "in every try there was time for" if cut else f"{tries} in a row"
        parts = []
        silent = [i for i in missing if i not in late and i not in unasked]
        if late:
            names = ", ".join(f"{i} ({self.servo_name(i)})" for i in late)
            parts.append(f"servo(s) {names} answered late: their replies came after the "
                         f"reply timeout, {in_a_row}; check Return Delay Time "
                         "and what else is on the bus")
        if silent:
            names = ", ".join(f"{i} ({self.servo_name(i)})" for i in silent)
            parts.append(f"servo(s) {names} gave no valid reply in {tries} (silent, "
                         f"{'answering late, ' if cut else ''}or replies corrupt); check power "
                         "and cable")
        if unasked:
            names = ", ".join(f"{i} ({self.servo_name(i)})" for i in unasked)
            parts.append(f"servo(s) {names} not asked again: the time given to the read ran "
                         "out before their turn")
        return FeedbackTimeout(
            "; ".join(parts) + (". The others answered" if received else ""), bus=self.name,
            missing_ids=tuple(missing), received=received, late_ids=tuple(late))

    def _check_servos(self) -> None:
        absent, wrong = [], []
        for servo_id in self.ids:
            try:
                found, _ = self._link.transact("ping", servo_id, lambda i=servo_id: self._ping(i))
            except ServoTimeoutError:
                absent.append(servo_id)
                continue
            expected = self._servos[servo_id].model_info
            if found != expected.model_number:
                wrong.append((servo_id, expected, found))
        if absent:
            names = ", ".join(f"{i} ({self.servo_name(i)})" for i in absent)
            raise ServoTimeoutError(
                f"servo(s) {names} do not answer on {self.port} at {self.spec.baudrate} baud; "
                "check their power and cable, and that their ids and baud rate match the profile",
                bus=self.name, servo_id=absent[0])
        if wrong:
            servo_id, expected, found = wrong[0]
            found_name = next((m.name for m in MODELS.values() if m.model_number == found
                               and m.protocol == self.protocol), "an unknown model")
            raise BusError(
                f"the profile says {self.servo_name(servo_id)} is a {expected.name} (model number "
                f"{expected.model_number}) but the servo with this id is {found_name} (model "
                f"number {found}); fix the servo's model or id in the profile",
                bus=self.name, servo_id=servo_id)

    def _check_settings(self) -> dict[int, dict[str, int]]:
        """Read every servo's settings; warn about what only slows the figure or leaves it
        less guarded, raise a ServoConfigError naming every servo whose settings refuse the
        start. The settings, when none does."""
        settings = self.read_settings()
        reports = [self.report(i, f, settings[i])
                   for i, f in self.review_settings(settings).items() if f]
        for r in reports:
            if any(f.severity == WARN for f in r.findings):
                self._warn(f"{r.line(WARN)}; `{configure_command(self.profile_path)}` resets it")
        low, high = get_protocol(self.protocol).limit_registers
        wide = [(r.servo_id, r.name, (settings[r.servo_id][low], settings[r.servo_id][high]),
                 self._limits[r.servo_id]) for r in reports
                if any(f.severity == WIDE for f in r.findings)]
        if wide:
            self._warn(wide_limits_warning(self.protocol, self.name, wide, {
                n: self.table[n].address for n in (low, high)}, self.profile_path))
        refused = [r for r in reports if any(f.severity == REFUSE for f in r.findings)]
        if refused:
            raise ServoConfigError(refused, self.profile_path)
        return settings

    def _warn(self, text: str) -> None:
        self.warnings.append(text)
        warnings.warn(ServoConfigWarning(text), stacklevel=3)

    def _zero_return_delay(self, servo_id: int, values: Mapping[str, int]) -> None:
        """Return Delay Time to 0, unless that needs a held servo's torque off (Dynamixel X:
        EEPROM takes writes only with torque off): a servo found with torque on is never
        let go at connect, so it is left as it is, and said so."""
        delay = values["return_delay_time"]
        if not delay:
            return
        if values["torque_enable"] and self.EEPROM_TORQUE_OFF:
            reg = self.table["return_delay_time"]
            self._warn(
                f"bus {self.name!r} servo {servo_id} ({self.servo_name(servo_id)}): Return "
                f"Delay Time (register {reg.address}) is {delay} ({2 * delay} us), so its "
                "replies come that much later; it was found with torque on, and writing it "
                "needs torque off, so it is left as it is. "
                f"`{configure_command(self.profile_path)}` sets it to 0 (with torque off)")
            return
        self._write_eeprom(servo_id, "return_delay_time", 0)

    # ----------------------------------------------------------------- backend primitives

    def _open_port(self, latency_ms: float, slack_ms: float) -> None:
        """Set `self._link.port` to `sdkport.open_port(...)`, and any per-connection state."""
        raise NotImplementedError

    def _after_connect(self) -> None:
        """Backend set-up once every servo checked out (nothing by default)."""

    def _after_reset(self, servo_id: int) -> None:
        """A servo's RAM went back to its defaults (a reboot): redo its RAM set-up."""

    def _reset_data(self) -> bytes | None:
        """The feedback bytes that say a servo's RAM was reset since connect (only a backend
        that set up RAM at connect can tell); None where none do."""
        return None

    def _ping(self, servo_id: int) -> tuple[int, int, int]:
        """(model number, comm result, error byte)."""
        raise NotImplementedError

    def _send_read(self, servo_id: int, address: int, size: int) -> int:
        """Send a READ and arm the reply timeout; the comm result."""
        raise NotImplementedError

    def _send_write(self, servo_id: int, address: int, data: bytes) -> int:
        raise NotImplementedError

    def _send_reboot(self, servo_id: int) -> int:
        raise NotImplementedError

    def _send_goals(self, goals: Mapping[int, int]) -> None:
        """One SYNC_WRITE of goal positions, already checked."""
        raise NotImplementedError

    def _send_sync_write(self, address: int, size: int, values: Mapping[int, bytes]) -> None:
        """One SYNC_WRITE of `size` bytes at `address`, `values` {id: bytes} (no reply);
        a BusError if it was not sent."""
        raise NotImplementedError

    def _sync_read_tx(self, start: int, size: int, ids: Sequence[int]) -> int:
        """Send a SYNC_READ request and arm the reply timeout; the comm result."""
        raise NotImplementedError

    def _sync_read_bytes(self, size: int, n_servos: int) -> int:
        """Bytes on the wire of one sync read (request and replies) of `size` each."""
        raise NotImplementedError

    def _sync_reply_bytes(self, size: int, n_servos: int) -> int | None:
        """Bytes of the replies to one sync read of `size` each, every servo answering
        (one status packet each); None where they do not all come unasked."""
        return n_servos * (self.STATUS_BYTES + size)

    def _rx_status(self) -> tuple[int, bytes, int, int]:
        """The next status packet: (id, parameter bytes, error byte, comm result)."""
        raise NotImplementedError

    def _alert(self, error: int) -> bool:
        """Whether a status packet's error byte says a hardware error is latched."""
        raise NotImplementedError

    def _packet_error(self, error: int) -> str:
        """Why the servo refused an instruction, from its error byte; "" if it did not."""
        raise NotImplementedError

    def _request_corrupted(self, error: int) -> bool:
        """Whether the error byte says the request arrived failing its checksum (and so
        was not obeyed: the transport tries again)."""
        raise NotImplementedError

    def _describe(self, comm: int) -> str:
        raise NotImplementedError

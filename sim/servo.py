"""One simulated servo, protocol neutral: its registers, its access rules and its faults.

Pure with respect to time: every method that moves the horn takes ``now_s``
from the caller (the bus server's monotonic clock, or a test's fake clock);
the motion itself is `sim.motion`'s. A servo catches up on the motion only
when something asks (a request that names it, a peek), so the profile is
evaluated in closed form from wherever the horn is: the catch-up costs the
same after 1 ms or an hour, and a reply is never late for the idle time before
its request (integrated in 1 ms steps, a 20-servo sync read cost 150 ms of CPU
after 10 s of quiet, four times the SDKs' timeout). Load, current, temperature
and voltage follow from that motion. The physical encoder angle is the state;
each protocol's firmware (a `Servo` subclass beside its codec in
`sim.protocols`) maps it to the present position and defines the modes and
limits. Indirect addressing and an obstacle that blocks the horn (fault
``blocked``: the load saturates, then the overload shutdown fires) are
modelled here; there is no gravity or external load otherwise.

Present_* registers are published lazily, on `refresh` before a read.
`write_error` returns Dynamixel Protocol 2.0 error numbers; the Feetech
servo has none on the wire (it silently ignores what it refuses).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sim.motion import Motion, step_motion
from sim.tables import EEPROM, Field, Model

# Protocol 2.0 status error numbers (bits 0..6 of the error byte).
OK = 0
RESULT_FAIL = 1
INSTRUCTION_ERROR = 2
CRC_ERROR = 3
DATA_RANGE_ERROR = 4
DATA_LENGTH_ERROR = 5
DATA_LIMIT_ERROR = 6
ACCESS_ERROR = 7
# Protocol 1.0 only: a Goal Position outside CW..CCW Angle Limit (status bit 1).
ANGLE_LIMIT_ERROR = 8

# Hardware error bits, the same positions in Dynamixel Hardware Error Status
# and Feetech Status.
HARDWARE_ERROR_BITS = {"input_voltage": 0x01, "overheating": 0x04, "overload": 0x20}

AMBIENT_C = 28.0
# First-order thermal model: the winding heads for ambient + rise × effort² with a time
# constant. At full effort (a blocked horn) it heads for 93 °C, so it crosses the X-series
# limits (70..80 °C) in 2..4 min and the STS3215's 70 °C in about 2 min: estimates, neither
# maker publishes the figures, chosen so a stall overheats within plausible minutes.
_THERMAL_TAU_S = 120.0
_STALL_RISE_C = 65.0
_OVERHEAT_HYSTERESIS_C = 5.0  # how far below the limit an overheat stops holding (estimate)
# REBOOT (Dynamixel): the servo answers, then stays silent while it restarts. ROBOTIS
# publishes no figure; hosts wait hundreds of ms (estimate).
REBOOT_S = 0.3
_FULL_TORQUE_ERROR_TICKS = 20.0  # position error a blocked horn needs for full torque (estimate)


class Servo:
    """Registers + motion. Vendor subclasses define the mode logic and register mapping."""

    def __init__(self, model: Model, servo_id: int, now_s: float = 0.0,
                 baudrate: int | None = None):
        self.model = model
        self.table = model.table
        self.regs = bytearray(self.table.size)
        self._readers, self._writers = self.table.readers, self.table.writers
        self._id_address = self.table["id"].address
        # Registers read on every request, one byte each on every model: read in place.
        self._torque_at = self.table["torque_enable"].address
        self._baud_at = self.table["baud_rate"].address
        self._delay_at = self.table["return_delay_time"].address
        self._error_reader = self._readers.get(self._error_field)  # None: kept elsewhere (1.0)
        self._temperature_limit_reader = self._readers[self._temperature_limit_field]
        self._baud_rates = model.listen_rates
        # (address, length) of a read, or its source addresses (`_sources`) → the published
        # fields it needs
        self._wanted: dict[tuple[int, int], tuple[str, ...]] = {}
        self._wanted_from: dict[tuple[int, ...], tuple[str, ...]] = {}
        self._sources_cache: dict[tuple, tuple[int, ...]] = {}
        self.motion = Motion(self._initial_encoder(), 0.0)
        self.t_s = now_s
        self.temperature_c = AMBIENT_C
        self.registered: tuple[int, bytes] | None = None  # REG_WRITE waiting for ACTION
        self.backup: bytes | None = None  # CONTROL_TABLE_BACKUP's copy, kept through power cycles
        self.booting_until_s = float("-inf")  # silent until then (REBOOT)
        self.absent = False
        self.unplugged = False  # no cable: it hears nothing and says nothing (sim unplug)
        self.corrupt_reply = False
        self.corrupt_request = False  # fault: requests arrive with a bad checksum
        # Fault "supply_sag": (since s, volts per s, down to V) the supply ramps down.
        self.sag: tuple[float, float, float] | None = None
        self.delay_reply_s = 0.0
        self.blocked = False  # an obstacle holds the horn (fault "blocked")
        self._push = 0.0  # effort against the obstacle
        self._stalled_s = 0.0  # how long it has pushed at full torque
        self._fresh: set[str] = set()  # present_* fields up to date with the motion
        self._publishers = self._make_publishers()
        self._load_defaults(eeprom=True)
        self.set("id", servo_id)
        if baudrate is not None:  # set up for this bus, as a user would have done once
            self.set("baud_rate", model.baud_code(baudrate))
        self._persisted = bytes(self.regs)  # EEPROM as it would survive a power cycle
        self._boot()

    # --- registers -------------------------------------------------------------------------
    def get(self, name: str) -> int:
        try:
            reader = self._readers[name]
        except KeyError:
            self._field(name)  # raises the error naming the fields
            raise
        return reader(self.regs)

    def set(self, name: str, value: int) -> None:
        """Raw register write: no access rules, no side effects (``poke``)."""
        try:
            writer = self._writers[name]
        except KeyError:
            self._field(name)
            raise
        writer(self.regs, value)

    def _field(self, name: str) -> Field:
        try:
            return self.table[name]
        except KeyError:
            raise KeyError(
                f"servo {self.servo_id} ({self.model.name}) has no field {name!r}; "
                f"fields: {', '.join(f.name for f in self.table.fields)}"
            ) from None

    @property
    def servo_id(self) -> int:
        return self.regs[self._id_address]

    @property
    def baudrate(self) -> int | None:
        return self._baud_rates.get(self.regs[self._baud_at])

    @property
    def torque_on(self) -> bool:
        return self.regs[self._torque_at] != 0

    @property
    def return_delay_s(self) -> float:
        # Both vendors count Return Delay Time in 2 µs units.
        return 2e-6 * self.regs[self._delay_at] + self.delay_reply_s

    def read(self, address: int, length: int) -> bytes:
        if self._touches_indirect(address, length):
            return bytes(map(self.regs.__getitem__, self._sources(address, length)))
        return bytes(self.regs[address:address + length])

    def read_error(self, address: int, length: int) -> int:
        if length <= 0:
            return DATA_LENGTH_ERROR
        if address + length > self.table.size:
            return ACCESS_ERROR
        return OK

    def write_error(self, address: int, data: bytes) -> int:
        """Why a WRITE of `data` at `address` would be refused (0 if it would not)."""
        if not data:
            return DATA_LENGTH_ERROR
        if address + len(data) > self.table.size:
            return ACCESS_ERROR
        if not self._touches_indirect(address, len(data)):
            return self._direct_write_error(address, data)
        for run_address, run in self._runs(address, data):
            error = self._direct_write_error(run_address, run)
            if error:
                return error
        return OK

    def write(self, address: int, data: bytes, now_s: float) -> None:
        """Apply a validated write, with the side effects the firmware has."""
        self.advance(now_s)
        regs = self.regs
        runs = (self._runs(address, data) if self._touches_indirect(address, len(data))
                else ((address, data),))
        for run_address, run in runs:
            old = []
            for name, reader in self.table.write_plan(run_address, len(run)).written:
                old.append((name, reader(regs)))
            # The encoder angle is the state, so a new homing offset or direction makes the
            # present position jump, as on the real servo.
            regs[run_address:run_address + len(run)] = run
            for name, value in old:
                self._after_write(name, value)
        self._fresh.clear()

    def _direct_write_error(self, address: int, data: bytes) -> int:
        plan = self.table.write_plan(address, len(data))
        # A byte no field holds: the X-series firmware answers Access Error, and the write
        # changes nothing (a field cut in two is a length error, below).
        if plan.holes_only and self.undefined_write_refused:
            return ACCESS_ERROR
        for check in plan.checks:
            if check.refused is not None:
                return DATA_LENGTH_ERROR if check.refused == "cut" else ACCESS_ERROR
            f = check.field
            if f.area == EEPROM and self.eeprom_needs_torque_off and self.torque_on:
                return ACCESS_ERROR
            value = check.decode(data)
            if not f.in_range(value):
                return DATA_RANGE_ERROR
            limit_error = self._value_error(f.name, value)
            if limit_error:
                return limit_error
        return OK

    # --- indirect addressing -----------------------------------------------------------------
    def _touches_indirect(self, address: int, length: int) -> bool:
        first, last = self.table.indirect_span
        return address <= last and first < address + length

    def _indirect_target(self, data_address: int) -> int:
        pointer = self.table.indirect[data_address]
        return self.regs[pointer] | self.regs[pointer + 1] << 8

    def _sources(self, address: int, length: int) -> tuple[int, ...]:
        """Where each byte of a read at `address` comes from: Indirect Data bytes from where
        their Indirect Address points. Cached on the pointers it depends on (a feedback
        read through Indirect Data repeats every tick with the same mapping)."""
        lo, hi = self.table.pointer_span(address, length)
        key = (address, length, bytes(self.regs[lo:hi]))
        found = self._sources_cache.get(key)
        if found is None:
            indirect = self.table.indirect
            found = tuple(self._indirect_target(a) if a in indirect else a
                          for a in range(address, address + length))
            if len(self._sources_cache) > 64:  # remapped over and over: keep it small
                self._sources_cache.clear()
            self._sources_cache[key] = found
        return found

    def _runs(self, address: int, data: bytes) -> list[tuple[int, bytes]]:
        """The write as contiguous (address, bytes) runs once Indirect Data bytes are sent
        on to where their Indirect Address points."""
        if not self._touches_indirect(address, len(data)):
            return [(address, data)]
        runs: list[tuple[int, bytearray]] = []
        for k, byte in enumerate(data):
            a = address + k
            if a in self.table.indirect:
                a = self._indirect_target(a)
            if runs and runs[-1][0] + len(runs[-1][1]) == a:
                runs[-1][1].append(byte)
            else:
                runs.append((a, bytearray([byte])))
        return [(a, bytes(run)) for a, run in runs]

    def _load_defaults(self, eeprom: bool) -> None:
        for f in self.table.fields:
            if eeprom or f.area != EEPROM:
                self.regs[f.address:f.address + f.size] = f.encode(f.default)

    def _boot(self) -> None:
        """Power-on: RAM to defaults, goal holds the present position."""
        # An overheat holds until the motor has cooled some way below the limit.
        limit = self.get(self._temperature_limit_field)
        still_hot = (self.temperature_c >= limit
                     or (self.hardware_error_bits & HARDWARE_ERROR_BITS["overheating"]
                         and self.temperature_c > limit - _OVERHEAT_HYSTERESIS_C))
        self._load_defaults(eeprom=False)
        self.registered = None
        self.motion = Motion(self.motion.position, 0.0)
        self._fresh.clear()
        self.set("goal_position", self._hold_goal())
        if still_hot:
            self._raise_error("overheating")  # a reboot does not cool the motor

    # --- faults and maintenance --------------------------------------------------------------
    def latch_hardware_error(self, kind: str) -> None:
        """An injected hardware error of `kind` (an overheat also heats the servo past its
        limit, so it holds until it has cooled)."""
        if kind not in HARDWARE_ERROR_BITS:
            raise ValueError(
                f"unknown hardware error kind {kind!r}; use one of {', '.join(HARDWARE_ERROR_BITS)}"
            )
        if kind == "overheating":
            self.temperature_c = max(self.temperature_c,
                                     float(self.get(self._temperature_limit_field) + 3))
        self._raise_error(kind)

    def _raise_error(self, kind: str) -> None:
        """Set the error bit; the torque goes off only if the Shutdown mask (Feetech:
        Unloading Condition) has the bit (e-manual, Shutdown (63): a bit cleared there
        still reports the error, but the torque stays on)."""
        bit = HARDWARE_ERROR_BITS[kind]
        self.set(self._error_field, self._error_reader(self.regs) | bit)
        if self.shutdown_bits:
            self.set("torque_enable", 0)
        self._fresh.clear()

    @property
    def shutdown_bits(self) -> int:
        """Latched errors that hold the torque off until a reboot."""
        return self.hardware_error_bits & self.get(self._shutdown_field)

    @property
    def hardware_error_bits(self) -> int:
        return self._error_reader(self.regs)

    def brownout(self, now_s: float) -> None:
        """Supply dipped: RAM back to defaults, EEPROM as last persisted, errors cleared."""
        self.advance(now_s)
        self.regs[:] = self._persisted
        self._boot()

    def store_backup(self) -> None:
        self.backup = bytes(self.regs)

    def restore_backup(self, now_s: float) -> None:
        """Every writable field back as stored; EEPROM kept through a power cycle."""
        self.advance(now_s)
        for f in self.table.fields:
            if f.access == "RW":
                self.regs[f.address:f.address + f.size] = self.backup[f.address:f.address + f.size]
        self._persisted = self._persisted_after_write()
        self._fresh.clear()

    def reboot(self, now_s: float) -> None:
        self.advance(now_s)
        self._boot()
        self.booting_until_s = now_s + REBOOT_S

    def hears(self, now_s: float, baudrate: int) -> bool:
        """Whether a request sent at `baudrate` that ends at `now_s` reaches it: it is not
        silent (absent, unplugged or rebooting) and its Baud Rate register says that rate
        (or one it cannot name)."""
        if self.absent or self.unplugged or now_s < self.booting_until_s:
            return False
        rate = self.baudrate
        return rate is None or rate == baudrate

    def factory_reset(self, keep: tuple[str, ...], now_s: float) -> None:
        self.advance(now_s)
        kept = {name: self.get(name) for name in keep}
        self._load_defaults(eeprom=True)
        for name, value in kept.items():
            self.set(name, value)
        self._persisted = bytes(self.regs)
        self._boot()

    def hand_move(self, present_ticks: int, now_s: float) -> None:
        """Back-drive the horn so the present position reads `present_ticks`."""
        self.advance(now_s)
        if self.torque_on:
            raise ValueError(
                f"servo {self.servo_id} has torque on and holds its position; "
                "turn torque off (torque_enable = 0) before moving it by hand"
            )
        self.motion = Motion(self._encoder_from_present(int(present_ticks)), 0.0)
        self._fresh.clear()

    def hold_by_hand(self, present_ticks: int, now_s: float) -> None:
        """Turn the horn against the motor to `present_ticks` and hold it there: the hand is
        an obstacle (as with fault ``blocked``), so the effort rises with the error the
        controller cannot close and, at full torque for the overload time, the shutdown
        fires. Clearing the faults lets go."""
        self.advance(now_s)
        self.motion = Motion(self._encoder_from_present(int(present_ticks)), 0.0)
        self.blocked = True
        self._fresh.clear()

    # --- time -------------------------------------------------------------------------------
    def advance(self, now_s: float) -> None:
        dt = now_s - self.t_s
        if dt <= 0:
            return
        drive = self._drive() if self.regs[self._torque_at] else None
        m = self.motion
        if drive is None:  # torque off: the horn rests where it is (or where a hand puts it)
            self.motion = Motion(m.position, 0.0, 0.0)
        elif self.blocked:
            self._push_against_obstacle(drive, dt)
        else:
            goal, velocity_goal, v_max, a_max = drive
            self.motion = step_motion(m, goal=goal, velocity_goal=velocity_goal, v_max=v_max,
                                      a_max=a_max, dt=dt)
        self._heat(dt)
        self.t_s = now_s
        if self.sag is not None:
            self._check_supply()
        self._fresh.clear()

    def _heat(self, dt: float) -> None:
        """Temperature after `dt` at the present effort, in closed form; crossing the limit
        on the way raises the overheating error there (and cools from then on if the
        shutdown cut the torque)."""
        target = AMBIENT_C + _STALL_RISE_C * self.effort() ** 2
        t0 = self.temperature_c
        if t0 == target:  # already where this effort holds it (at rest, at ambient)
            return
        limit = float(self._temperature_limit_reader(self.regs))
        if t0 < limit < target:
            cross_s = _THERMAL_TAU_S * math.log((target - t0) / (target - limit))
            if cross_s <= dt:
                self.temperature_c = t0 = limit
                self._raise_error("overheating")
                dt -= cross_s
                target = AMBIENT_C + _STALL_RISE_C * self.effort() ** 2
        self.temperature_c = target + (t0 - target) * math.exp(-dt / _THERMAL_TAU_S)

    def heard(self, now_s: float) -> None:
        """An instruction packet went by on the bus (any ID). Only a watchdog cares."""

    def refresh(self, now_s: float, address: int | None = None, length: int = 0) -> None:
        """Advance to `now_s` and bring the present_* registers a read of `length` bytes at
        `address` will see (all of them without an address) up to date.

        Lazy, because most advances (every write) are never read, and most reads want a
        few fields."""
        self._refresh(now_s, address, length)

    def answer_read(self, now_s: float, address: int, length: int) -> tuple[int, bytes]:
        """A READ of `length` bytes at `address` at `now_s`: `refresh`, then (error, the
        bytes read: none on an error)."""
        sources = self._refresh(now_s, address, length)
        error = self.read_error(address, length)
        if error:
            return error, b""
        if sources is not None:  # through Indirect Data: where `refresh` found they come from
            return OK, bytes(map(self.regs.__getitem__, sources))
        return OK, self.read(address, length)

    def _refresh(self, now_s: float, address: int | None, length: int) -> tuple[int, ...] | None:
        """`refresh`; the source addresses of the bytes read if the read reaches Indirect
        Data, else None."""
        self.advance(now_s)
        publishers = self._publishers
        sources = None
        if address is None:
            wanted = publishers.keys()
        elif self._touches_indirect(address, length):
            # Only what the bytes read come from, wherever Indirect Data points them.
            sources = self._sources(address, length)
            wanted = self._wanted_from.get(sources)
            if wanted is None:
                names = dict.fromkeys(f.name for a in sources for f in self.table.overlapping(a, 1)
                                      if f.name in publishers)
                if len(self._wanted_from) > 64:
                    self._wanted_from.clear()
                wanted = self._wanted_from[sources] = tuple(names)
        else:
            wanted = self._wanted.get((address, length))
            if wanted is None:  # a handful of distinct reads per client: cache them
                wanted = self._wanted[address, length] = tuple(
                    f.name for f in self.table.overlapping(address, length) if f.name in publishers)
        fresh, regs, writers = self._fresh, self.regs, self._writers
        for name in wanted:
            if name not in fresh:
                writers[name](regs, publishers[name]())
                fresh.add(name)
        return sources

    def _push_against_obstacle(self, drive, dt: float) -> None:
        """The horn cannot move; the controller's effort saturates with the error it
        cannot close, and at full torque for long enough the overload shutdown fires."""
        goal, velocity_goal = drive[:2]
        m = self.motion
        demand = (goal - m.position) / _FULL_TORQUE_ERROR_TICKS if goal is not None else (
            velocity_goal / self.model.no_load_speed_tps * 4.0)
        self._push = max(-1.0, min(1.0, demand))
        self.motion = Motion(m.position, 0.0, 0.0)
        self._stalled_s = self._stalled_s + dt if abs(self._push) >= 1.0 else 0.0
        overload = HARDWARE_ERROR_BITS["overload"]
        if self._stalled_s > self._overload_after_s() and not self.hardware_error_bits & overload:
            self._raise_error("overload")

    def effort(self) -> float:
        """Signed share of stall torque the motor spends (acceleration + viscous friction)."""
        if not self.regs[self._torque_at]:
            return 0.0
        if self.blocked:
            return self._push
        m = self.motion
        raw = 0.6 * m.accel / self.model.max_accel_tps2 + 0.15 * m.velocity / self.model.no_load_speed_tps
        return max(-1.0, min(1.0, raw))

    # --- vendor hooks -----------------------------------------------------------------------
    eeprom_needs_torque_off = True
    undefined_write_refused = False
    _error_field = "hardware_error_status"
    _temperature_limit_field = "temperature_limit"
    _shutdown_field = "shutdown"

    def _initial_encoder(self) -> float:
        """Where the horn rests at power-on: the middle of its position range."""
        return self.model.position_ticks / 2

    def _overload_after_s(self) -> float:
        return 1.0  # not published for the X series; an estimate

    def _drive(self) -> tuple[float | None, float, float, float]:
        """With torque on: (goal encoder ticks or None, velocity goal, v_max, a_max), ticks and s."""
        raise NotImplementedError

    def _make_publishers(self) -> dict[str, Callable[[], int]]:
        """present_* field name → how to compute it from the motion (vendor specific)."""
        raise NotImplementedError

    def _supply_v(self) -> float:
        if self.sag is None:
            return self.model.nominal_voltage_v
        since_s, volts_per_s, to_v = self.sag
        return max(to_v, self.model.nominal_voltage_v - volts_per_s * (self.t_s - since_s))

    def _voltage_v(self, sag_v: float) -> float:
        """Supply voltage: sags with effort, and with the supply (fault ``supply_sag``); out
        of limits while an injected input voltage error holds."""
        if self.sag is None and self.hardware_error_bits & HARDWARE_ERROR_BITS["input_voltage"]:
            return self.get("min_voltage_limit") / 10.0 - 0.5
        return self._supply_v() - sag_v * abs(self.effort())

    def _check_supply(self) -> None:
        """A sagging supply below Min Voltage Limit (0.1 V units, both vendors) raises the
        input voltage error, which the Shutdown mask may make cut the torque."""
        bit = HARDWARE_ERROR_BITS["input_voltage"]
        if (self.sag is not None and not self.hardware_error_bits & bit
                and 10 * self._supply_v() < self.get("min_voltage_limit")):
            self._raise_error("input_voltage")

    def _encoder_from_present(self, present: float) -> float:
        raise NotImplementedError

    def _present_from_encoder(self, encoder: float) -> float:
        raise NotImplementedError

    def _hold_goal(self) -> int:
        return round(self._present_from_encoder(self.motion.position))

    def _value_error(self, name: str, value: int) -> int:
        return OK

    def _after_write(self, name: str, old: int) -> None:
        if name == "torque_enable":
            if self.shutdown_bits:
                self.set("torque_enable", 0)  # shutdown holds until reboot
            elif self.get("torque_enable") and not old:
                self.set("goal_position", self._hold_goal())
        if self.table.by_name[name].area == EEPROM:
            self._persisted = self._persisted_after_write()

    def _persisted_after_write(self) -> bytes:
        end = self.table.eeprom_end
        return bytes(self.regs[:end]) + self._persisted[end:]

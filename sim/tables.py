"""Control tables and servo models, as data.

A `ControlTable` is a tuple of `Field`s (address, size, EEPROM/RAM area, R/RW
access, default, value range, signedness). A `Model` joins a table to the
physical figures the motion model needs (no-load speed, units). Values come
from the ROBOTIS e-manual control tables (X-series, Protocol 2.0) and the
Feetech SMS/STS memory table; where a figure is not published (acceleration
limit, stall current of the STS3215) the number is a plausible estimate and
says so.

Field names are snake_case control-table names (``goal_position``,
``present_position`` ...), the names `SimulatedBus.peek`/`poke` take.
"""

from __future__ import annotations

import functools
import itertools
import operator
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Literal

EEPROM = "eeprom"
RAM = "ram"


@dataclass(frozen=True)
class Field:
    name: str
    address: int
    size: int
    area: Literal["eeprom", "ram"]
    access: Literal["R", "RW"] = "RW"
    default: int = 0
    lo: int | None = None
    hi: int | None = None
    signed: bool = False  # two's complement (Dynamixel)
    sign_bit: int | None = None  # sign-magnitude with the sign at this bit (Feetech)
    big_endian: bool = False  # high byte first (Feetech SCS)

    def encode(self, value: int) -> bytes:
        """Register bytes (little-endian, or big on the SCS) for `value`; raw, no range check."""
        if self.sign_bit is not None:
            value = (-value) | (1 << self.sign_bit) if value < 0 else value
        order = "big" if self.big_endian else "little"
        return (value & ((1 << (8 * self.size)) - 1)).to_bytes(self.size, order)

    def decode(self, raw: bytes) -> int:
        value = int.from_bytes(raw, "big" if self.big_endian else "little", signed=self.signed)
        if self.sign_bit is not None and value & (1 << self.sign_bit):
            return -(value & ~(1 << self.sign_bit))
        return value

    def in_range(self, value: int) -> bool:
        return (self.lo is None or value >= self.lo) and (self.hi is None or value <= self.hi)

    def reader(self, at: int | None = None) -> Callable[[bytes | bytearray], int]:
        """`decode` of this field straight from the register bytes (or from bytes holding
        it at offset `at`: a write's data). A servo reads ~40 fields per servo per sync
        write + sync read, so the common cases skip the generic decode: one unsigned byte
        is a C-level item lookup, a 2- or 4-byte field one precompiled `struct` unpack (a
        third of `int.from_bytes` on a slice)."""
        a = self.address if at is None else at
        end = a + self.size
        if self.size not in _STRUCT_CODES or (self.sign_bit is not None and self.signed):
            decode = self.decode
            return lambda regs: decode(regs[a:end])
        if self.sign_bit is not None:  # sign-magnitude (Feetech)
            unpack, bit = self._struct(signed=False).unpack_from, 1 << self.sign_bit

            def read_sign_magnitude(regs: bytes | bytearray) -> int:
                value = unpack(regs, a)[0]
                return -(value & ~bit) if value & bit else value
            return read_sign_magnitude
        if self.size == 1 and not self.signed:
            return operator.itemgetter(a)
        unpack = self._struct(self.signed).unpack_from
        return lambda regs: unpack(regs, a)[0]

    def writer(self) -> Callable[[bytearray, int], None]:
        """`encode` of this field straight into the register bytes (raw, no range check)."""
        a, end, encode = self.address, self.address + self.size, self.encode
        if self.size not in _STRUCT_CODES:
            def write(regs: bytearray, value: int) -> None:
                regs[a:end] = encode(int(value))
            return write
        pack, mask = self._struct(signed=False).pack_into, (1 << (8 * self.size)) - 1
        if self.sign_bit is not None:  # sign-magnitude (Feetech)
            bit = 1 << self.sign_bit

            def write_sign_magnitude(regs: bytearray, value: int) -> None:
                value = int(value)
                pack(regs, a, ((-value) | bit if value < 0 else value) & mask)
            return write_sign_magnitude

        def write_masked(regs: bytearray, value: int) -> None:
            pack(regs, a, int(value) & mask)
        return write_masked

    def _struct(self, signed: bool) -> struct.Struct:
        code = _STRUCT_CODES[self.size]
        return struct.Struct((">" if self.big_endian else "<") + (code if signed else code.upper()))


_STRUCT_CODES = {1: "b", 2: "h", 4: "i"}


@dataclass(frozen=True)
class WriteCheck:
    """One field a write reaches: refused whatever the value (`refused`: the write cuts it
    in two, or it is read-only), or else its value, `decode`d from the written data, is
    checked."""

    field: Field
    refused: Literal["cut", "read_only"] | None
    decode: Callable[[bytes], int] | None


@dataclass(frozen=True)
class WritePlan:
    """A write's range as the table lays it out: whether it holds only bytes no field has
    (and cuts none), each field's check in address order up to the first refused
    outright, and (name, reader) of every field it overlaps."""

    holes_only: bool
    checks: tuple[WriteCheck, ...]
    written: tuple[tuple[str, Callable[[bytearray], int]], ...]


@dataclass(frozen=True)
class ControlTable:
    fields: tuple[Field, ...]
    by_name: MappingProxyType = field(init=False, repr=False, compare=False)
    size: int = field(init=False)
    eeprom_end: int = field(init=False)  # first address past the EEPROM area
    # Indirect Data address → address of the Indirect Address field that points it somewhere.
    indirect: MappingProxyType = field(init=False, repr=False, compare=False)
    indirect_span: tuple[int, int] = field(init=False)  # [first, last] Indirect Data address
    _overlap_cache: dict = field(init=False, repr=False, compare=False)
    _holes_cache: dict = field(init=False, repr=False, compare=False)
    # Field name → its `Field.reader` / `Field.writer`, built once per table.
    readers: MappingProxyType = field(init=False, repr=False, compare=False)
    writers: MappingProxyType = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        ordered = tuple(sorted(self.fields, key=lambda f: f.address))
        for a, b in itertools.pairwise(ordered):
            if a.address + a.size > b.address:
                raise ValueError(f"control table fields {a.name!r} and {b.name!r} overlap")
        object.__setattr__(self, "fields", ordered)
        object.__setattr__(self, "by_name", MappingProxyType({f.name: f for f in ordered}))
        object.__setattr__(self, "size", ordered[-1].address + ordered[-1].size)
        object.__setattr__(self, "eeprom_end", max(
            (f.address + f.size for f in ordered if f.area == EEPROM), default=0))
        by_name = self.by_name
        indirect = {f.address: by_name[f.name.replace("_data_", "_address_")].address
                    for f in ordered if f.name.startswith("indirect_data_")}
        object.__setattr__(self, "indirect", MappingProxyType(indirect))
        object.__setattr__(self, "indirect_span",
                           (min(indirect), max(indirect)) if indirect else (-1, -1))
        object.__setattr__(self, "_overlap_cache", {})
        object.__setattr__(self, "_holes_cache", {})
        object.__setattr__(self, "readers", MappingProxyType({f.name: f.reader() for f in ordered}))
        object.__setattr__(self, "writers", MappingProxyType({f.name: f.writer() for f in ordered}))

    def __getitem__(self, name: str) -> Field:
        return self.by_name[name]

    def overlapping(self, address: int, length: int) -> tuple[Field, ...]:
        key = (address, length)
        found = self._overlap_cache.get(key)
        if found is None:  # a handful of distinct ranges per client: cache them
            found = tuple(f for f in self.fields
                          if f.address < address + length and address < f.address + f.size)
            self._overlap_cache[key] = found
        return found

    def pointer_span(self, address: int, length: int) -> tuple[int, int]:
        """[lo, hi) of the Indirect Address bytes the Indirect Data bytes among `address`
        .. + `length` are pointed by (an empty span when there are none)."""
        key = ("pointers", address, length)
        found = self._overlap_cache.get(key)
        if found is None:
            pointers = [self.indirect[a] for a in range(address, address + length)
                        if a in self.indirect]
            found = (min(pointers), max(pointers) + 2) if pointers else (0, 0)
            self._overlap_cache[key] = found
        return found

    def holes_only(self, address: int, length: int) -> bool:
        """Whether bytes `address` .. + `length` hold a byte no field has and cut no field
        in two (what the X-series refuses with an Access Error)."""
        key = (address, length)
        found = self._holes_cache.get(key)
        if found is None:
            fields = self.overlapping(address, length)
            found = (sum(f.size for f in fields) < length
                     and all(f.address >= address and f.address + f.size <= address + length
                             for f in fields))
            self._holes_cache[key] = found
        return found

    def write_plan(self, address: int, length: int) -> WritePlan:
        """What a write of `length` bytes at `address` is checked against (see `WritePlan`),
        worked out once per range: a client writes the same few ranges over and over."""
        key = ("write", address, length)
        found = self._overlap_cache.get(key)
        if found is None:
            checks = []
            for f in self.overlapping(address, length):
                if f.address < address or f.address + f.size > address + length:
                    checks.append(WriteCheck(f, "cut", None))
                    break
                if f.access == "R":
                    checks.append(WriteCheck(f, "read_only", None))
                    break
                checks.append(WriteCheck(f, None, f.reader(at=f.address - address)))
            found = WritePlan(self.holes_only(address, length), tuple(checks), tuple(
                (f.name, self.readers[f.name]) for f in self.overlapping(address, length)))
            self._overlap_cache[key] = found
        return found

    def with_changes(self, drop: tuple[str, ...] = (), **changes: dict) -> ControlTable:
        """A copy with fields dropped and some attributes changed, for a sibling model."""
        return ControlTable(tuple(
            replace(f, **changes.get(f.name, {})) for f in self.fields if f.name not in drop
        ))


@dataclass(frozen=True)
class Model:
    name: str
    protocol: Literal["dynamixel2", "feetech-sts", "dynamixel1", "feetech-scs"]
    model_number: int
    table: ControlTable
    no_load_speed_rpm: float
    max_accel_tps2: float  # ticks/s² when the profile sets no limit (estimate)
    nominal_voltage_v: float
    operating_modes: frozenset[int]
    load_field: str  # present_load (0.1 %) or present_current
    current_unit_ma: float = 1.0
    stall_current_ma: float = 1000.0
    # Ticks a whole turn would take: 4096, or 1024 ticks over 300 deg (AX, SCS0009) = 1228.8.
    ticks_per_rev: float = 4096
    position_ticks: int = 4096  # positions 0 .. position_ticks - 1 (joint mode)
    # Protocol 1.0 and SCS, per model: whether the firmware answers BULK_READ / SYNC_READ.
    bulk_read: bool = False
    velocity_unit_rpm: float = 0.111  # Protocol 1.0 Moving Speed / Present Speed unit
    # (code, bps) this model has beyond its protocol's `BAUD_RATES` (the MX's 250..252).
    more_baud_rates: tuple[tuple[int, int], ...] = ()

    @functools.cached_property  # read by every servo's `baudrate`
    def baud_rates(self) -> Mapping[int, int]:
        """Baud Rate register value → bits per second."""
        if not self.more_baud_rates:
            return BAUD_RATES[self.protocol]
        return MappingProxyType({**BAUD_RATES[self.protocol], **dict(self.more_baud_rates)})

    @functools.cached_property  # read by every servo's `baudrate`
    def listen_rates(self) -> Mapping[int, int]:
        """Baud Rate register value → the bits per second a servo set to it listens at:
        `baud_rates`' (the usual rates, as a client sets them) and, in Protocol 1.0, every
        other value the register takes by the e-manual's formula (`protocol1_bps`)."""
        if self.protocol != "dynamixel1":
            return self.baud_rates
        field = self.table["baud_rate"]
        return MappingProxyType({**{code: protocol1_bps(code) for code in range(256)
                                    if field.in_range(code)}, **self.baud_rates})

    def baud_code(self, baudrate: int) -> int:
        for code, bps in self.baud_rates.items():
            if bps == baudrate and self.table["baud_rate"].in_range(code):
                return code
        supported = sorted(bps for code, bps in self.baud_rates.items()
                           if self.table["baud_rate"].in_range(code))
        raise ValueError(f"{self.name} cannot run at {baudrate} baud; "
                         f"choose one of {', '.join(map(str, supported))}")

    @functools.cached_property  # read on every motion step
    def no_load_speed_tps(self) -> float:
        return self.no_load_speed_rpm * self.ticks_per_rev / 60.0


BAUD_RATES = MappingProxyType({
    "dynamixel2": MappingProxyType({0: 9600, 1: 57_600, 2: 115_200, 3: 1_000_000, 4: 2_000_000,
                                    5: 3_000_000, 6: 4_000_000, 7: 4_500_000}),
    # Feetech's SMS_STS headers (SMS_STS_1M .. SMS_STS_38400), not 57 600 / 38 400 / 19 200.
    "feetech-sts": MappingProxyType({0: 1_000_000, 1: 500_000, 2: 250_000, 3: 128_000,
                                     4: 115_200, 5: 76_800, 6: 57_600, 7: 38_400}),
    # Protocol 1.0: bps = 2 000 000 / (value + 1); the e-manual's table of the usual values
    # (34 is 57 142 bps, within the 3 % a UART tolerates of 57 600; 16 is 117 647 for 115 200).
    "dynamixel1": MappingProxyType({1: 1_000_000, 3: 500_000, 4: 400_000, 7: 250_000,
                                    9: 200_000, 16: 115_200, 34: 57_600, 103: 19_200,
                                    207: 9_600}),
    # Feetech SCSCL headers (SCSCL_1M .. SCSCL_38400): the same codes as the STS.
    "feetech-scs": MappingProxyType({0: 1_000_000, 1: 500_000, 2: 250_000, 3: 128_000,
                                     4: 115_200, 5: 76_800, 6: 57_600, 7: 38_400}),
})


def protocol1_bps(code: int) -> int:
    """A Protocol 1.0 (AX, MX) Baud Rate value's rate by the e-manual's formula,
    2 000 000 / (value + 1) bps for any value 0..254 (the MX-106 page, Baud Rate (4)),
    to the nearest bit per second: what a client sets its port to for it (250 on an AX:
    7 968 bps; 254, the slowest, 7 843, the AX-12A's specified minimum)."""
    return round(2_000_000 / (code + 1))


# The MX series' (Protocol 1.0) codes past the formula: the e-manual's MX-28, MX-64 and
# MX-106 pages, Baud Rate (4), "For BPS over 250 values": 250 is 2 250 000, 251 2 500 000,
# 252 3 000 000 bps, each 0.000 % off. The AX pages have no such table: on an AX, 250
# is 2 000 000 / 251, about 7 968 bps.
MX_BAUD_RATES = ((250, 2_250_000), (251, 2_500_000), (252, 3_000_000))


def _f(name, address, size, area, access="RW", default=0, lo=None, hi=None, **kw) -> Field:
    return Field(name, address, size, area, access, default, lo, hi, **kw)


def _indirect(blocks: tuple[tuple[int, int, int], ...], hi: int) -> tuple[Field, ...]:
    """Indirect Address n (2 bytes, pointing at Indirect Data n by default) and Indirect
    Data n (1 byte, read and written at wherever Indirect Address n points)."""
    fields, n = [], 1
    for address_start, data_start, count in blocks:
        for k in range(count):
            fields.append(_f(f"indirect_address_{n}", address_start + 2 * k, 2, RAM,
                             default=data_start + k, lo=64, hi=hi))
            fields.append(_f(f"indirect_data_{n}", data_start + k, 1, RAM))
            n += 1
    return tuple(fields)


# X-series Protocol 2.0 (XL430-W250 e-manual); siblings below differ by a few fields.
_X_BASE_FIELDS = (
    _f("model_number", 0, 2, EEPROM, "R", 1060),
    _f("model_information", 2, 4, EEPROM, "R", 0),
    _f("firmware_version", 6, 1, EEPROM, "R", 48),
    _f("id", 7, 1, EEPROM, default=1, lo=0, hi=252),
    _f("baud_rate", 8, 1, EEPROM, default=1, lo=0, hi=7),
    _f("return_delay_time", 9, 1, EEPROM, default=250, lo=0, hi=254),
    _f("drive_mode", 10, 1, EEPROM, default=0, lo=0, hi=13),
    _f("operating_mode", 11, 1, EEPROM, default=3, lo=0, hi=16),
    # 0..252; 253..255 (the default 255) turns the Secondary ID off, but cannot be written.
    _f("secondary_id", 12, 1, EEPROM, default=255, lo=0, hi=252),
    _f("protocol_type", 13, 1, EEPROM, default=2, lo=1, hi=2),
    _f("homing_offset", 20, 4, EEPROM, default=0, lo=-1_044_479, hi=1_044_479, signed=True),
    _f("moving_threshold", 24, 4, EEPROM, default=10, lo=0, hi=1023),
    _f("temperature_limit", 31, 1, EEPROM, default=72, lo=0, hi=100),
    _f("max_voltage_limit", 32, 2, EEPROM, default=140, lo=60, hi=140),
    _f("min_voltage_limit", 34, 2, EEPROM, default=60, lo=60, hi=140),
    _f("pwm_limit", 36, 2, EEPROM, default=885, lo=0, hi=885),
    _f("velocity_limit", 44, 4, EEPROM, default=265, lo=0, hi=1023),
    _f("max_position_limit", 48, 4, EEPROM, default=4095, lo=0, hi=4095),
    _f("min_position_limit", 52, 4, EEPROM, default=0, lo=0, hi=4095),
    _f("shutdown", 63, 1, EEPROM, default=52, lo=0, hi=255),
    _f("torque_enable", 64, 1, RAM, default=0, lo=0, hi=1),
    _f("led", 65, 1, RAM, default=0, lo=0, hi=1),
    _f("status_return_level", 68, 1, RAM, default=2, lo=0, hi=2),
    _f("registered_instruction", 69, 1, RAM, "R", 0),
    _f("hardware_error_status", 70, 1, RAM, "R", 0),
    _f("velocity_i_gain", 76, 2, RAM, default=1000, lo=0, hi=16383),
    _f("velocity_p_gain", 78, 2, RAM, default=100, lo=0, hi=16383),
    _f("position_d_gain", 80, 2, RAM, default=4000, lo=0, hi=16383),
    _f("position_i_gain", 82, 2, RAM, default=0, lo=0, hi=16383),
    _f("position_p_gain", 84, 2, RAM, default=640, lo=0, hi=16383),
    _f("feedforward_2nd_gain", 88, 2, RAM, default=0, lo=0, hi=16383),
    _f("feedforward_1st_gain", 90, 2, RAM, default=0, lo=0, hi=16383),
    _f("bus_watchdog", 98, 1, RAM, default=0, lo=0, hi=127),
    # Goal ranges depend on other registers (limits, mode); `DynamixelServo` checks them.
    _f("goal_pwm", 100, 2, RAM, signed=True),
    _f("goal_velocity", 104, 4, RAM, signed=True),
    _f("profile_acceleration", 108, 4, RAM, default=0, lo=0, hi=32767),
    _f("profile_velocity", 112, 4, RAM, default=0, lo=0, hi=32767),
    _f("goal_position", 116, 4, RAM, signed=True),
    _f("realtime_tick", 120, 2, RAM, "R"),
    _f("moving", 122, 1, RAM, "R"),
    _f("moving_status", 123, 1, RAM, "R"),
    _f("present_pwm", 124, 2, RAM, "R", signed=True),
    _f("present_load", 126, 2, RAM, "R", signed=True),
    _f("present_velocity", 128, 4, RAM, "R", signed=True),
    _f("present_position", 132, 4, RAM, "R", signed=True),
    _f("velocity_trajectory", 136, 4, RAM, "R", signed=True),
    _f("position_trajectory", 140, 4, RAM, "R", signed=True),
    _f("present_input_voltage", 144, 2, RAM, "R"),
    _f("present_temperature", 146, 1, RAM, "R"),
    # Whether a CONTROL_TABLE_BACKUP (0x20) is stored (firmware v45, XL330 v46, on).
    _f("backup_ready", 147, 1, RAM, "R"),
)
_X430_INDIRECT = _indirect(((168, 224, 28), (578, 634, 28)), hi=661)
# Startup Configuration (60) is in the XL430-W250 e-manual's table (firmware v45 on).
_XL430_TABLE = ControlTable(_X_BASE_FIELDS + _X430_INDIRECT + (
    _f("startup_configuration", 60, 1, EEPROM, default=0, lo=0, hi=3),))

_CURRENT_FIELDS = (
    _f("current_limit", 38, 2, EEPROM, lo=0),
    _f("goal_current", 102, 2, RAM, signed=True),
    _f("present_current", 126, 2, RAM, "R", signed=True),
)


def _x_with_current(current_limit: int, extra: tuple[Field, ...], **changes) -> ControlTable:
    base = ControlTable(_X_BASE_FIELDS).with_changes(drop=("present_load",), **changes)
    current = tuple(
        replace(f, default=current_limit, hi=current_limit) if f.name == "current_limit" else f
        for f in _CURRENT_FIELDS
    )
    return ControlTable(base.fields + current + extra)


_XM430_TABLE = _x_with_current(
    1193,
    extra=_X430_INDIRECT,
    model_number={"default": 1020},
    temperature_limit={"default": 80},
    max_voltage_limit={"default": 160, "lo": 95, "hi": 160},
    min_voltage_limit={"default": 95, "lo": 95, "hi": 160},
    velocity_limit={"default": 200},
    velocity_i_gain={"default": 1920},
    position_d_gain={"default": 0},
    position_p_gain={"default": 800},
)

# The XL330's Indirect Address/Data moved with its firmware. Up to v52: Indirect Address
# 1..20 at 168 point at Indirect Data 1..20 at 208..227 (range 64 ~ 227): the XL330-M288
# e-manual before ROBOTIS' "Update X330 control table of RAM area" (emanual PR #1818, July
# 2025) and ROBOTIS' xl330_m288_fw52.model. After v52: Indirect Data 1 at 224, as on the
# X430s: the e-manual since then and xl330_m288.model (DynamixelSDK's dynamixel_easy_sdk;
# ROBOTIS' dynamixel_hardware_interface takes the _fw52 file for a servo "not using the
# latest firmware"). The newer block's length and range are those the same layout has on
# ROBOTIS' XM335 page (28 entries, 224..251; 64 ~ 251): the XL330's own rows past the
# first few are not in the copies read, so they are an estimate. So is the firmware
# number 53: the current XL330 firmware's number is not in them either, only "after 52".
_XL330_FW52_INDIRECT = _indirect(((168, 208, 20),), hi=227)
_XL330_INDIRECT = _indirect(((168, 224, 28),), hi=251)

_XL330_TABLE = _x_with_current(
    1750,
    extra=(_f("startup_configuration", 60, 1, EEPROM, default=0, lo=0, hi=3),
           _f("pwm_slope", 62, 1, EEPROM, default=140, lo=1, hi=255),
           *_XL330_INDIRECT),
    model_number={"default": 1200},
    firmware_version={"default": 53},
    baud_rate={"hi": 6},
    protocol_type={"lo": 2, "hi": 22},
    temperature_limit={"default": 70},
    max_voltage_limit={"default": 70, "lo": 31, "hi": 70},
    min_voltage_limit={"default": 35, "lo": 31, "hi": 70},
    velocity_limit={"default": 445, "hi": 2047},
    shutdown={"default": 53},
    velocity_i_gain={"default": 1600},
    velocity_p_gain={"default": 180},
    position_d_gain={"default": 0},
    position_p_gain={"default": 400},
)

_XL330_FW52_TABLE = ControlTable(tuple(
    f for f in _XL330_TABLE.fields if not f.name.startswith("indirect_")) + _XL330_FW52_INDIRECT
).with_changes(firmware_version={"default": 52})

# Feetech SMS/STS memory table (STS3215). Position and speed are sign-magnitude
# at bit 15, load at bit 10, the homing offset at bit 11.
_STS_TABLE = ControlTable((
    _f("firmware_major_version", 0, 1, EEPROM, "R", 3),
    _f("firmware_minor_version", 1, 1, EEPROM, "R", 10),
    _f("model_number", 3, 2, EEPROM, "R", 777),
    _f("id", 5, 1, EEPROM, default=1, lo=0, hi=253),
    _f("baud_rate", 6, 1, EEPROM, default=0, lo=0, hi=7),
    _f("return_delay_time", 7, 1, EEPROM, default=0, lo=0, hi=254),
    _f("response_status_level", 8, 1, EEPROM, default=1, lo=0, hi=1),
    _f("min_angle_limit", 9, 2, EEPROM, default=0, lo=0, hi=4095),
    _f("max_angle_limit", 11, 2, EEPROM, default=4095, lo=0, hi=4095),
    _f("max_temperature_limit", 13, 1, EEPROM, default=70, lo=0, hi=100),
    _f("max_voltage_limit", 14, 1, EEPROM, default=80, lo=0, hi=254),
    _f("min_voltage_limit", 15, 1, EEPROM, default=40, lo=0, hi=254),
    _f("max_torque_limit", 16, 2, EEPROM, default=1000, lo=0, hi=1000),
    _f("phase", 18, 1, EEPROM, default=12),
    _f("unloading_condition", 19, 1, EEPROM, default=44),
    _f("led_alarm_condition", 20, 1, EEPROM, default=47),
    _f("p_coefficient", 21, 1, EEPROM, default=32),
    _f("d_coefficient", 22, 1, EEPROM, default=32),
    _f("i_coefficient", 23, 1, EEPROM, default=0),
    _f("minimum_startup_force", 24, 2, EEPROM, default=16),
    _f("cw_dead_zone", 26, 1, EEPROM, default=1),
    _f("ccw_dead_zone", 27, 1, EEPROM, default=1),
    _f("protection_current", 28, 2, EEPROM, default=500),
    _f("angular_resolution", 30, 1, EEPROM, default=1),
    _f("homing_offset", 31, 2, EEPROM, default=0, lo=-2047, hi=2047, sign_bit=11),
    _f("operating_mode", 33, 1, EEPROM, default=0, lo=0, hi=3),
    _f("protective_torque", 34, 1, EEPROM, default=20),
    _f("protection_time", 35, 1, EEPROM, default=200),
    _f("overload_torque", 36, 1, EEPROM, default=80),
    _f("speed_p_coefficient", 37, 1, EEPROM, default=10),
    _f("over_current_protection_time", 38, 1, EEPROM, default=200),
    _f("speed_i_coefficient", 39, 1, EEPROM, default=10),
    # 0/1, or 128: take the present position as the middle, 2048 (see `FeetechServo`).
    _f("torque_enable", 40, 1, RAM, default=0, lo=0, hi=128),
    _f("acceleration", 41, 1, RAM, default=0, lo=0, hi=254),
    _f("goal_position", 42, 2, RAM, sign_bit=15, lo=-30719, hi=30719),
    _f("goal_time", 44, 2, RAM, default=0),
    _f("goal_speed", 46, 2, RAM, default=0, sign_bit=15, lo=-32767, hi=32767),
    _f("torque_limit", 48, 2, RAM, default=1000, lo=0, hi=1000),
    _f("lock", 55, 1, RAM, default=0, lo=0, hi=1),
    _f("present_position", 56, 2, RAM, "R", sign_bit=15),
    _f("present_speed", 58, 2, RAM, "R", sign_bit=15),
    _f("present_load", 60, 2, RAM, "R", sign_bit=10),
    _f("present_voltage", 62, 1, RAM, "R"),
    _f("present_temperature", 63, 1, RAM, "R"),
    _f("async_write_flag", 64, 1, RAM, "R"),
    _f("status", 65, 1, RAM, "R"),
    _f("moving", 66, 1, RAM, "R"),
    _f("present_current", 69, 2, RAM, "R", sign_bit=15),
    # The factory area past 70 (LeRobot's STS_SMS_SERIES table; Feetech's memory table
    # lists it as factory parameters); defaults are estimates.
    _f("moving_velocity_threshold", 80, 1, EEPROM, default=2),
    _f("dts", 81, 1, EEPROM, default=32),
    _f("velocity_unit_factor", 82, 1, EEPROM, default=1),
    _f("hts", 83, 1, EEPROM, default=0),
    _f("maximum_velocity_limit", 84, 1, EEPROM, default=254),
    _f("maximum_acceleration", 85, 1, EEPROM, default=254),
    _f("acceleration_multiplier", 86, 1, EEPROM, default=0),
))

# Dynamixel Protocol 1.0, AX series: the ROBOTIS e-manual's AX-12A control table
# (emanual.robotis.com/docs/en/dxl/ax/ax-12a/, "Control Table"). Positions are 10 bit
# over 300 deg; CW/CCW Angle Limit both 0 is wheel mode. Compliance Margin/Slope stand
# where the MX has its PID gains. EEPROM ends at 23; Lock (47) = 1 locks it until a
# power cycle. There is no Hardware Error Status register: the error bits travel in
# every status packet.
_AX_FIELDS = (
    _f("model_number", 0, 2, EEPROM, "R", 12),
    _f("firmware_version", 2, 1, EEPROM, "R", 24),
    _f("id", 3, 1, EEPROM, default=1, lo=0, hi=253),
    _f("baud_rate", 4, 1, EEPROM, default=1, lo=0, hi=254),
    _f("return_delay_time", 5, 1, EEPROM, default=250, lo=0, hi=254),
    _f("cw_angle_limit", 6, 2, EEPROM, default=0, lo=0, hi=1023),
    _f("ccw_angle_limit", 8, 2, EEPROM, default=1023, lo=0, hi=1023),
    _f("temperature_limit", 11, 1, EEPROM, default=70, lo=0, hi=99),
    _f("min_voltage_limit", 12, 1, EEPROM, default=60, lo=50, hi=250),
    _f("max_voltage_limit", 13, 1, EEPROM, default=140, lo=50, hi=250),
    _f("max_torque", 14, 2, EEPROM, default=1023, lo=0, hi=1023),
    _f("status_return_level", 16, 1, EEPROM, default=2, lo=0, hi=2),
    _f("alarm_led", 17, 1, EEPROM, default=36, lo=0, hi=127),
    _f("alarm_shutdown", 18, 1, EEPROM, default=36, lo=0, hi=127),
    _f("torque_enable", 24, 1, RAM, default=0, lo=0, hi=1),
    _f("led", 25, 1, RAM, default=0, lo=0, hi=1),
    _f("cw_compliance_margin", 26, 1, RAM, default=1, lo=0, hi=255),
    _f("ccw_compliance_margin", 27, 1, RAM, default=1, lo=0, hi=255),
    _f("cw_compliance_slope", 28, 1, RAM, default=32, lo=0, hi=254),
    _f("ccw_compliance_slope", 29, 1, RAM, default=32, lo=0, hi=254),
    _f("goal_position", 30, 2, RAM, lo=0, hi=1023),
    _f("moving_speed", 32, 2, RAM, default=0, lo=0, hi=2047),
    _f("torque_limit", 34, 2, RAM, default=1023, lo=0, hi=1023),
    _f("present_position", 36, 2, RAM, "R"),
    _f("present_speed", 38, 2, RAM, "R"),
    _f("present_load", 40, 2, RAM, "R"),
    _f("present_voltage", 42, 1, RAM, "R"),
    _f("present_temperature", 43, 1, RAM, "R"),
    _f("registered", 44, 1, RAM, "R"),
    _f("moving", 46, 1, RAM, "R"),
    _f("lock", 47, 1, RAM, default=0, lo=0, hi=1),
    _f("punch", 48, 2, RAM, default=32, lo=0, hi=1023),
)
_AX_TABLE = ControlTable(_AX_FIELDS)

# MX series in Protocol 1.0: the e-manual's MX-28 (Protocol 1.0) control table
# (emanual.robotis.com/docs/en/dxl/mx/mx-28/). 12 bit positions over 360 deg; both
# angle limits 4095 is multi-turn; D/I/P gains (26..28) where the AX has compliance;
# Realtime Tick (50: ms, read-only, 0 .. 32 767 and round again; "available from
# Firmware v40", so the firmware here is 40); Goal Acceleration (73). The MX-64 and
# MX-106 add Current (68), Torque Control Mode Enable (70) and Goal Torque (71); the
# MX-106 Drive Mode (10).
_MX_COMPLIANCE = ("cw_compliance_margin", "ccw_compliance_margin", "cw_compliance_slope",
                  "ccw_compliance_slope")
_MX_BASE = (*ControlTable(_AX_FIELDS).with_changes(
    drop=_MX_COMPLIANCE,
    model_number={"default": 29},
    firmware_version={"default": 40},
    baud_rate={"default": 34},
    cw_angle_limit={"hi": 4095},
    ccw_angle_limit={"default": 4095, "hi": 4095},
    temperature_limit={"default": 80},
    min_voltage_limit={"default": 60},
    max_voltage_limit={"default": 160},
    goal_position={"lo": 0, "hi": 4095},
    punch={"default": 0},
).fields,
    _f("multi_turn_offset", 20, 2, EEPROM, default=0, lo=-24576, hi=24576, signed=True),
    _f("resolution_divider", 22, 1, EEPROM, default=1, lo=1, hi=4),
    _f("d_gain", 26, 1, RAM, default=0, lo=0, hi=254),
    _f("i_gain", 27, 1, RAM, default=0, lo=0, hi=254),
    _f("p_gain", 28, 1, RAM, default=32, lo=0, hi=254),
    _f("realtime_tick", 50, 2, RAM, "R"),
    _f("goal_acceleration", 73, 1, RAM, default=0, lo=0, hi=254),
)
_MX28_TABLE = ControlTable(_MX_BASE)
_MX_CURRENT = (
    _f("current", 68, 2, RAM, "R", default=2048),
    _f("torque_control_mode_enable", 70, 1, RAM, default=0, lo=0, hi=1),
    _f("goal_torque", 71, 2, RAM, default=0, lo=0, hi=2047),
)
_MX64_TABLE = ControlTable(_MX_BASE + _MX_CURRENT).with_changes(model_number={"default": 310})
_MX106_TABLE = ControlTable(_MX_BASE + _MX_CURRENT + (
    _f("drive_mode", 10, 1, EEPROM, default=0, lo=0, hi=3),
)).with_changes(model_number={"default": 320})

# Feetech SCS series (SCS0009, SCS15): Feetech's SCSCL memory table (the SCSCL.h
# header of their FTServo library; LeRobot's SCS_SERIES_CONTROL_TABLE, which names the
# FT-SCSCL e-manual). Every word is high byte first (SCS_END = 1), positions 10 bit,
# no sign-magnitude, no Offset or Mode registers: both angle limits 0 is the PWM
# (wheel) mode, Goal Time (44) its duty. Lock is at 48 (55 on the STS).
_SCS_TABLE = ControlTable(tuple(replace(f, big_endian=f.size > 1) for f in (
    _f("firmware_major_version", 0, 1, EEPROM, "R", 1),
    _f("firmware_minor_version", 1, 1, EEPROM, "R", 6),
    _f("model_number", 3, 2, EEPROM, "R", 1284),
    _f("id", 5, 1, EEPROM, default=1, lo=0, hi=253),
    _f("baud_rate", 6, 1, EEPROM, default=0, lo=0, hi=7),
    _f("return_delay_time", 7, 1, EEPROM, default=0, lo=0, hi=254),
    _f("response_status_level", 8, 1, EEPROM, default=1, lo=0, hi=1),
    _f("min_angle_limit", 9, 2, EEPROM, default=0, lo=0, hi=1023),
    _f("max_angle_limit", 11, 2, EEPROM, default=1023, lo=0, hi=1023),
    _f("max_temperature_limit", 13, 1, EEPROM, default=70, lo=0, hi=100),
    _f("max_voltage_limit", 14, 1, EEPROM, default=80, lo=0, hi=254),
    _f("min_voltage_limit", 15, 1, EEPROM, default=40, lo=0, hi=254),
    _f("max_torque_limit", 16, 2, EEPROM, default=1000, lo=0, hi=1000),
    _f("phase", 18, 1, EEPROM, default=0),
    _f("unloading_condition", 19, 1, EEPROM, default=44),
    _f("led_alarm_condition", 20, 1, EEPROM, default=47),
    _f("p_coefficient", 21, 1, EEPROM, default=15),
    _f("d_coefficient", 22, 1, EEPROM, default=0),
    _f("i_coefficient", 23, 1, EEPROM, default=0),
    _f("minimum_startup_force", 24, 2, EEPROM, default=0),
    _f("cw_dead_zone", 26, 1, EEPROM, default=1),
    _f("ccw_dead_zone", 27, 1, EEPROM, default=1),
    _f("protective_torque", 37, 1, EEPROM, default=20),
    _f("protection_time", 38, 1, EEPROM, default=200),
    _f("torque_enable", 40, 1, RAM, default=0, lo=0, hi=1),
    _f("acceleration", 41, 1, RAM, default=0, lo=0, hi=254),
    _f("goal_position", 42, 2, RAM, lo=0, hi=1023),
    _f("goal_time", 44, 2, RAM, default=0, lo=0, hi=2047),
    _f("goal_speed", 46, 2, RAM, default=0, lo=0, hi=32767),
    _f("lock", 48, 1, RAM, default=0, lo=0, hi=1),
    _f("present_position", 56, 2, RAM, "R"),
    _f("present_speed", 58, 2, RAM, "R", sign_bit=15),
    _f("present_load", 60, 2, RAM, "R", sign_bit=10),
    _f("present_voltage", 62, 1, RAM, "R"),
    _f("present_temperature", 63, 1, RAM, "R"),
    _f("async_write_flag", 64, 1, RAM, "R"),
    _f("status", 65, 1, RAM, "R"),
    _f("moving", 66, 1, RAM, "R"),
)))

MODELS: MappingProxyType = MappingProxyType({m.name: m for m in (
    Model("XL430-W250", "dynamixel2", 1060, _XL430_TABLE, no_load_speed_rpm=57.0,
          max_accel_tps2=40_000.0, nominal_voltage_v=11.1,
          operating_modes=frozenset({1, 3, 4, 16}), load_field="present_load",
          stall_current_ma=1300.0),
    Model("XM430-W350", "dynamixel2", 1020, _XM430_TABLE, no_load_speed_rpm=46.0,
          max_accel_tps2=40_000.0, nominal_voltage_v=12.0,
          operating_modes=frozenset({0, 1, 3, 4, 5, 16}), load_field="present_current",
          current_unit_ma=2.69, stall_current_ma=2300.0),
    Model("XL330-M288", "dynamixel2", 1200, _XL330_TABLE, no_load_speed_rpm=103.0,
          max_accel_tps2=60_000.0, nominal_voltage_v=5.0,
          operating_modes=frozenset({0, 1, 3, 4, 5, 16}), load_field="present_current",
          current_unit_ma=1.0, stall_current_ma=1470.0),
    # STS3215 at 7.4 V: 0.222 s/60° ≈ 45 rev/min; stall current is an estimate.
    Model("STS3215", "feetech-sts", 777, _STS_TABLE, no_load_speed_rpm=45.0,
          max_accel_tps2=25_400.0, nominal_voltage_v=7.4,
          operating_modes=frozenset({0, 1, 3}), load_field="present_load",
          current_unit_ma=6.5, stall_current_ma=2700.0),
    # Protocol 1.0, speeds no-load at 12 V from the e-manual pages (AX-12A 59, AX-18A 97,
    # MX-28 55, MX-64 63, MX-106 45 rev/min); accelerations are estimates.
    Model("AX-12A", "dynamixel1", 12, _AX_TABLE, no_load_speed_rpm=59.0,
          max_accel_tps2=8_000.0, nominal_voltage_v=12.0, operating_modes=frozenset(),
          load_field="present_load", stall_current_ma=1500.0, ticks_per_rev=1228.8,
          position_ticks=1024, velocity_unit_rpm=0.111),
    Model("AX-18A", "dynamixel1", 18, _AX_TABLE.with_changes(model_number={"default": 18}),
          no_load_speed_rpm=97.0, max_accel_tps2=12_000.0, nominal_voltage_v=12.0,
          operating_modes=frozenset(), load_field="present_load", stall_current_ma=2200.0,
          ticks_per_rev=1228.8, position_ticks=1024, velocity_unit_rpm=0.111),
    Model("MX-28", "dynamixel1", 29, _MX28_TABLE, no_load_speed_rpm=55.0,
          max_accel_tps2=30_000.0, nominal_voltage_v=12.0, operating_modes=frozenset(),
          load_field="present_load", stall_current_ma=1400.0, bulk_read=True,
          velocity_unit_rpm=0.114, more_baud_rates=MX_BAUD_RATES),
    Model("MX-64", "dynamixel1", 310, _MX64_TABLE, no_load_speed_rpm=63.0,
          max_accel_tps2=30_000.0, nominal_voltage_v=12.0, operating_modes=frozenset(),
          load_field="present_load", stall_current_ma=4100.0, bulk_read=True,
          velocity_unit_rpm=0.114, more_baud_rates=MX_BAUD_RATES),
    Model("MX-106", "dynamixel1", 320, _MX106_TABLE, no_load_speed_rpm=45.0,
          max_accel_tps2=25_000.0, nominal_voltage_v=12.0, operating_modes=frozenset(),
          load_field="present_load", stall_current_ma=5200.0, bulk_read=True,
          velocity_unit_rpm=0.114, more_baud_rates=MX_BAUD_RATES),
    # Feetech SCS: SCS0009 0.1 s/60 deg at 6 V (100 rev/min), 1024 ticks over 300 deg;
    # SCS15 0.16 s/60 deg at 7.4 V (62.5 rev/min), 1024 ticks over 200 deg. The SCS15's
    # model number is not in the sources found (an estimate: read one from a real servo).
    Model("SCS0009", "feetech-scs", 1284, _SCS_TABLE, no_load_speed_rpm=100.0,
          max_accel_tps2=20_000.0, nominal_voltage_v=6.0, operating_modes=frozenset(),
          load_field="present_load", stall_current_ma=800.0, ticks_per_rev=1228.8,
          position_ticks=1024),
    Model("SCS15", "feetech-scs", 1285, _SCS_TABLE.with_changes(model_number={"default": 1285}),
          no_load_speed_rpm=62.5, max_accel_tps2=15_000.0, nominal_voltage_v=7.4,
          operating_modes=frozenset(), load_field="present_load", stall_current_ma=1500.0,
          ticks_per_rev=1843.2, position_ticks=1024),
)})


#: Servos of a model as an older firmware lays them out, by "MODEL@FIRMWARE" (what a
#: simulated bus may be given in place of a model name; a profile names the model only).
FIRMWARE_VARIANTS: MappingProxyType = MappingProxyType({
    "XL330-M288@52": replace(MODELS["XL330-M288"], table=_XL330_FW52_TABLE),
})


def model(name: str, protocol: str | None = None) -> Model:
    """The model called `name` (or a `FIRMWARE_VARIANTS` one); a clear error if unknown or
    on the wrong protocol."""
    found = MODELS.get(name) or FIRMWARE_VARIANTS.get(name)
    if found is None:
        raise ValueError(f"unknown servo model {name!r}; known models: {', '.join(MODELS)}")
    if protocol is not None and found.protocol != protocol:
        raise ValueError(
            f"servo model {name!r} speaks {found.protocol}, not {protocol}; "
            f"use one of: {', '.join(n for n, m in MODELS.items() if m.protocol == protocol)}"
        )
    return found

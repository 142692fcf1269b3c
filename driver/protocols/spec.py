"""The shapes every protocol unit fills in: `Protocol` (what a wire protocol is to the
driver) and `ServoModel` (one row per servo model). Data only, no I/O, no SDK."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from driver.protocols.review import Finding, Review
    from driver.protocols.table import ControlTable


_EMPTY: Mapping = MappingProxyType({})


@dataclass(frozen=True)
class ServoModel:
    """One servo model: what profile validation, the tick math and the bus need of it.

    Figures are from the vendors' e-manuals; speeds are no-load at the rated voltage."""

    name: str
    protocol: str
    model_number: int
    ticks_per_rev: float  # 1228.8 where 1024 ticks span 300 deg (AX, SCS0009)
    min_position_ticks: int
    max_position_ticks: int
    no_load_speed_dps: float
    stall_torque_nm: float
    rated_voltage_v: float
    baudrates: tuple[int, ...]
    # Raw `present_load` value meaning full load (1.0): 0.1 % units on the XL430 and
    # STS3215; Present Current in units of its default Current Limit on the XM430/XL330.
    load_full_scale: int
    # The largest Homing Offset the servo takes, either sign (a profile may expect one).
    max_homing_offset: int = 0
    # Fast Sync Read (instruction 0x8A): X series firmware v45+ and the XL330.
    fast_sync_read: bool = False
    # Where Indirect Data 1 may be, most likely first: each is tried at connect and the one
    # that reads back what the registers hold is used (see the Dynamixel unit).
    indirect_data: tuple[int, ...] = ()
    # Protocol 1.0: the firmware answers BULK_READ (the MX series; the AX does not).
    bulk_read: bool = False


@dataclass(frozen=True)
class Protocol:
    """One wire protocol: its servos, their control table, its bus backend, and what
    bring-up, the tick's wire budget, reboot and the stage need to know of it.

    Every consumer asks this object; nothing else keeps a dict keyed by protocol name."""

    name: str  # as profiles spell it: "dynamixel2"
    label: str  # as people call it: "Dynamixel Protocol 2.0"
    max_id: int  # the highest unicast id; the one above it is broadcast
    table: ControlTable
    # (module, class) of its ServoBus, in the unit's own `bus` module, imported on first use.
    backend: tuple[str, str]
    models: tuple[ServoModel, ...]
    # Framing family: protocols of one family frame PING and READ byte for byte alike, so a
    # servo of one answers the others' (Protocol 1.0's framing, which Feetech copied).
    framing: str
    # Bring-up: rates a scan tries (factory rates first, the slowest last) and the rates
    # servos leave the factory at (id 1).
    scan_bauds: tuple[int, ...]
    factory_bauds: tuple[int, ...]
    # One broadcast PING finds every servo (2.0: a reply slot per id); else ids are swept.
    broadcast_ping: bool
    # REBOOT clears a latched hardware error over the bus; else the power must be cycled.
    reboot: bool
    # Operating Mode register values in words; empty where the angle-limit pair is the mode.
    mode_names: Mapping[int, str]
    # (low, high) position-limit registers, and the registers naming the firmware.
    limit_registers: tuple[str, str]
    firmware_registers: tuple[str, ...]
    # (register, the value at which the servo answers every instruction).
    status_level: tuple[str, int]
    # What configure writes and connect reads, in the order configure writes them.
    settings_registers: tuple[str, ...]
    # SYNC_WRITE of goals: bytes besides the per-servo blocks, and bytes of one goal.
    sync_write_overhead: int
    goal_bytes: int
    # Its servos' own settings judged against the profile (`driver.protocols.review`).
    review: Callable[[Review], list[Finding]]
    # Where `mode_names` is empty, the mode an angle-limit pair means (both 0 is wheel
    # mode), and the one any other pair means.
    limit_modes: Mapping[tuple[int, int], str] = field(default_factory=lambda: _EMPTY)
    limit_mode_default: str = ""
    # A Drive Mode reverse bit (mirrors every angle in the servo).
    drive_reverse: bool = False
    # Present Position = the horn's own reading + sign × Homing Offset (where there is one).
    homing_offset_sign: int = 1
    # At Status Return Level 0 the servo still answers PING (and nothing else), so a bare
    # PING tells that level from a silent servo.
    ping_answers_silent_level: bool = False

    def mode_name(self, mode: int | None, low: int | None, high: int | None) -> str:
        """The servo's mode in words, from its Operating Mode register where it has one, else
        from its angle-limit pair; "" when what is needed was not read."""
        if self.mode_names:
            return "" if mode is None else self.mode_names.get(mode, "unknown")
        if low is None or high is None:
            return ""
        return self.limit_modes.get((low, high), self.limit_mode_default)

    def bus_class(self) -> type:
        """The ServoBus class of this protocol (a `driver.bus.base.ServoBus` in its unit),
        imported now: a missing SDK fails here. Named by module and class, so that driver.bus,
        which the backends build on, reaches them through this registry and imports none."""
        from driver.errors import BusError

        module_name, class_name = self.backend
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise BusError(f"the {self.name} backend needs a package that is not installed "
                           f"({exc}); install spatialkey with its dependencies "
                           "(pip install -e .)") from exc
        return getattr(module, class_name)

    def sync_write_bytes(self, n_servos: int) -> int:
        """Bytes on the wire of one SYNC_WRITE of goals to `n_servos` servos."""
        return self.sync_write_overhead + n_servos * (1 + self.goal_bytes)

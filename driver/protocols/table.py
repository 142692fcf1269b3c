"""`ControlTable`: a servo's register layout as data, and how to encode and decode it.

Each protocol unit (driver.protocols.<unit>.table) holds its table as one of these.
Register names are the snake_case names the simulator and the e-manuals use; nothing
here imports an SDK.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType


@dataclass(frozen=True)
class Register:
    address: int
    size: int
    # Bit holding the sign when the register is signed; its meaning (two's
    # complement or sign-magnitude) is the table's `sign_magnitude`.
    sign_bit: int | None = None


@dataclass(frozen=True)
class FeedbackLayout:
    """Where a feedback read finds each register: byte offsets into its `size`-byte block."""

    offsets: Mapping[str, int]
    size: int


@dataclass(frozen=True)
class ControlTable:
    protocol: str
    registers: Mapping[str, Register]
    # Feetech encodes signed registers as sign-magnitude, ROBOTIS as two's complement.
    sign_magnitude: bool
    # Hardware error bits, LSB first, as the vendor names them.
    fault_bits: Mapping[int, str]
    # The registers one feedback sync read covers: one contiguous block.
    feedback: tuple[str, ...]
    # The register latching hardware errors (cleared only by a reboot).
    hardware_error: str
    # Baud Rate register value → bits per second (the e-manual's and Feetech's tables).
    baud_codes: Mapping[int, int] = field(default_factory=lambda: MappingProxyType({}))
    # Indirect addressing (Dynamixel): the feedback registers, in the order they are mapped
    # to Indirect Data 1, 2, ... (one Indirect Address per byte, the first at
    # `indirect_address`), so one short block holds them all; () where there is none.
    indirect_feedback: tuple[str, ...] = ()
    indirect_address: int | None = None
    # Words high byte first (Feetech SCS); every other table is little-endian.
    big_endian: bool = False

    def __getitem__(self, name: str) -> Register:
        return self.registers[name]

    def feedback_block(self) -> tuple[int, int]:
        """(start address, length) of the smallest block holding every feedback register."""
        return self.block(self.feedback)

    def block(self, names) -> tuple[int, int]:
        """(start address, length) of the smallest block holding the registers `names`."""
        regs = [self.registers[n] for n in names]
        start = min(r.address for r in regs)
        return start, max(r.address + r.size for r in regs) - start

    def direct_layout(self) -> FeedbackLayout:
        """The feedback registers as they lie in `feedback_block`."""
        start, size = self.feedback_block()
        return FeedbackLayout(MappingProxyType(
            {n: self.registers[n].address - start for n in self.feedback}), size)

    def indirect_layout(self) -> FeedbackLayout:
        """The feedback registers as `indirect_feedback` maps them into Indirect Data."""
        offsets, at = {}, 0
        for name in self.indirect_feedback:
            offsets[name] = at
            at += self.registers[name].size
        return FeedbackLayout(MappingProxyType(offsets), at)

    def indirect_sources(self) -> bytes:
        """What to write at `indirect_address`: each mapped byte's address, 2 bytes each."""
        out = bytearray()
        for name in self.indirect_feedback:
            reg = self.registers[name]
            for a in range(reg.address, reg.address + reg.size):
                out += a.to_bytes(2, "little")
        return bytes(out)

    def decode(self, name: str, data: bytes, offset: int = 0) -> int:
        """The value of register `name` from `data` (the table's byte order) at `offset`."""
        reg = self.registers[name]
        raw = int.from_bytes(data[offset:offset + reg.size], "big" if self.big_endian else "little")
        if reg.sign_bit is None or not raw >> reg.sign_bit & 1:
            return raw
        if self.sign_magnitude:
            return -(raw & ~(1 << reg.sign_bit))
        return raw - (1 << (8 * reg.size))

    def unpacker(self, layout: FeedbackLayout, names: Sequence[str]
                 ) -> Callable[[bytes], tuple[int, ...]]:
        """A decoder of registers `names` from one `layout` block: what `decode` gives for
        each, in `names`' order, from one precompiled `struct` unpack (a feedback read
        decodes every servo's block every tick: a fifth of `decode` called per name).
        Two's complement fields unpack signed; sign-magnitude ones are fixed after."""
        by_offset = sorted(((layout.offsets[n], k, self.registers[n])
                            for k, n in enumerate(names)), key=lambda f: f[:2])
        fields = [(offset, reg, k) for offset, k, reg in by_offset]
        codes = {1: "b", 2: "h", 4: "i"}
        if (len(fields) < 2 or len(set(names)) < len(names)
                or any(reg.size not in codes for _, reg, _ in fields)):
            return lambda data: tuple(self.decode(n, data, layout.offsets[n]) for n in names)
        fmt, at = ">" if self.big_endian else "<", 0
        fixes: list[tuple[int, int, int]] = []  # (index, sign bit, size) fixed after unpacking
        for offset, reg, k in fields:
            code = codes[reg.size]
            signed = reg.sign_bit is not None
            if reg.sign_bit is not None and (self.sign_magnitude
                                             or reg.sign_bit != 8 * reg.size - 1):
                fixes.append((k, reg.sign_bit, reg.size))
                signed = False
            fmt += "x" * (offset - at) + (code if signed else code.upper())
            at = offset + reg.size
        unpack = struct.Struct(fmt).unpack_from
        order = [k for _, _, k in fields]  # unpacked (by offset) -> names' order
        positions = [order.index(k) for k in range(len(names))]
        reorder = operator.itemgetter(*positions)
        if not fixes:
            if positions == sorted(positions):  # `names` in layout order: nothing to reorder
                return unpack
            return lambda data: reorder(unpack(data))
        magnitude = self.sign_magnitude

        def unpacked(data: bytes) -> tuple[int, ...]:
            values = list(reorder(unpack(data)))
            for k, bit, size in fixes:
                v = values[k]
                if v >> bit & 1:
                    values[k] = -(v & ~(1 << bit)) if magnitude else v - (1 << (8 * size))
            return tuple(values)

        return unpacked

    def encode(self, name: str, value: int) -> bytes:
        """The bytes of `value` for register `name`, in the table's byte order (explicit, never
        the SDK's module-global one: see feetech.py)."""
        reg = self.registers[name]
        if value < 0:
            if reg.sign_bit is None:
                raise ValueError(f"register {name} is unsigned; got {value}")
            value = (-value | 1 << reg.sign_bit) if self.sign_magnitude else value + (1 << 8 * reg.size)
        return value.to_bytes(reg.size, "big" if self.big_endian else "little")

    def fault_names(self, bits: int) -> tuple[str, ...]:
        return tuple(name for bit, name in self.fault_bits.items() if bits >> bit & 1)


def registers(**regs: tuple[int, ...]) -> Mapping[str, Register]:
    return MappingProxyType({name: Register(*spec) for name, spec in regs.items()})

"""The boards a show exports to: what each holds and drives, and what it refuses.

One row per target: the flash left for the show's data (after the player and the
board's own code), the RAM, the fastest UART rate, the bus UART and the pins the sketch's
board file (`sk_board.h`) names. `refusals` says, before anything is written, why a show
cannot run there.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

from driver.errors import ExportRefused


@dataclass(frozen=True)
class Target:
    name: str
    board: str  # as people call it, and how to build for it
    data_budget_bytes: int  # flash left for the show's data
    ram_bytes: int
    max_baud: int
    max_servos: int
    uart: str  # the bus's HardwareSerial
    uart_pins: str  # its pins, as the board's pinout names them
    bus_setup: str  # C++ run before the bus opens (its pins)
    dir_pin: int
    go_pin: int
    stop_pin: int
    reply_slack_us: int


TARGETS = MappingProxyType({t.name: t for t in (
    # 4 MB flash with the "Huge APP (3MB No OTA/1MB SPIFFS)" partition scheme: 3 MB for the
    # app, of which the player and the ESP32 core take ~0.3 MB.
    Target("esp32", "ESP32 (4 MB flash); Tools > Partition Scheme: Huge APP (3MB No OTA)",
           2_800_000, 320_000, 5_000_000, 32, "Serial2", "RX GPIO16, TX GPIO17",
           "", dir_pin=4, go_pin=32, stop_pin=33, reply_slack_us=3000),
    # Raspberry Pi Pico: 2 MB flash (the core and player ~0.1 MB), UART0 on GP0/GP1.
    Target("rp2040", "Raspberry Pi Pico (RP2040, 2 MB flash), arduino-pico core",
           1_900_000, 264_000, 7_800_000, 32, "Serial1", "TX GP0, RX GP1",
           "Serial1.setTX(0); Serial1.setRX(1)", dir_pin=2, go_pin=14, stop_pin=15,
           reply_slack_us=3000),
    # Arduino Mega 2560: avr-gcc allows one array of at most 32 767 bytes, read from the
    # low 64 KB of flash; its 16 MHz UART makes 1 and 2 Mbps exactly, nothing faster.
    Target("arduino", "Arduino Mega 2560 (AVR, 256 KB flash, 8 KB RAM), Serial1 on pins 18/19",
           32_000, 8_192, 2_000_000, 16, "Serial1", "TX1 pin 18, RX1 pin 19", "", dir_pin=2,
           go_pin=3, stop_pin=4, reply_slack_us=3000),
)})


def get_target(name: str) -> Target:
    try:
        return TARGETS[name]
    except KeyError:
        raise ExportRefused(f"unknown target {name!r}; targets: {', '.join(TARGETS)}") from None


def refusals(target: Target, *, data_bytes: int, n_servos: int, baudrate: int,
             seconds: float) -> list[str]:
    """Why the show cannot run on `target` (empty: it can)."""
    out = []
    if data_bytes > target.data_budget_bytes:
        per_s = data_bytes / max(seconds, 1e-9)
        out.append(f"the show is {data_bytes:,} bytes, more than the {target.data_budget_bytes:,} "
                   f"bytes of flash the {target.name} has for it ({target.board}): at "
                   f"{per_s:,.0f} bytes per second of show it holds "
                   f"{target.data_budget_bytes / per_s / 60:.1f} minutes; shorten the takes, "
                   "lower the rate, or export for a board with more flash")
    if n_servos > target.max_servos:
        out.append(f"{n_servos} servos, more than the {target.max_servos} the player keeps "
                   f"state for on the {target.name}")
    if baudrate > target.max_baud:
        out.append(f"the bus runs at {baudrate:,} bps, faster than the {target.name}'s UART "
                   f"({target.max_baud:,} bps at most); set the servos and the profile to a "
                   "rate it makes")
    return out

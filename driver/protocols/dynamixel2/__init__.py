"""Dynamixel Protocol 2.0 (ROBOTIS X series) through `dynamixel_sdk`: its models, control
table (`table.py`), bus backend (`bus.py`, its SYNC_WRITE packet in `packet.py`), review of
servo settings (`settings.py`) and bring-up facts. Figures are from the ROBOTIS X-series
e-manual pages."""

from __future__ import annotations

from driver.protocols.dynamixel2 import settings
from driver.protocols.dynamixel2.table import DYNAMIXEL_X, OPERATING_MODES
from driver.protocols.spec import Protocol, ServoModel

_BAUDS = (9600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)
_BAUDS_330 = (9600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000)
# Homing Offset: ±1 044 479 ticks (4 bytes).
_OFFSET = 1_044_479

MODELS = (
    # 57 rpm and 1.4 N·m at 11.1 V (the e-manual's rated voltage for this one).
    ServoModel("XL430-W250", "dynamixel2", 1060, 4096, 0, 4095, 342.0, 1.4, 11.1, _BAUDS,
               load_full_scale=1000, max_homing_offset=_OFFSET, fast_sync_read=True,
               indirect_data=(224,)),
    # 46 rpm at 12 V.
    ServoModel("XM430-W350", "dynamixel2", 1020, 4096, 0, 4095, 276.0, 4.1, 12.0, _BAUDS,
               load_full_scale=1193, max_homing_offset=_OFFSET, fast_sync_read=True,
               indirect_data=(224,)),
    # 103 rpm at 5 V. Indirect Data 1 is at 224 after firmware v52 (its e-manual since
    # July 2025, ROBOTIS' xl330_m288.model) and at 208 up to v52, so both are tried.
    ServoModel("XL330-M288", "dynamixel2", 1200, 4096, 0, 4095, 618.0, 0.52, 5.0, _BAUDS_330,
               load_full_scale=1750, max_homing_offset=_OFFSET, fast_sync_read=True,
               indirect_data=(224, 208)),
)

PROTOCOL = Protocol(
    name="dynamixel2",
    label="Dynamixel Protocol 2.0",
    max_id=252,
    table=DYNAMIXEL_X,
    backend=("driver.protocols.dynamixel2.bus", "DynamixelBus"),
    models=MODELS,
    framing="dynamixel2",
    # Factory rate first, then the common fast ones, the slowest (the longest to search) last.
    scan_bauds=(57_600, 1_000_000, 115_200, 2_000_000, 3_000_000, 4_000_000, 9600),
    factory_bauds=(57_600,),
    broadcast_ping=True,
    reboot=True,
    mode_names=OPERATING_MODES,
    limit_registers=("min_position_limit", "max_position_limit"),
    firmware_registers=("firmware_version",),
    status_level=("status_return_level", 2),
    settings_registers=("status_return_level", "operating_mode", "drive_mode", "homing_offset",
                        "max_position_limit", "min_position_limit", "shutdown", "pwm_limit",
                        "bus_watchdog", "profile_velocity", "return_delay_time",
                        "torque_enable"),
    # 14 + N(1 + 4): header 4, id, length 2, instruction, address 2, data length 2, CRC 2.
    sync_write_overhead=14,
    goal_bytes=4,
    review=settings.review,
    drive_reverse=True,
    homing_offset_sign=1,
)

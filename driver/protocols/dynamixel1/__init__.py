"""Dynamixel Protocol 1.0 (AX, and MX in 1.0 mode) through `dynamixel_sdk`'s
``PacketHandler(1.0)``: models, control table (`table.py`), bus backend (`bus.py`), review
of servo settings (`settings.py`) and bring-up facts (the 1.0 e-manual pages)."""

from __future__ import annotations

from types import MappingProxyType

from driver.protocols.dynamixel1 import settings
from driver.protocols.dynamixel1.table import DYNAMIXEL_1
from driver.protocols.spec import Protocol, ServoModel

# 2 000 000 / (Baud Rate + 1), at the e-manual's usual register values.
_BAUDS = (9600, 19_200, 57_600, 115_200, 200_000, 250_000, 400_000, 500_000, 1_000_000)
# The MX series adds Baud Rate 250, 251, 252: 2.25M, 2.5M, 3M (its e-manual pages; not the AX).
_MX_BAUDS = (*_BAUDS, 2_250_000, 2_500_000, 3_000_000)
# 1024 ticks over 300 deg, as a whole turn would count them.
TICKS_300 = 1024 * 360 / 300

# At 12 V: AX-12A 59 rpm 1.5 N·m, AX-18A 97 rpm 1.8 N·m, MX-28 55 rpm 2.5 N·m, MX-64 63 rpm
# 6.0 N·m, MX-106 45 rpm 8.4 N·m. No Homing Offset in 1.0 (the MX's Multi Turn Offset acts
# in multi-turn mode only). Present Load: 1023 is full scale either way.
MODELS = (
    ServoModel("AX-12A", "dynamixel1", 12, TICKS_300, 0, 1023, 354.0, 1.5, 12.0, _BAUDS,
               load_full_scale=1023),
    ServoModel("AX-18A", "dynamixel1", 18, TICKS_300, 0, 1023, 582.0, 1.8, 12.0, _BAUDS,
               load_full_scale=1023),
    ServoModel("MX-28", "dynamixel1", 29, 4096, 0, 4095, 330.0, 2.5, 12.0, _MX_BAUDS,
               load_full_scale=1023, bulk_read=True),
    ServoModel("MX-64", "dynamixel1", 310, 4096, 0, 4095, 378.0, 6.0, 12.0, _MX_BAUDS,
               load_full_scale=1023, bulk_read=True),
    ServoModel("MX-106", "dynamixel1", 320, 4096, 0, 4095, 270.0, 8.4, 12.0, _MX_BAUDS,
               load_full_scale=1023, bulk_read=True),
)

PROTOCOL = Protocol(
    name="dynamixel1",
    label="Dynamixel Protocol 1.0",
    max_id=253,
    table=DYNAMIXEL_1,
    backend=("driver.protocols.dynamixel1.bus", "Dynamixel1Bus"),
    models=MODELS,
    framing="protocol1",
    # The usual Baud Rate values and the MX's 3M, 2.5M and 2.25M; dynamixel_sdk drives 1M,
    # 57600, 115200, 3M, 2.5M, 500k, 19200 and 9600 of them (not 2.25M, 400k, 250k, 200k).
    scan_bauds=(1_000_000, 57_600, 115_200, 3_000_000, 2_500_000, 2_250_000, 500_000,
                400_000, 250_000, 200_000, 19_200, 9600),
    factory_bauds=(1_000_000, 57_600),  # the AX at 1 Mbps, the MX at 57 600
    # Every 1.0 servo answers a broadcast PING at once, with no per-id slot: they collide.
    broadcast_ping=False,
    reboot=False,  # a latched error clears only when the power is cycled
    mode_names=MappingProxyType({}),  # the CW/CCW Angle Limit pair is the mode
    limit_registers=("cw_angle_limit", "ccw_angle_limit"),
    firmware_registers=("firmware_version",),
    status_level=("status_return_level", 2),
    # The mode is the angle-limit pair, so the limits come right after the level.
    settings_registers=("status_return_level", "ccw_angle_limit", "cw_angle_limit",
                        "alarm_shutdown", "max_torque", "torque_limit", "moving_speed",
                        "return_delay_time", "torque_enable"),
    sync_write_overhead=8,
    goal_bytes=2,
    review=settings.review,
    limit_modes=MappingProxyType({(0, 0): "wheel", (4095, 4095): "multi-turn"}),
    limit_mode_default="joint",
    ping_answers_silent_level=True,
)

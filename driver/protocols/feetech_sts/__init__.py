"""Feetech STS/SMS (serial bus servos with a Protocol 1.0-like framing) through
`scservo_sdk`: models, control table (`table.py`), bus backend (`bus.py`), review of servo
settings (`settings.py`) and bring-up facts (the Feetech STS3215 datasheet and memory
table)."""

from __future__ import annotations

from driver.protocols.feetech_sts import settings
from driver.protocols.feetech_sts.table import FEETECH_STS, OPERATING_MODES
from driver.protocols.spec import Protocol, ServoModel

BAUDS = (38_400, 57_600, 76_800, 115_200, 128_000, 250_000, 500_000, 1_000_000)

MODELS = (
    # 0.222 s / 60 deg at 7.4 V; Homing Offset ±2047 (sign at bit 11).
    ServoModel("STS3215", "feetech-sts", 777, 4096, 0, 4095, 270.0, 1.9, 7.4, BAUDS,
               load_full_scale=1000, max_homing_offset=2047),
)

PROTOCOL = Protocol(
    name="feetech-sts",
    label="Feetech STS",
    max_id=253,
    table=FEETECH_STS,
    backend=("driver.protocols.feetech_sts.bus", "FeetechBus"),
    models=MODELS,
    framing="protocol1",
    scan_bauds=(1_000_000, 500_000, 250_000, 128_000, 115_200, 76_800, 57_600, 38_400),
    factory_bauds=(1_000_000,),
    broadcast_ping=False,  # a Feetech servo does not answer a broadcast PING
    reboot=False,  # RESET would wipe the calibration
    mode_names=OPERATING_MODES,
    limit_registers=("min_angle_limit", "max_angle_limit"),
    firmware_registers=("firmware_major_version", "firmware_minor_version"),
    status_level=("response_status_level", 1),
    settings_registers=("response_status_level", "operating_mode", "homing_offset",
                        "max_angle_limit", "min_angle_limit", "max_torque_limit",
                        "torque_limit", "unloading_condition", "goal_speed",
                        "return_delay_time", "torque_enable", "lock"),
    # 8 + N(1 + 2): header 2, id, length, instruction, address, data length, checksum.
    sync_write_overhead=8,
    goal_bytes=2,
    review=settings.review,
    homing_offset_sign=-1,
)

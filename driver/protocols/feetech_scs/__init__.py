"""Feetech SCS (SCS0009, SCS15; big-endian words) through `scservo_sdk`: models, control
table (`table.py`), bus backend (`bus.py`), review of servo settings (`settings.py`) and
bring-up facts (Feetech's SCSCL headers and datasheets)."""

from __future__ import annotations

from types import MappingProxyType

from driver.protocols.dynamixel1 import TICKS_300
from driver.protocols.feetech_scs import settings
from driver.protocols.feetech_scs.table import FEETECH_SCS
from driver.protocols.feetech_sts import BAUDS
from driver.protocols.spec import Protocol, ServoModel

# SCS0009 0.1 s/60 deg, 2.3 kg·cm at 6 V, 300 deg; SCS15 0.16 s/60 deg, 15 kg·cm at 7.4 V,
# 1024 ticks over 200 deg. The SCS15's model number is an estimate (not in the sources found).
MODELS = (
    ServoModel("SCS0009", "feetech-scs", 1284, TICKS_300, 0, 1023, 600.0, 0.23, 6.0, BAUDS,
               load_full_scale=1000),
    ServoModel("SCS15", "feetech-scs", 1285, 1024 * 360 / 200, 0, 1023, 375.0, 1.5, 7.4, BAUDS,
               load_full_scale=1000),
)

PROTOCOL = Protocol(
    name="feetech-scs",
    label="Feetech SCS",
    max_id=253,
    table=FEETECH_SCS,
    backend=("driver.protocols.feetech_scs.bus", "FeetechScsBus"),
    models=MODELS,
    framing="protocol1",
    scan_bauds=(1_000_000, 500_000, 250_000, 128_000, 115_200, 76_800, 57_600, 38_400),
    factory_bauds=(1_000_000,),
    broadcast_ping=False,
    reboot=False,
    mode_names=MappingProxyType({}),  # the Min/Max Angle Limit pair is the mode
    limit_registers=("min_angle_limit", "max_angle_limit"),
    firmware_registers=("firmware_major_version", "firmware_minor_version"),
    status_level=("response_status_level", 1),
    settings_registers=("response_status_level", "max_angle_limit", "min_angle_limit",
                        "max_torque_limit", "unloading_condition", "goal_speed",
                        "return_delay_time", "torque_enable", "lock"),
    sync_write_overhead=8,
    goal_bytes=2,
    review=settings.review,
    limit_modes=MappingProxyType({(0, 0): "PWM"}),
    limit_mode_default="position",
)

"""The Feetech SCS control table (Feetech's SCSCL memory table).
"""

from __future__ import annotations

from driver.protocols.feetech_sts.table import FEETECH_STS
from driver.protocols.table import ControlTable, registers

FEETECH_SCS = ControlTable(
    protocol="feetech-scs",
    # Feetech's SCSCL memory table (SCS0009, SCS15): the STS's up to 46, but every word
    # high byte first, 10 bit positions, no Offset, Mode or Torque Limit, Lock at 48.
    registers=registers(
        firmware_major_version=(0, 1),
        firmware_minor_version=(1, 1),
        model_number=(3, 2),
        id=(5, 1),  # EEPROM, written only while Lock is 0, as on the STS
        baud_rate=(6, 1),
        return_delay_time=(7, 1),
        response_status_level=(8, 1),
        min_angle_limit=(9, 2),  # both 0: PWM (wheel) mode
        max_angle_limit=(11, 2),
        max_torque_limit=(16, 2),
        unloading_condition=(19, 1),
        torque_enable=(40, 1),
        goal_position=(42, 2),
        goal_time=(44, 2),  # PWM mode: the duty
        goal_speed=(46, 2),
        lock=(48, 1),
        present_position=(56, 2),
        present_speed=(58, 2, 15),
        present_load=(60, 2, 10),
        present_voltage=(62, 1),
        present_temperature=(63, 1),
        status=(65, 1),
    ),
    sign_magnitude=True,
    # The STS's error bits, feedback block (40..65: 26 bytes) and, in Feetech's SCSCL
    # headers (SCSCL_1M .. SCSCL_38400), its baud codes.
    fault_bits=FEETECH_STS.fault_bits,
    feedback=FEETECH_STS.feedback,
    hardware_error=FEETECH_STS.hardware_error,
    big_endian=True,
    baud_codes=FEETECH_STS.baud_codes,
)

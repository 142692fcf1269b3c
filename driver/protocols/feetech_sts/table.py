"""The Feetech STS/SMS control table (the STS3215 memory table).
"""

from __future__ import annotations

from types import MappingProxyType

from driver.protocols.table import ControlTable, registers

FEETECH_STS = ControlTable(
    protocol="feetech-sts",
    registers=registers(
        firmware_major_version=(0, 1),
        firmware_minor_version=(1, 1),
        model_number=(3, 2),
        id=(5, 1),  # EEPROM, as are the registers up to Lock
        baud_rate=(6, 1),
        return_delay_time=(7, 1),  # EEPROM: written only while Lock is 0
        response_status_level=(8, 1),  # EEPROM, unlike Dynamixel's Status Return Level
        min_angle_limit=(9, 2),  # both 0: multi-turn position
        max_angle_limit=(11, 2),
        max_torque_limit=(16, 2),  # "Max Torque"; loaded into Torque Limit at power-on
        unloading_condition=(19, 1),  # which Status bits cut torque (as Dynamixel's Shutdown)
        homing_offset=(31, 2, 11),  # sign-magnitude at bit 11
        operating_mode=(33, 1),  # 0 position, 1 wheel (speed), 2 PWM, 3 step
        torque_enable=(40, 1),  # never 128: that recalibrates the servo's centre
        acceleration=(41, 1),
        goal_position=(42, 2, 15),
        goal_speed=(46, 2, 15),  # ticks/s; in position mode, 0 is full speed
        torque_limit=(48, 2),
        lock=(55, 1),
        present_position=(56, 2, 15),
        present_speed=(58, 2, 15),
        present_load=(60, 2, 10),
        present_voltage=(62, 1),
        present_temperature=(63, 1),
        status=(65, 1),  # hardware error bits, as in every status packet's error byte
    ),
    sign_magnitude=True,
    fault_bits=MappingProxyType({
        0: "input_voltage", 1: "angle_sensor", 2: "overheating", 3: "overcurrent", 5: "overload",
    }),
    # 40..65: 26 bytes, torque and hardware error status included (no indirect
    # addressing on the STS; without torque it would be 56..65, 10 bytes).
    feedback=("torque_enable", "present_position", "present_load", "present_temperature",
              "status"),
    hardware_error="status",
    # Feetech's SMS_STS_1M .. SMS_STS_38400 (not the 57 600 / 38 400 of older SCS tables).
    baud_codes=MappingProxyType({0: 1_000_000, 1: 500_000, 2: 250_000, 3: 128_000, 4: 115_200,
                                 5: 76_800, 6: 57_600, 7: 38_400}),
)

#: Operating Mode (33) values in words.
OPERATING_MODES = MappingProxyType({0: "position mode", 1: "wheel mode",
                                    2: "open-loop PWM mode", 3: "step mode"})

"""The ROBOTIS X-series control table (Protocol 2.0), from the e-manual pages of the
XL430-W250, XM430-W350 and XL330-M288.
"""

from __future__ import annotations

from types import MappingProxyType

from driver.protocols.table import ControlTable, registers

DYNAMIXEL_X = ControlTable(
    protocol="dynamixel2",
    registers=registers(
        model_number=(0, 2),
        firmware_version=(6, 1),
        id=(7, 1),  # EEPROM, as are the next four
        baud_rate=(8, 1),
        return_delay_time=(9, 1),  # EEPROM: writable only with torque off
        drive_mode=(10, 1),  # bit 0: reverse; bit 2: time-based profile
        operating_mode=(11, 1),
        homing_offset=(20, 4, 31),
        pwm_limit=(36, 2),
        max_position_limit=(48, 4),
        min_position_limit=(52, 4),
        shutdown=(63, 1),  # which hardware errors cut torque (Hardware Error Status bits)
        torque_enable=(64, 1),
        status_return_level=(68, 1),  # RAM: 2 at power-on
        hardware_error_status=(70, 1),
        bus_watchdog=(98, 1),
        profile_acceleration=(108, 4),
        profile_velocity=(112, 4),
        goal_position=(116, 4, 31),
        # Present Load on the XL430, Present Current on the XM430/XL330: same slot.
        present_load=(126, 2, 15),
        present_velocity=(128, 4, 31),
        present_position=(132, 4, 31),
        present_input_voltage=(144, 2),
        present_temperature=(146, 1),
    ),
    sign_magnitude=False,
    fault_bits=MappingProxyType({
        0: "input_voltage", 2: "overheating", 3: "motor_encoder",
        4: "electrical_shock", 5: "overload",
    }),
    # Torque Enable (64) and Hardware Error Status (70) are far from the present
    # values (126..146): read directly, one block is 83 bytes a servo. Mapped by
    # Indirect Address (RAM, so it is set at every connect and after a reboot) they
    # are 9 bytes; the direct block is only the fallback for a servo that will not
    # take the mapping.
    feedback=("torque_enable", "hardware_error_status", "present_load", "present_position",
              "present_temperature"),
    hardware_error="hardware_error_status",
    baud_codes=MappingProxyType({0: 9600, 1: 57_600, 2: 115_200, 3: 1_000_000, 4: 2_000_000,
                                 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}),
    indirect_feedback=("torque_enable", "hardware_error_status", "present_load",
                       "present_position", "present_temperature"),
    indirect_address=168,  # Indirect Address 1, on every X-series model
)

#: Operating Mode (11) values in words.
OPERATING_MODES = MappingProxyType({0: "current control", 1: "velocity control",
                                    3: "position control", 4: "extended position control",
                                    5: "current-based position control", 16: "PWM control"})

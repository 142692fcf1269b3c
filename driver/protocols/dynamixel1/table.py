"""The Protocol 1.0 control table of the AX and MX series (the e-manual pages).
"""

from __future__ import annotations

from types import MappingProxyType

from driver.protocols.table import ControlTable, registers

# Protocol 1.0 has no Hardware Error Status register: the latched bits are in every
# status packet's error byte. The backend reads them from there under this name.
STATUS_ERROR_BYTE = "status_error_byte"

DYNAMIXEL_1 = ControlTable(
    protocol="dynamixel1",
    # The e-manual's AX-12A and MX-28 (Protocol 1.0) control tables: the same addresses
    # for everything below (the MX adds gains and offsets the driver does not touch).
    registers=registers(
        model_number=(0, 2),
        firmware_version=(2, 1),
        id=(3, 1),  # EEPROM, as is everything up to Alarm Shutdown (18)
        baud_rate=(4, 1),
        return_delay_time=(5, 1),
        cw_angle_limit=(6, 2),  # CW and CCW both 0: wheel mode; both 4095 (MX): multi-turn
        ccw_angle_limit=(8, 2),
        max_torque=(14, 2),  # EEPROM; loaded into Torque Limit at power-on
        status_return_level=(16, 1),  # EEPROM on these, unlike the X series
        alarm_shutdown=(18, 1),  # which error bits cut torque (as the X's Shutdown)
        torque_enable=(24, 1),
        goal_position=(30, 2),
        moving_speed=(32, 2),  # joint mode: 0 is full speed; else a cap
        torque_limit=(34, 2),
        present_position=(36, 2),
        present_speed=(38, 2, 10),
        present_load=(40, 2, 10),  # 0..1023 CCW, 1024 + 0..1023 CW: sign-magnitude at bit 10
        present_voltage=(42, 1),
        present_temperature=(43, 1),
        lock=(47, 1),  # 1 locks the EEPROM until a power cycle: never written here
    ),
    sign_magnitude=True,
    fault_bits=MappingProxyType({0: "input_voltage", 2: "overheating", 5: "overload"}),
    # 24..43: 20 bytes, Torque Enable included (no indirect addressing in 1.0).
    feedback=("torque_enable", "present_position", "present_load", "present_temperature"),
    hardware_error=STATUS_ERROR_BYTE,
    # bps = 2 000 000 / (value + 1): the e-manual's table of the usual values (34 is
    # 57 142 bps, 16 is 117 647: within a UART's 3 % of 57 600 and 115 200); 250..252 are
    # the MX's alone (its pages' "For BPS over 250 values"; on an AX 250 is ~7 968 bps), so
    # setup checks a rate against the model's own (its ServoModel.baudrates) before it writes a code.
    baud_codes=MappingProxyType({1: 1_000_000, 3: 500_000, 4: 400_000, 7: 250_000,
                                 9: 200_000, 16: 115_200, 34: 57_600, 103: 19_200,
                                 207: 9_600, 250: 2_250_000, 251: 2_500_000, 252: 3_000_000}),
)

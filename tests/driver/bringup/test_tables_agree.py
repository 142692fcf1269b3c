"""driver.protocols' tables (what the driver sends) and sim.tables (what the simulator serves) hold
the same registers twice; every register the driver names must sit at the simulator's
address and size, and the baud codes bring-up writes must mean the same rates."""

from __future__ import annotations

import pytest

from driver.protocols import MODELS, PROTOCOLS
from driver.protocols.feetech_scs.table import FEETECH_SCS
from driver.protocols.feetech_sts.table import FEETECH_STS
from sim import tables as sim


@pytest.mark.parametrize("name", sorted(MODELS))
def test_every_driver_register_is_where_the_simulator_has_it(name):
    table = PROTOCOLS[MODELS[name].protocol].table
    served = sim.MODELS[name].table
    for reg_name, reg in table.registers.items():
        if reg_name == "present_load" and reg_name not in served.by_name:
            reg_name = "present_current"  # the same slot on current-sensing models
        field = served.by_name[reg_name]
        assert (reg.address, reg.size) == (field.address, field.size), reg_name


@pytest.mark.parametrize("table", [p.table for p in PROTOCOLS.values()],
                         ids=lambda t: t.protocol)
def test_baud_codes_are_the_simulators(table):
    # The driver's table is the protocol's; the simulator's codes are per model (the MX's
    # 250..252, which an AX does not have): the table holds every model's.
    served = {code: bps for m in sim.MODELS.values() if m.protocol == table.protocol
              for code, bps in m.baud_rates.items()}
    assert dict(table.baud_codes) == served


def test_feetech_homing_offset_is_sign_magnitude_at_bit_11():
    assert FEETECH_STS.decode("homing_offset", (0x800 | 678).to_bytes(2, "little")) == -678
    assert FEETECH_STS.encode("homing_offset", -678) == (0x800 | 678).to_bytes(2, "little")


@pytest.mark.parametrize("table", [p.table for p in PROTOCOLS.values()],
                         ids=lambda t: t.protocol)
def test_bringup_finds_id_and_baud_rate_in_every_table(table):
    # setup writes these two, scan reads them: every protocol has them.
    assert {"id", "baud_rate", "model_number"} <= set(table.registers)


def test_the_scs_packs_its_model_number_high_byte_first():
    # SCS0009's model number 1284 = 0x0504, as its memory table holds it at 3..4.
    assert FEETECH_SCS.decode("model_number", bytes([0x05, 0x04])) == 1284

"""The simulator's protocol registry: one unit per protocol (codec + servo firmware), the one
place a protocol name leads to code; the server and the servo factory go through it."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import sim
from sim import tables
from sim.protocols import PROTOCOLS, make_servo
from sim.server import BusServer
from sim.servo import Servo

SIM = Path(sim.__file__).parent
UNITS = sorted(p.stem for p in (SIM / "protocols").glob("*.py") if p.stem != "__init__")


def test_every_unit_is_registered_under_the_name_its_models_use():
    registered = {importlib.import_module(f"sim.protocols.{u}").PROTOCOL.name for u in UNITS}
    assert registered == set(PROTOCOLS)
    assert {m.protocol for m in tables.MODELS.values()} == set(PROTOCOLS)
    assert set(tables.BAUD_RATES) == set(PROTOCOLS)
    assert all(unit.name == name for name, unit in PROTOCOLS.items())
    assert sim.PROTOCOLS is PROTOCOLS


@pytest.mark.parametrize("name", sorted(tables.MODELS))
def test_a_servo_runs_its_protocols_firmware(name):
    model = tables.MODELS[name]
    servo = make_servo(model, 3)
    assert type(servo) is PROTOCOLS[model.protocol].servo
    assert issubclass(type(servo), Servo) and type(servo) is not Servo
    assert servo.servo_id == 3


@pytest.mark.parametrize("protocol", list(PROTOCOLS))
def test_the_bus_server_speaks_the_registered_codec(protocol):
    unit = PROTOCOLS[protocol]
    name = next(n for n, m in tables.MODELS.items() if m.protocol == protocol)
    server = BusServer(protocol, {1: name}, 1_000_000, clock=lambda: 0.0)
    assert type(server.codec) is unit.codec
    assert type(server.servo(1)) is unit.servo


def _protocol_names_in(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    return [n.value for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value in PROTOCOLS]


def test_no_module_but_a_protocols_own_unit_names_it():
    """A protocol's name leads to code only through the registry: outside its unit (and the
    model data in `sim.tables`) no module of `sim` spells it, so none keeps a dict keyed by
    it (the server's codecs and the servo factory's classes once were two)."""
    found = {}
    for path in sorted(SIM.rglob("*.py")):
        if path == SIM / "tables.py":
            continue
        names = _protocol_names_in(path)
        if path.parent.name == "protocols" and path.stem != "__init__":
            own = importlib.import_module(f"sim.protocols.{path.stem}").PROTOCOL.name
            names = [n for n in names if n != own]
        if names:
            found[str(path.relative_to(SIM))] = names
    assert found == {}

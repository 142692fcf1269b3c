"""Fixtures for the bus tests: real SDKs against `sim.SimulatedBus` through its pty."""

from __future__ import annotations

import pytest

from driver.bus import ServoBus
from driver.profile import BusSpec, ServoSpec


@pytest.fixture(autouse=True)
def no_leaked_buses():
    """python-can's check: every test closes the buses it connects."""
    yield
    leaked = list(ServoBus.open_buses)
    for bus in leaked:
        bus.close()
    assert not leaked, f"test left buses open: {leaked}"


def bus_spec(protocol: str, port: str, name: str = "body", baudrate: int = 1_000_000) -> BusSpec:
    return BusSpec(name, protocol, port, baudrate, feedback_every=1)


def servo_specs(models: dict[int, str], bus: str = "body", min_deg: float = -90.0,
                max_deg: float = 90.0, zero: int = 2048) -> list[ServoSpec]:
    return [ServoSpec(f"{bus}_{i}", bus, i, model, zero, 1, min_deg, max_deg, 300.0)
            for i, model in models.items()]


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


def start_all(sims) -> None:
    """Start the simulators of `sims` (their values) at once, each its own process, rather
    than one after another. Stops them all if one fails."""
    from concurrent.futures import ThreadPoolExecutor

    sims = list(sims)
    try:
        with ThreadPoolExecutor(len(sims)) as pool:
            list(pool.map(lambda sim: sim.start(), sims))
    except BaseException:
        for sim in sims:
            sim.stop()
        raise


def fresh(sims) -> None:
    """Each simulator of `sims` (their values) `reset` to fresh servos on its process; one
    whose port a test made vanish is started again (a new port: read `port` afresh)."""
    for sim in sims:
        try:
            sim.reset()
        except ValueError as exc:
            if "port is gone" not in str(exc):
                raise
            sim.stop()
            sim.start()

"""Checks for every suite (python-can style), the hypothesis profile CI runs with, and the
markers by place (`pytest_collection_modifyitems`). A test that leaves a `sim.SimulatedBus`
running fails, and the bus is stopped so the leak does not spread to later tests. A
leaked bus is a leaked process and pty; on a shared 2-core machine it also steals CPU."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from driver.cli import BLAS_THREADS

# As every spatialkey command runs (`driver.cli.BLAS_THREADS`): numpy's BLAS on one thread,
# here and in whatever the tests start, before anything here imports numpy.
for _name, _value in BLAS_THREADS.items():
    os.environ.setdefault(_name, _value)

# CI judges one submission once: property tests there explore the same examples on every
# run (derandomized), so a landing is decided by the code, not by the draw. On a developer's
# machine they keep drawing new examples, which is where new failures are found.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


TESTS = Path(__file__).resolve().parent
E2E = TESTS / "e2e"
#: The files that take longest (about 15 s and more each, summed over their tests, mostly
#: waiting on children and wires; ranked from `make test --durations=0` at load 8),
#: longest first. They are collected first, so that xdist's ``--dist loadscope
#: --no-loadscope-reorder`` (the Makefile's), which then hands out files in collection
#: order, starts them early: a long file handed out last runs alone at the end while the
#: other workers idle.
LONG_FIRST = (
    "e2e/test_stops.py", "e2e/test_every_protocol.py", "e2e/test_stage.py",
    "e2e/test_priority.py", "e2e/test_endings.py", "e2e/test_stage_session.py",
    "spatialkey/test_jit.py", "driver/stage/test_stay_up.py", "e2e/test_port_lock.py",
    "e2e/test_bringup_protocols.py", "e2e/test_safety.py", "driver/test_startup_bench.py",
    "e2e/test_show.py", "e2e/test_running_faults.py", "driver/bus/test_contract.py",
    "driver/test_bench_hosts.py", "e2e/test_show_hosts.py", "e2e/test_bringup.py",
    "e2e/test_demo.py", "test_readme_commands.py", "e2e/test_export_player.py",
)


def _long_rank(item) -> int:
    try:
        return LONG_FIRST.index(Path(item.path).relative_to(TESTS).as_posix())
    except ValueError:
        return len(LONG_FIRST)


def pytest_collection_modifyitems(items):
    """The long files first (`LONG_FIRST`; the rest keep their order), and marks by place
    and need, so `make test-fast` can leave them out: every test in tests/e2e is ``e2e``;
    every test that opens a browser (the ``chromium`` fixture) is ``browser``. ``slow`` is
    set on the tests themselves."""
    items.sort(key=_long_rank)  # stable
    for item in items:
        if E2E in Path(item.path).parents:
            item.add_marker(pytest.mark.e2e)
        if "chromium" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.browser)


def _running() -> list:
    from sim import running_buses  # lazy: suites that never start a bus never import sim

    return running_buses()


@pytest.fixture(autouse=True)
def no_leaked_simulated_bus():
    before = set(map(id, _running()))
    yield
    leaked = [bus for bus in _running() if id(bus) not in before]
    for bus in leaked:
        bus.stop()
    if leaked:
        pytest.fail(f"test left simulated bus(es) running: {leaked}; use `with SimulatedBus(...)`"
                    " or call stop()")


@pytest.fixture(scope="session", autouse=True)
def no_simulated_bus_at_the_end():
    yield
    leaked = _running()
    for bus in leaked:
        bus.stop()
    assert not leaked, f"simulated bus(es) still running at the end of the session: {leaked}"

"""tests/conftest.py fails a test that leaves a simulated bus running, in any suite."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent.parent

LEAKY = '''
from sim import SimulatedBus, running_buses

def test_leaks():
    SimulatedBus("dynamixel2", {1: "XL430-W250"}).start()

def test_after_the_leak_no_bus_is_left():
    assert running_buses() == []

def test_clean():
    with SimulatedBus("dynamixel2", {1: "XL430-W250"}):
        pass
'''


def test_a_leaked_bus_fails_its_test_and_is_stopped(tmp_path):
    suite = tmp_path / "suite"
    suite.mkdir()
    shutil.copy(TESTS / "conftest.py", suite / "conftest.py")
    (suite / "test_leaky.py").write_text(LEAKY)
    # The suite's conftest is all it runs with: no installed plugin (xdist, anyio,
    # playwright, timeout) to load, which is most of a pytest's start.
    env = dict(os.environ, PYTEST_DISABLE_PLUGIN_AUTOLOAD="1",
               PYTHONPATH=os.pathsep.join([str(TESTS.parent), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "--rootdir", str(suite), str(suite)], capture_output=True, text=True,
                          env=env, timeout=120)
    out = done.stdout
    assert done.returncode == 1, out
    assert "ERROR at teardown of test_leaks" in out, out
    assert "test left simulated bus(es) running" in out, out
    assert "3 passed, 1 error" in out, out

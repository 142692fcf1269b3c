"""What each test costs, for finding the slow ones: an opt-in pytest plugin.

    python -m pytest -p tests.cost --cost-report cost.tsv tests/e2e

appends one line per test to the report (tab-separated, with a header when the file is
new): its node id, the worker (pytest-xdist's, or ``-``), its wall time, the processes
it started (`subprocess.Popen`), how many of them were Python interpreters, and the CPU
seconds of its waited-for children and of the test's own process. With workers, each
appends its own lines to the one file. Sort it by a column to see where the time goes:
the wall time a test waits, the CPU it takes (what two workers share), the interpreters
it starts (each pays its imports).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest

COLUMNS = ("test", "worker", "wall_s", "processes", "interpreters", "children_cpu_s",
           "own_cpu_s")

_started = {"processes": 0, "interpreters": 0}
_popen_init = subprocess.Popen.__init__


def _counting_init(self, args, *rest, **kwargs):
    _started["processes"] += 1
    program = args[0] if isinstance(args, (list, tuple)) and args else args
    if str(program) == sys.executable or "python" in Path(str(program)).name:
        _started["interpreters"] += 1
    _popen_init(self, args, *rest, **kwargs)


def _cpu_s(who: int) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def pytest_addoption(parser):
    parser.addoption("--cost-report", metavar="PATH",
                     help="append each test's wall time, processes and CPU to PATH (tsv)")


def pytest_configure(config):
    path = config.getoption("--cost-report")
    if path:
        config.pluginmanager.register(_Report(Path(path)), "cost-report")


class _Report:
    def __init__(self, path: Path):
        subprocess.Popen.__init__ = _counting_init
        self._worker = os.environ.get("PYTEST_XDIST_WORKER", "-")
        new = not path.exists()
        self._out = path.open("a", buffering=1)
        if new and self._worker == "-":  # (xdist's controller starts before its workers)
            self._out.write("\t".join(COLUMNS) + "\n")

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(self, item, nextitem):
        before = dict(_started)
        children, own = _cpu_s(resource.RUSAGE_CHILDREN), _cpu_s(resource.RUSAGE_SELF)
        start = time.perf_counter()
        yield
        wall = time.perf_counter() - start
        row = (item.nodeid, self._worker, f"{wall:.3f}",
               _started["processes"] - before["processes"],
               _started["interpreters"] - before["interpreters"],
               f"{_cpu_s(resource.RUSAGE_CHILDREN) - children:.3f}",
               f"{_cpu_s(resource.RUSAGE_SELF) - own:.3f}")
        self._out.write("\t".join(map(str, row)) + "\n")

    def pytest_unconfigure(self, config):
        subprocess.Popen.__init__ = _popen_init
        self._out.close()

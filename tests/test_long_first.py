"""The long files the suite starts first (`tests/conftest.py` LONG_FIRST) exist, and
collection puts them first, longest first, the others after in their own order."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import LONG_FIRST, TESTS

ROOT = TESTS.parent


def test_every_long_file_exists_once():
    assert len(set(LONG_FIRST)) == len(LONG_FIRST)
    missing = [f for f in LONG_FIRST if not (TESTS / f).is_file()]
    assert not missing, f"LONG_FIRST names files that are gone: {missing}; update tests/conftest.py"


def test_collection_starts_with_the_long_files_in_their_order():
    picked = [LONG_FIRST[0], LONG_FIRST[1], "test_long_first.py", "sim/test_tables.py"]
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                          "-p", "no:cacheprovider", *[f"tests/{f}" for f in reversed(picked)]],
                         capture_output=True, text=True, cwd=ROOT, timeout=120).stdout
    files = []
    for line in out.splitlines():
        if "::" in line:
            f = line.split("::")[0].removeprefix("tests/")
            if not files or files[-1] != f:
                files.append(f)
    # The two long ones first, longest first; then the others in the order given.
    assert files == [picked[0], picked[1], "sim/test_tables.py", "test_long_first.py"]


def test_make_keeps_that_order_for_xdist():
    # xdist's loadscope would otherwise reorder the files by their number of tests.
    pytest_line = next(line for line in (ROOT / "Makefile").read_text().splitlines()
                       if line.startswith("PYTEST :="))
    assert "--dist loadscope" in pytest_line and "--no-loadscope-reorder" in pytest_line

"""The markers `make test-fast` leaves out (pyproject.toml): ``e2e`` by place, ``browser``
by the ``chromium`` fixture (tests/conftest.py), ``slow`` on the tests themselves."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def selected(marks: str, *paths: str) -> list[str]:
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-m", marks,
                          "-p", "no:cacheprovider", *paths],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode in (0, 5), out.stdout + out.stderr  # 5: none selected
    return [line for line in out.stdout.splitlines() if "::" in line]


def test_the_fast_set_leaves_out_e2e_browser_and_slow_tests():
    fast = "not e2e and not browser and not slow"
    assert selected(fast, "tests/e2e/test_cli_errors.py", "tests/e2e/test_stage.py") == []
    browser = selected("browser", "tests/e2e/test_stage.py", "tests/e2e/test_stage_session.py")
    assert browser and all("test_stage.py::" in t for t in browser)
    assert len(selected("slow", "tests/spatialkey/test_jit.py")) == 4
    kept = selected(fast, "tests/spatialkey/test_jit.py", "tests/test_cli_entry.py")
    assert "tests/test_cli_entry.py::test_console_module_runs" in kept
    assert not any("test_with_no_writable_cache_location" in t for t in kept)

"""The markers `make test-fast` leaves out (pyproject.toml): ``e2e`` by place, ``browser``
by the ``chromium`` fixture (tests/conftest.py), ``slow`` on the tests themselves."""

import contextlib
import io
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


class _Selected:
    """A plugin keeping the ids of the tests a session selected (after ``-m``)."""

    def __init__(self):
        self.ids: list[str] = []

    def pytest_collection_finish(self, session):
        self.ids = [item.nodeid for item in session.items]


def selected(marks: str, *paths: str) -> list[str]:
    """The test ids ``pytest --collect-only -m MARKS PATHS`` selects, run in this process
    (a session of its own, on the project's configuration)."""
    kept, out = _Selected(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        code = pytest.main(["--collect-only", "-q", "-m", marks, "-p", "no:cacheprovider",
                            "-p", "no:xdist", "-p", "no:faulthandler", "--rootdir", str(ROOT),
                            "-c", str(ROOT / "pyproject.toml"),
                            *(str(ROOT / p) for p in paths)], plugins=[kept])
    assert code in (0, 5), out.getvalue()  # 5: none selected
    return kept.ids


def test_the_fast_set_leaves_out_e2e_browser_and_slow_tests():
    fast = "not e2e and not browser and not slow"
    assert selected(fast, "tests/e2e/test_cli_errors.py", "tests/e2e/test_stage.py") == []
    browser = selected("browser", "tests/e2e/test_stage.py", "tests/e2e/test_stage_session.py")
    assert browser and all("test_stage.py::" in t for t in browser)
    assert len(selected("slow", "tests/spatialkey/test_jit.py")) == 4
    kept = selected(fast, "tests/spatialkey/test_jit.py", "tests/test_cli_entry.py")
    assert "tests/test_cli_entry.py::test_console_module_runs" in kept
    assert not any("test_with_no_writable_cache_location" in t for t in kept)

"""Which modules a piece of code loads, run in a fresh interpreter (the test's own has
loaded everything by then)."""

from __future__ import annotations

import json
import subprocess
import sys


def loaded_after(code: str, modules: tuple[str, ...]) -> list[str]:
    """Those of `modules` in `sys.modules` after `code` runs in a new interpreter, sorted."""
    check = (f"{code}\nimport json as _j, sys as _s\n"
             f"print(_j.dumps(sorted(m for m in {modules!r} if m in _s.modules)))")
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.splitlines()[-1])

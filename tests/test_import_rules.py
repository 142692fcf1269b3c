"""The packages' import rules (DESIGN.md, "Packages"). Which of our packages may import
which, and that no imports form a cycle, are import-linter contracts (pyproject.toml,
`lint-imports` in `make test`); this checks which outside packages each of `spatialkey`
and `sim` uses, imports inside functions included."""

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: Besides the standard library. numba's llvmlite: its version keys the kernel cache.
ALLOWED = {
    "spatialkey": {"numpy", "scipy", "numba", "llvmlite"},
    "sim": {"numpy", "anycrc"},
}


def outside_imports(package: str, root: Path = ROOT) -> dict[str, list[str]]:
    """{top-level outside package: ["file:line", ...]} of every import in `package`."""
    found: dict[str, list[str]] = {}
    for path in sorted((root / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.partition(".")[0]
                if top != package and top not in sys.stdlib_module_names:
                    found.setdefault(top, []).append(f"{path.relative_to(root)}:{node.lineno}")
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_a_package_imports_only_the_outside_packages_it_may(package):
    extra = {top: where for top, where in outside_imports(package).items()
             if top not in ALLOWED[package]}
    assert not extra, f"{package} may import only {sorted(ALLOWED[package])} and the " \
                      f"standard library; it imports {extra}"


def test_the_check_sees_imports_inside_functions_and_skips_our_own(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(
        "import os\nfrom . import n\nimport pkg.n\n\ndef f():\n    from rich import text\n")
    assert outside_imports("pkg", tmp_path) == {"rich": ["pkg/m.py:6"]}


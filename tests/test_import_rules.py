"""The packages' import rules (DESIGN.md, "Packages"). Which of our packages may import
which, and that no imports form a cycle, are import-linter contracts (pyproject.toml,
`lint-imports` in `make test`); this checks which outside packages each of `spatialkey`
and `sim` uses, imports inside functions included, and that each protocol's bus backend is
in its own unit, which the contract keeps `driver.bus` from importing."""

import ast
import importlib
import sys
import tomllib
from pathlib import Path

import pytest

from driver.bus.base import ServoBus
from driver.protocols import UNITS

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



#: The vendor SDKs, spoken only by the protocols' backends (driver/protocols/NAME/bus.py).
VENDOR_SDKS = ("dynamixel_sdk", "scservo_sdk")


@pytest.mark.parametrize("unit", UNITS)
def test_a_protocols_bus_backend_lives_in_its_own_unit(unit):
    spec = importlib.import_module(f"driver.protocols.{unit}").PROTOCOL
    module, _ = spec.backend
    assert module == f"driver.protocols.{unit}.bus", \
        f"{spec.name}'s backend is {module}; it belongs in its unit, driver/protocols/{unit}/bus.py"
    backend = spec.bus_class()
    assert issubclass(backend, ServoBus) and backend.protocol == spec.name


def test_the_bus_layer_speaks_no_vendor_sdk():
    in_bus = {sdk: [w for w in where if w.startswith("driver/bus/")]
              for sdk, where in outside_imports("driver").items() if sdk in VENDOR_SDKS}
    assert not any(in_bus.values()), f"driver/bus/ imports a vendor SDK: {in_bus}; a " \
                                     "protocol's backend belongs in its unit"


def test_the_contract_holds_driver_bus_away_from_every_unit():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    contracts = [c for c in config["tool"]["importlinter"]["contracts"]
                 if c["type"] == "forbidden" and c["source_modules"] == ["driver.bus"]]
    assert len(contracts) == 1, "pyproject.toml needs one forbidden contract from driver.bus"
    assert sorted(contracts[0]["forbidden_modules"]) == sorted(
        f"driver.protocols.{unit}" for unit in UNITS), \
        "the contract must name every unit in driver.protocols.UNITS"

"""The kinds of input source: the modules of `driver.input.sources`, each a kind,
read without importing them.

Each module's ``SPEC`` and ``LIVE`` (see `driver.input.sources`) are plain literals,
read from its text (a kind's name is its module's, ``_`` written ``-``: `midi_file` is
``midi-file``), so that the [input] table of a profile (`driver.input.config`) and the
commands' help name every kind without loading the sources, and so numpy
(`spatialkey --help` stays fast). Modules whose names start with ``_`` are helpers.
"""

from __future__ import annotations

import ast
import functools
import pkgutil
from dataclasses import dataclass
from pathlib import Path

#: Where the kinds are: one module each.
SOURCES_DIR = Path(__file__).with_name("sources")
#: The order the sources are listed in (a kind not named here comes after these).
ORDER = ("spacemouse", "joystick", "keyboard", "figure8", "script", "recording")
#: The spec without one given or in the profile's [input] source.
DEFAULT = "spacemouse"


@dataclass(frozen=True)
class Kind:
    """A kind of input source, as its module declares it."""

    name: str
    spec: str  # how it is written: "script:FILE", "spacemouse[:SELECTOR]", "keyboard"
    live: bool = True

    @property
    def arg(self) -> str:
        """"required", "optional" or "none": whether its spec takes an ARG."""
        rest = self.spec.removeprefix(self.name)
        return "required" if rest.startswith(":") else "optional" if rest else "none"

    def accepts(self, arg: str) -> bool:
        return bool(arg) if self.arg == "required" else not arg or self.arg == "optional"


@functools.cache
def kinds() -> dict[str, Kind]:
    """Every source kind by name, in `ORDER`; read without importing the modules."""
    found = {}
    for info in pkgutil.iter_modules([str(SOURCES_DIR)]):
        if not info.name.startswith("_"):
            found[info.name.replace("_", "-")] = _declared(info.name)
    rank = {name: i for i, name in enumerate(ORDER)}
    return dict(sorted(found.items(), key=lambda kv: (rank.get(kv[0], len(rank)), kv[0])))


def _declared(name: str) -> Kind:
    path = SOURCES_DIR / f"{name}.py"
    values: dict[str, object] = {}
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if (isinstance(node, ast.Assign) and len(node.targets) == 1
                and isinstance(node.targets[0], ast.Name)
                and node.targets[0].id in ("SPEC", "LIVE")):
            values[node.targets[0].id] = ast.literal_eval(node.value)
    if not isinstance(values.get("SPEC"), str):
        raise TypeError(f"input source module {path} must define SPEC as a plain string")
    return Kind(name.replace("_", "-"), str(values["SPEC"]), bool(values.get("LIVE", True)))


def specs(live_only: bool = False) -> list[str]:
    """How each kind's spec is written, in `ORDER` (for help and error messages)."""
    return [k.spec for k in kinds().values() if k.live or not live_only]


def spoken(items: list[str]) -> str:
    """``a, b or c``."""
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} or {items[-1]}"

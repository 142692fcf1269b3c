"""``spatialkey bench``: every benchmark section, each a ratio against a baseline
measured in the same run (the machine is shared and noisy, so absolute times
alone mean little).

A section is a module in this package defining ``NAME`` (the JSON key),
``TITLE`` and ``run(quick: bool) -> dict``. The dict holds plain numbers; by
convention it has ``ratio`` and the two figures the ratio is made of. A section
says what its figures mean with ``headline(figures) -> Headline`` (or a sequence
of them, the first its own): the figure that answers its question, the baseline,
the ratio, the goal and so the verdict, and the few details worth a line
(`driver.bench._headline`). A section without one is shown with all its figures.
"""

from __future__ import annotations

import importlib
import pkgutil
import warnings
from collections.abc import Callable

from driver import signals
from driver.bench._headline import (
    Goal,
    Headline,
    at_least,
    at_most,
    detail,
    fmt,
    headlines_of,
    section_verdict,
)
from driver.bus.servoconfig import ServoConfigWarning

__all__ = ["Goal", "Headline", "at_least", "at_most", "detail", "fmt", "headlines_of",
           "run", "section_verdict", "sections"]


def sections() -> dict[str, object]:
    found = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(module, "run") and hasattr(module, "NAME"):
            found[module.NAME] = module
    return found


def run(only: list[str] | None = None, quick: bool = False,
        on_section: Callable[[str, object, dict], None] | None = None) -> dict[str, dict]:
    """Run the chosen sections in turn; each one's figures gain ``headlines`` (their
    JSON form, `Headline.to_json`) and ``verdict``; a section that raises gives only
    ``error`` and the verdict "failed", and the rest still run. `on_section(name,
    module, figures)` is called as each one ends, so a long run shows its results as
    they come. A stop signal ends the run (`driver.signals`: raised, in the section it
    lands in)."""
    chosen = sections()
    if only:
        unknown = sorted(set(only) - set(chosen))
        if unknown:
            raise ValueError(
                f"unknown bench section(s) {', '.join(unknown)}; "
                f"choose from {', '.join(sorted(chosen))}"
            )
        chosen = {name: chosen[name] for name in dict.fromkeys(only)}
    results = {}
    for name, module in chosen.items():
        try:
            with warnings.catch_warnings():
                # The bench's own simulated servos come at their models' factory settings:
                # advice to configure them (wide own limits) is not a figure, just noise.
                warnings.simplefilter("ignore", ServoConfigWarning)
                figures = module.run(quick=quick)
        except Exception as e:  # one broken section must not lose the others' figures
            if signals.ending():  # a stop signal is ending the run: this failed on the way out
                raise
            figures = {"error": f"{type(e).__name__}: {e}", "headlines": [],
                       "verdict": "failed"}
        else:
            heads, _ = headlines_of(module, figures)
            figures["headlines"] = [h.to_json() for h in heads]
            figures["verdict"] = section_verdict(heads) if heads else "info"
        results[name] = figures
        if on_section is not None:
            on_section(name, module, figures)
    return results

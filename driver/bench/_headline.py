"""What a bench section says first: its headline figure against its baseline and goal.

A section may define ``headline(figures) -> Headline | Sequence[Headline]``, given the
dict its ``run`` returned; the first headline is the section's own, any further ones are
goals of equal weight (start-up has a cold and a warm goal). ``Headline.details`` are
the few figures worth a line below it; the JSON keeps every figure either way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

VERDICTS = ("met", "missed", "info")


@dataclass(frozen=True)
class Goal:
    """A bound on the headline's ``value`` or its ``ratio``: ``op`` is "<=" or ">="."""

    op: str
    limit: float
    on: str = "value"
    source: str = ""  # why the goal is what it is, in words a user has

    def __post_init__(self):
        if self.op not in ("<=", ">=") or self.on not in ("value", "ratio"):
            raise ValueError(f"bench goal: op {self.op!r} on {self.on!r}; use <= or >= on "
                             "value or ratio")

    def met(self, value: float) -> bool:
        return value <= self.limit if self.op == "<=" else value >= self.limit

    def text(self, unit: str) -> str:
        sign = "≤" if self.op == "<=" else "≥"
        if self.on == "ratio":
            return f"ratio {sign} {fmt(self.limit)}"
        return f"{sign} {fmt(self.limit, unit)}"


def at_most(limit: float, on: str = "value", source: str = "") -> Goal:
    return Goal("<=", limit, on, source)


def at_least(limit: float, on: str = "value", source: str = "") -> Goal:
    return Goal(">=", limit, on, source)


@dataclass(frozen=True)
class Headline:
    """One figure that answers the section's question.

    ``baseline`` is the figure it is compared with in the same run (``baseline_name``
    says what it is); ``ratio`` is the section's own ratio of the two, and
    ``ratio_name`` says which way it reads ("of the wire limit", "× faster"). With a
    ``goal`` the verdict is "met" or "missed" (a figure that is not a number misses);
    without one it is "info".
    """

    name: str
    value: float
    unit: str = ""
    baseline: float | None = None
    baseline_name: str = ""
    ratio: float | None = None
    ratio_name: str = ""
    goal: Goal | None = None
    details: Sequence[tuple[str, str]] = field(default_factory=tuple)

    @property
    def verdict(self) -> str:
        if self.goal is None:
            return "info"
        judged = self.ratio if self.goal.on == "ratio" else self.value
        if judged is None or not math.isfinite(judged):
            return "missed"
        return "met" if self.goal.met(judged) else "missed"

    def to_json(self) -> dict:
        return {
            "name": self.name, "value": self.value, "unit": self.unit,
            "baseline": self.baseline, "baseline_name": self.baseline_name,
            "ratio": self.ratio, "ratio_name": self.ratio_name,
            "goal": None if self.goal is None else {
                "op": self.goal.op, "limit": self.goal.limit, "on": self.goal.on,
                "text": self.goal.text(self.unit), "source": self.goal.source},
            "verdict": self.verdict,
        }

    def lines(self) -> list[str]:
        """The headline row and, indented below it, the comparison and goal."""
        head = f"{self.name}: {fmt(self.value, self.unit)}"
        parts = []
        if self.baseline is not None:
            parts.append(f"baseline {fmt(self.baseline, self.unit)}"
                         + (f" ({self.baseline_name})" if self.baseline_name else ""))
        if self.ratio is not None:
            gap = "" if self.ratio_name.startswith("×") else " "
            parts.append(f"ratio {fmt(self.ratio)}{gap}{self.ratio_name}")
        if self.goal is not None:
            parts.append(f"goal {self.goal.text(self.unit)}"
                         + (f" ({self.goal.source})" if self.goal.source else ""))
        return [f"{head}   [{self.verdict.upper()}]", *(f"  {p}" for p in parts)]


def detail(label: str, value, unit: str = "") -> tuple[str, str]:
    """A details row: a label and the value formatted with its unit."""
    return label, value if isinstance(value, str) else fmt(value, unit)


def fmt(value, unit: str = "") -> str:
    """Three significant figures (whole numbers as they are), then the unit."""
    if value is None:
        return "—"
    if isinstance(value, int) or (isinstance(value, float) and not math.isfinite(value)):
        text = str(value)
    elif isinstance(value, float):
        text = f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.3g}"
    else:
        return str(value)
    if not unit:
        return text
    return f"{text}{unit}" if unit in ("×", "%") else f"{text} {unit}"


def headlines_of(section, figures: dict) -> tuple[list[Headline], str | None]:
    """The section's headlines, or none and why (a section without ``headline``, or one
    whose figures lack what it reads: another engineer changed the figures)."""
    make = getattr(section, "headline", None)
    if make is None:
        return [], None
    try:
        made = make(figures)
    except (KeyError, TypeError, ValueError, ZeroDivisionError) as e:
        return [], f"no headline ({type(e).__name__}: {e})"
    return ([made] if isinstance(made, Headline) else list(made)), None


def section_verdict(headlines: Sequence[Headline]) -> str:
    verdicts = {h.verdict for h in headlines}
    if "missed" in verdicts:
        return "missed"
    return "met" if "met" in verdicts else "info"

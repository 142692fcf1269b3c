"""A bench section's headlines, checked against the figures its `run` returned: what
`spatialkey bench` prints first must be made from those figures (no timing asserted).
`quick_run` is one section's ``spatialkey bench --quick --json``, run once a session for
every test that checks it; `STORED` is one real quick run's figures of every section."""

from __future__ import annotations

import copy
import functools
import json
import math
import re
from pathlib import Path

from driver.bench import Headline, headlines_of
from driver.cli.bench import section_lines
from tests.cli_run import run_cli

#: `spatialkey bench --quick --json` on the 2-core CI machine (load about 6), one real run:
#: {section: figures}. Regenerate after a section's figures change.
STORED = json.loads((Path(__file__).resolve().parent / "bench_figures.json").read_text())


def assert_headlines(section, figures: dict) -> list[Headline]:
    heads, problem = headlines_of(section, figures)
    assert problem is None and heads, f"{section.NAME}: {problem or 'no headline'}"
    for head in heads:
        assert head.verdict in ("met", "missed", "info"), head
        assert head.verdict != "info" or head.goal is None
        assert isinstance(head.value, (int, float)) and not isinstance(head.value, bool)
        assert math.isfinite(head.value) or head.verdict == "missed", head
        if head.baseline is not None:
            assert head.baseline_name, head
    text = "\n".join(section_lines(section.NAME, section, figures))
    assert text.startswith(f"{section.NAME}: ") and heads[0].name in text
    # A goal is said in words a user has, not as a project document or issue number.
    assert not re.search(r"DESIGN|\bissues? \d", text), text
    return heads


@functools.cache
def _quick_run(name: str) -> str:
    ran = run_cli("bench", "--only", name, "--quick", "--json")
    assert ran.returncode == 0, ran.stdout + ran.stderr
    return ran.stdout


def quick_run(name: str) -> dict:
    """Section `name`'s figures from ``spatialkey bench --only NAME --quick --json`` (with
    its ``headlines`` and ``verdict``), run once per test session: several suites check
    the same run."""
    return copy.deepcopy(json.loads(_quick_run(name))[name])

"""What `spatialkey bench` prints for each section, made from one real run's figures
(`tests.bench_headlines.STORED`) rather than a new run: the headlines, their verdicts,
and the section's text and JSON form. Each section's own test runs it once, quick, and
checks that run's figures."""

from __future__ import annotations

import json

import pytest

from driver import bench
from driver.bench import section_verdict
from driver.cli.bench import section_lines
from tests.bench_headlines import STORED, assert_headlines

#: Shaped, not stored: a run takes minutes and a browser (test_bench_report's _stage_figures).
NOT_STORED = {"stage"}


def test_every_section_has_its_figures_stored():
    # A section added later stores one run's figures with it, so its text is checked here.
    assert set(STORED) == set(bench.sections()) - NOT_STORED


@pytest.mark.parametrize("name", sorted(STORED))
def test_a_stored_run_reads_as_headlines_then_details(name):
    section = bench.sections()[name]
    figures = dict(STORED[name])
    heads = assert_headlines(section, figures)
    text = section_lines(name, section, figures)
    assert text[0] == f"{name}: {section.TITLE}   => {section_verdict(heads).upper()}"
    for head in heads:  # each headline's own lines, in order, then its details indented
        at = text.index(f"  {head.lines()[0]}")
        assert text[at:at + len(head.lines())] == [f"  {line}" for line in head.lines()]
        for label, said in head.details:
            assert any(line.startswith("      ") and label in line and said in line
                       for line in text[at:]), (label, said)
    # --json: the headlines as plain data, the verdict the text's.
    saved = json.loads(json.dumps([h.to_json() for h in heads]))
    assert [h["name"] for h in saved] == [h.name for h in heads]

"""Every `spatialkey ...` line of the docs pages' ```sh blocks is one the command line
takes: its command exists and its options are spelled as the parser spells them. (The
README's lines are run as well, by tests/test_readme_commands.py; a page's lines name
placeholder files and devices, so here they are parsed, not run.)"""

from __future__ import annotations

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

from driver.cli import build_parser

DOCS = Path(__file__).resolve().parent.parent / "docs"


def doc_lines() -> list[tuple[str, str]]:
    """(page, line) for each spatialkey command of the pages' sh blocks; a shell line of
    several commands (`;`, a trailing `&`) gives each; a synopsis (`[X Y Z ...]`) none."""
    found = []
    for page in sorted(DOCS.glob("*.md")):
        for block in re.findall(r"^```sh\n(.*?)^```", page.read_text(), re.S | re.M):
            for raw in block.replace("\\\n", " ").splitlines():
                for part in raw.split("#")[0].split(";"):
                    part = part.strip().removesuffix("&").strip()
                    if part.startswith("spatialkey ") and " [" not in part:
                        found.append((page.name, part))
    return found


LINES = doc_lines()


def test_the_pages_show_commands():
    pages = {page for page, _ in LINES}
    assert {"show.md", "sound.md", "lipsync.md", "timecode.md", "osc.md", "export.md"} <= pages


@pytest.mark.parametrize(("page", "line"), LINES, ids=[f"{p}: {w}" for p, w in LINES])
def test_a_pages_command_is_one_the_command_line_takes(page, line):
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            build_parser().parse_args(shlex.split(line)[1:])
    except SystemExit as exc:
        assert not exc.code, f"docs/{page}: {line!r}: {err.getvalue().strip()}"

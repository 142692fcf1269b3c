"""Every command the README shows runs as written on a machine with no devices.

Each ```sh block's `spatialkey ...` and `make TARGET` lines run in order in one scratch
folder (a line may use what an earlier one wrote), on the simulator only where the line
says `--sim`. A line that would run until stopped gets a short `--duration`; a keyboard
line runs in a pseudo-terminal with its keys typed. A line that cannot run here says why
in its comment: `needs hardware`, or `(runs the tests)` for the make targets that run
this suite.
"""

from __future__ import annotations

import os
import re
import select
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
MAKEFILE = ROOT / "Makefile"

#: A line whose comment says one of these is not run, and the reason is in the README.
NOT_RUN = ("needs hardware", "(runs the tests)")
#: Commands that run until stopped, and the --duration each gets here (demo's must be over 1).
DURATION = {"perform": "1", "view": "1", "demo": "1.5"}
#: For a command reading the keyboard: (output to wait for, keys to type), in turn.
KEYSTROKES = {"teach": [("undo the last change", b" "), ("captured", b"q")]}


@dataclass(frozen=True)
class Line:
    text: str  # as the README writes it, continuation lines joined
    argv: tuple[str, ...]  # after `spatialkey`, variables expanded
    skip: str  # why it is not run here, or ""


def readme_lines(text: str) -> list[Line]:
    """The spatialkey and make lines of every ```sh block, in order."""
    found: list[Line] = []
    variables: dict[str, str] = {}
    for block in re.findall(r"^```sh\n(.*?)^```", text, re.S | re.M):
        for raw in block.replace("\\\n", " ").splitlines():
            words = shlex.split(raw, comments=True)
            if not words:
                continue
            if len(words) == 1 and re.fullmatch(r"[A-Za-z_]\w*=\S*", words[0]):
                name, _, value = words[0].partition("=")
                variables[name] = value
                continue
            if words[0] not in ("spatialkey", "make"):
                continue  # `. .venv/bin/activate` and the like
            words = [re.sub(r"\$(\w+)", lambda m: variables[m.group(1)], w) for w in words]
            comment = raw.partition("#")[2]
            skip = next((mark for mark in NOT_RUN if mark in comment), "")
            argv = tuple(words[1:]) if words[0] == "spatialkey" else make_target(words[1:])
            found.append(Line(raw.strip(), argv, skip))
    return found


def make_target(args: list[str]) -> tuple[str, ...]:
    """What `make TARGET` runs, when its recipe is one spatialkey command (else ())."""
    if len(args) != 1:
        return ()
    recipe = re.search(rf"^{re.escape(args[0])}:.*\n\t(.*)$", MAKEFILE.read_text(), re.M)
    if recipe is None or not recipe.group(1).startswith("$(BIN)/spatialkey"):
        return ()
    return tuple(shlex.split(recipe.group(1))[1:])


def as_run_here(argv: tuple[str, ...]) -> list[str]:
    """The line's arguments, with a short --duration where it would run until stopped."""
    args = list(argv)
    if args[0] in DURATION and "--duration" not in args:
        args += ["--duration", DURATION[args[0]]]
    return args


def in_a_terminal(args: list[str], keys: list[tuple[str, bytes]], cwd: Path,
                  timeout_s: float = 120.0) -> tuple[int, str]:
    """Run `spatialkey ARGS` with a pseudo-terminal as its terminal, typing `keys`."""
    master, slave = os.openpty()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TERM": "xterm"}
    proc = subprocess.Popen([sys.executable, "-m", "driver.cli", *args], cwd=cwd, env=env,
                            stdin=slave, stdout=slave, stderr=slave, start_new_session=True)
    os.close(slave)
    out, pending = b"", list(keys)
    deadline = time.monotonic() + timeout_s
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            if pending and pending[0][0].encode() in out:
                os.write(master, pending.pop(0)[1])
            ready, _, _ = select.select([master], [], [], 0.1)
            if ready:
                try:
                    out += os.read(master, 65536)
                except OSError:  # the child closed the terminal
                    break
        code = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    return code, out.decode(errors="replace")


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """A folder with the repository's profiles and examples where the README expects them."""
    where = tmp_path_factory.mktemp("readme")
    for name in ("hw_profiles", "spatialkey"):
        (where / name).symlink_to(ROOT / name)
    return where


LINES = readme_lines(README.read_text())


def test_the_readme_shows_commands_and_each_runs_here_or_says_why_not():
    assert sum(1 for line in LINES if not line.skip) >= 8
    for line in LINES:
        assert line.skip or line.argv, f"README: {line.text!r} runs no spatialkey command " \
                                       f"here; mark it with one of {NOT_RUN}"


def test_lines_that_run_forever_get_a_short_duration():
    assert as_run_here(("perform", "p", "k", "--sim")) == ["perform", "p", "k", "--sim",
                                                          "--duration", "1"]
    assert as_run_here(("perform", "--duration", "10")) == ["perform", "--duration", "10"]
    assert make_target(["demo"]) == ("demo",)
    assert make_target(["test"]) == ()


# All slow, as a later line may read what an earlier one wrote (the take a perform recorded).
@pytest.mark.slow
@pytest.mark.parametrize("line", [pytest.param(line, id=line.text)
                                  for line in LINES if not line.skip])
def test_the_readme_command_runs(line, scratch, monkeypatch, capsys):
    from driver.cli import main

    args = as_run_here(line.argv)
    if "keyboard" in args:
        keys = KEYSTROKES.get(args[0])
        assert keys is not None, f"no keys to type for {line.text!r}: add them to KEYSTROKES"
        code, out = in_a_terminal(args, keys, scratch)
    else:
        monkeypatch.chdir(scratch)
        try:
            code = main(args)
        except SystemExit as e:  # --help
            code = e.code
        captured = capsys.readouterr()
        out = captured.out + captured.err
    assert code == 0, f"README: {line.text!r} exited {code}:\n{out[-3000:]}"

"""The ``python -m sim`` server when its parent has gone: the control pipe's reader closed
before a line could reach it ends the server quietly, never a traceback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_GOOD = {"protocol": "dynamixel2", "baudrate": 1_000_000, "servos": [[1, "XL430-W250"]],
         "priority": "normal"}


def _serve_to_a_gone_parent(config: dict) -> subprocess.CompletedProcess:
    """Run the server with its control pipe's reader already closed (the parent exited
    before the start-up line came) and its stdin open, as a parent's would be."""
    read_fd, write_fd = os.pipe()
    os.close(read_fd)
    stdin_r, stdin_w = os.pipe()
    try:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        proc = subprocess.run([sys.executable, "-m", "sim", json.dumps(config)],
                              stdin=stdin_r, stdout=write_fd, stderr=subprocess.PIPE,
                              text=True, env=env, timeout=60)
    finally:
        for fd in (write_fd, stdin_r, stdin_w):
            os.close(fd)
    return proc


@pytest.mark.parametrize(("config", "status"), [
    (_GOOD, 0),  # the start-up line: nobody to serve
    ({**_GOOD, "servos": [[1, "no-such-model"]]}, 1),  # a refusal: still a refusal
], ids=["start-up line", "refusal"])
def test_a_parent_gone_before_the_first_line_ends_the_server_quietly(config, status):
    proc = _serve_to_a_gone_parent(config)
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr, proc.stderr
    assert proc.returncode == status, proc.stderr

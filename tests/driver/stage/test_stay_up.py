"""The commands' side of the stage: its `view:` line, and `stay_up` (play --view) after the
run, until the user quits."""

from __future__ import annotations

import io
import os
from pathlib import Path

from driver.profile import load_profile
from driver.stage import stay_up
from driver.stage.process import StageProcess

ROOT = Path(__file__).resolve().parents[3]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"


def test_the_stage_stays_up_until_q_or_the_end_of_input():
    profile = load_profile(FIGURE)
    with StageProcess(profile, [("figure_keys", KEYS)], mode="play") as stage:
        read, write = os.pipe()
        with os.fdopen(read) as stdin, os.fdopen(write, "w") as feed:
            feed.write("something else\nq\n")
            feed.flush()
            out = io.StringIO()
            assert stay_up(stage, "play: the take is over", out=out, stdin=stdin) == "q"
            assert out.getvalue() == (f"play: the take is over: the stage stays up at "
                                      f"{stage.url}; q or Ctrl-C quits\n")
            assert stage.alive  # quitting is the command's to do; the page was still up
            feed.close()
            assert stay_up(stage, "play", out=io.StringIO(), stdin=stdin) == "end of input"
    assert not stage.alive


def test_a_stage_on_another_port_than_asked_says_so_on_its_view_line(capsys):
    import argparse
    import re
    import socket

    from driver.stage import open_stage

    profile = load_profile(FIGURE)
    with socket.socket() as taken:  # another server has the port asked for
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        stage = open_stage(profile, [("figure_keys", KEYS)],
                           argparse.Namespace(view=port, view_host="127.0.0.1"), mode="play")
        try:
            line = capsys.readouterr().out.strip()
            moved = re.fullmatch(r"view: http://127\.0\.0\.1:(\d+) \(port (\d+) is in use, so "
                                 r"the stage took (\d+)\)", line)
            assert moved, line
            assert int(moved[2]) == port and moved[1] == moved[3] != str(port)
        finally:
            stage.close()

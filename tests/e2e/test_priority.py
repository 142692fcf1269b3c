"""`spatialkey perform` at each priority it can get, through the command itself: it says
on its startup line what the loop got, and a run the kernel refuses real-time priority
(a child without CAP_SYS_NICE and with RLIMIT_RTPRIO and RLIMIT_NICE at 0) still runs,
saying how to allow it. `view` and `demo` say it in the same words."""

from __future__ import annotations

import ctypes
import os
import resource
import subprocess
import sys

from tests.driver.test_realtime import CAP_SYS_NICE, PR_CAPBSET_DROP, privileged
from tests.e2e.conftest import ROOT

#: How long each run lasts: its startup line is what these tests are about, and its end
#: ("ran its ...") shows the loop ran at the priority it said.
RUN_S = "0.2"
FIGURE = [str(ROOT / "hw_profiles" / "dxl_figure.toml"),
          str(ROOT / "spatialkey" / "examples" / "figure_keys.json")]
PERFORM = [sys.executable, "-m", "driver.cli", "perform", *FIGURE,
           "--sim", "--input", "figure8", "--duration", RUN_S, "--status", "plain"]
# The stage on a free port, its cursor from figure8 (no page needed), the status on the page.
VIEW = [sys.executable, "-m", "driver.cli", "view", *FIGURE, "--sim", "--input", "figure8",
        "--duration", RUN_S, "--view", "0"]


def _perform(*extra: str, unprivileged: bool = False,
             command: list[str] = PERFORM) -> subprocess.CompletedProcess:
    def drop():
        ctypes.CDLL(None, use_errno=True).prctl(PR_CAPBSET_DROP, CAP_SYS_NICE, 0, 0, 0)
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        resource.setrlimit(resource.RLIMIT_NICE, (0, 0))

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([*command, *extra], capture_output=True, text=True, cwd=ROOT,
                          env=env, timeout=120, preexec_fn=drop if unprivileged else None,
                          check=False)


def test_perform_refused_real_time_priority_runs_at_normal_and_says_how_to_allow_it():
    out = _perform(unprivileged=True)
    assert out.returncode == 0, out.stderr
    (line,) = [s for s in out.stdout.splitlines() if "loop at" in s]
    assert line.startswith("spatialkey perform: loop at normal priority: real-time scheduling "
                           "is not permitted (RLIMIT_RTPRIO is 0), nor is nice -10; to allow")
    assert "/etc/security/limits.d/spatialkey.conf" in line
    assert f"exit: ran its {RUN_S} s; torque off" in out.stdout


@privileged
def test_perform_says_it_runs_the_loop_at_real_time_priority_when_permitted():
    out = _perform()
    assert out.returncode == 0, out.stderr
    assert "spatialkey perform: loop at real-time priority (SCHED_FIFO 10) ..." in out.stdout
    assert f"exit: ran its {RUN_S} s; torque off" in out.stdout


def test_perform_priority_normal_asks_for_nothing():
    out = _perform("--priority", "normal")
    assert out.returncode == 0, out.stderr
    assert ("spatialkey perform: loop at normal priority (as --priority normal asks) ..."
            in out.stdout)


def test_view_says_its_loop_priority_as_perform_does():
    refused = _perform(unprivileged=True, command=VIEW)
    assert refused.returncode == 0, refused.stdout + refused.stderr
    # Its default --status is off (the page shows the status): the line is said all the same.
    view, *rest = refused.stdout.splitlines()
    assert view.startswith("view: http://127.0.0.1:")
    (line,) = [s for s in rest if "loop at" in s]
    assert line.startswith("spatialkey view: loop at normal priority: real-time scheduling "
                           "is not permitted (RLIMIT_RTPRIO is 0), nor is nice -10; to allow")
    assert line.endswith("(--priority normal skips asking) ...")
    assert f"exit: ran its {RUN_S} s; torque off" in refused.stderr
    normal = _perform("--priority", "normal", command=VIEW)
    assert normal.returncode == 0, normal.stdout + normal.stderr
    assert ("spatialkey view: loop at normal priority (as --priority normal asks) ..."
            in normal.stdout.splitlines())

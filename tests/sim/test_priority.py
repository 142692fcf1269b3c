"""The simulator's own scheduling priority (`sim.priority`), both ways: as permitted here
(real-time, when this user may), and unprivileged, in a child process that cannot: it
drops CAP_SYS_NICE from its capability bounding set before it execs (as root: that
capability would override any limit) and runs with RLIMIT_RTPRIO 0 and RLIMIT_NICE at 0
(no negative nice either). The bus then still serves, through the real SDK, and says what
it got and how to allow more. The nice step between is reached by a real-time request the
kernel refuses."""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import resource
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from sim import SimulatedBus
from sim import priority as pr

ROOT = Path(__file__).resolve().parents[2]
_PR_CAPBSET_DROP, _CAP_SYS_NICE = 24, 23


def _probe(code: str = "print(json.dumps(raise_priority('auto').to_json()))") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", "import json\nfrom sim.priority import *\n" + code],
                          capture_output=True, text=True, timeout=60, cwd=ROOT,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))


REALTIME_PERMITTED = json.loads(_probe().stdout)["kind"] == "realtime"
needs_realtime = pytest.mark.skipif(not REALTIME_PERMITTED,
                                    reason="this user may not take real-time scheduling")


def _drop_nice_privileges():
    """preexec_fn: no real-time scheduling and no negative nice for the child."""
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_NICE, (0, 0))
    if os.geteuid() == 0:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_CAPBSET_DROP, _CAP_SYS_NICE, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP, CAP_SYS_NICE)")


def _run_unprivileged(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT, preexec_fn=_drop_nice_privileges,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))


# Starts a bus in the unprivileged child, pings servo 1 through the SDK, prints the result.
SERVE_AND_PING = """
    import json, os
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler
    from sim import SimulatedBus
    with SimulatedBus("dynamixel2", {1: "XL430-W250"}) as bus:
        port = PortHandler(bus.port)
        assert port.openPort()
        model, comm, _ = PacketHandler(2.0).ping(port, 1)
        port.closePort()
        print(json.dumps({"scheduling": bus.scheduling.to_json(), "ping": comm == COMM_SUCCESS,
                          "model": model, "now": bus.stats()["scheduling"]}))
"""


@needs_realtime
def test_auto_takes_round_robin_real_time_with_a_guard_where_permitted():
    with SimulatedBus("dynamixel2", {1: "XL430-W250"}) as bus:
        assert bus.scheduling == pr.Priority("realtime", f"SCHED_RR {pr.RT_PRIORITY}")
        pid = bus._proc.pid
        assert os.sched_getscheduler(pid) & ~os.SCHED_RESET_ON_FORK == os.SCHED_RR
        assert os.sched_getscheduler(pid) & os.SCHED_RESET_ON_FORK  # nothing it starts inherits
        assert os.sched_getparam(pid).sched_priority == pr.RT_PRIORITY
        limits = Path(f"/proc/{pid}/limits").read_text()
        rttime = next(line for line in limits.splitlines() if line.startswith("Max realtime timeout"))
        assert rttime.split()[3:5] == [str(int(pr.RTTIME_SOFT_S * 1e6)),
                                       str(int(pr.RTTIME_HARD_S * 1e6))]
        assert bus.stats()["scheduling"] == f"SCHED_RR {pr.RT_PRIORITY}"


def test_normal_leaves_the_priority_alone():
    with SimulatedBus("dynamixel2", {1: "XL430-W250"}, priority="normal") as bus:
        assert bus.scheduling == pr.Priority("normal", "normal")
        assert os.sched_getscheduler(bus._proc.pid) == os.SCHED_OTHER
        assert bus.stats()["scheduling"] == "normal"


def test_an_unknown_priority_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="bus 'legs': priority 'max': use one of auto, normal"):
        SimulatedBus("dynamixel2", {1: "XL430-W250"}, name="legs", priority="max")
    with pytest.raises(ValueError, match="priority 'max': use one of auto, normal"):
        pr.raise_priority("max")


def test_refused_real_time_falls_back_to_a_negative_nice_and_says_how_to_allow_more():
    # This sandbox's root may not raise RLIMIT_NICE (no CAP_SYS_RESOURCE), so the nice step
    # is reached by a real-time request the kernel refuses (priority 0 is not one for RR).
    done = _probe("print(json.dumps([raise_priority('auto', rt_priority=0).to_json(), "
                  "current()]))")
    got, now = json.loads(done.stdout)
    if got["kind"] == "normal":
        pytest.skip("this user may not take a negative nice either")
    assert got["kind"] == "nice" and got["text"] == now == f"nice {pr.NICE}"
    assert got["note"].startswith("real-time scheduling refused (Invalid argument)")
    assert "CAP_SYS_NICE" in got["note"] and "rtprio" in got["note"]


def test_unprivileged_without_a_nice_either_it_serves_at_normal_priority_and_says_so():
    done = _run_unprivileged(SERVE_AND_PING)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["ping"] and out["now"] == "normal"
    note = out["scheduling"]["note"]
    assert out["scheduling"]["kind"] == "normal"
    assert note.startswith("real-time scheduling refused (Operation not permitted)")
    assert "a negative nice refused" in note and "replies may come late" in note
    assert "CAP_SYS_NICE" in note


def test_sim_serve_says_once_for_every_bus_when_it_falls_back(tmp_path):
    from tests.e2e.test_perform_protocols import _figure

    # Three buses, three bus processes: one note.
    profile = _figure(tmp_path, {"neck_pan": "MX-28", "neck_tilt": "MX-106", "jaw": "SCS15"})
    code = f"""
        import subprocess, sys
        proc = subprocess.Popen([sys.executable, "-m", "driver.cli", "sim", "serve",
                                 {str(profile)!r}], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        first = proc.stdout.readline()
        proc.terminate()
        out, err = proc.communicate(timeout=30)
        print(first + out, end="")
        print(err, end="", file=sys.stderr)
    """
    done = _run_unprivileged(code)
    assert done.stdout.split()[0] in ("body", "head", "face") and "/dev/pts/" in done.stdout
    notes = [line for line in done.stderr.splitlines() if "priority" in line]
    assert notes == [notes[0]] and notes[0].startswith(
        "spatialkey sim: the simulator runs at normal priority: real-time scheduling refused")


@needs_realtime
def test_a_process_spinning_at_real_time_drops_back_to_normal():
    # The guard for a bug the serve loop does not have: SIGXCPU after RTTIME_SOFT_S of CPU
    # without blocking, and the handler leaves real-time scheduling.
    done = _probe("""
import time
got = raise_priority('auto')
start = time.monotonic()
while current() != 'normal' and time.monotonic() - start < 1.5:
    pass
print(json.dumps([got.text, current(), time.monotonic() - start]))
""")
    got, after, spun_s = json.loads(done.stdout)
    assert got == f"SCHED_RR {pr.RT_PRIORITY}" and after == "normal"
    assert pr.RTTIME_SOFT_S <= spun_s < pr.RTTIME_HARD_S
    assert "back to normal scheduling" in done.stderr


def test_the_serve_loop_blocks_between_requests():
    """At any priority the idle serve loop sleeps: its CPU over a second is a few ms."""
    with SimulatedBus("dynamixel2", {1: "XL430-W250"}) as bus:
        before = bus.stats()["cpu_s"]
        time.sleep(1.0)
        assert bus.stats()["cpu_s"] - before < 0.05


CAN_HOLD_LATENCY = os.access(pr.CPU_LATENCY_DEVICE, os.W_OK)


def _holds_latency_device(pid: int) -> bool:
    targets = []
    for fd in list(Path(f"/proc/{pid}/fd").iterdir()):
        with contextlib.suppress(FileNotFoundError):  # the listing's own descriptor
            targets.append(os.readlink(fd))
    return pr.CPU_LATENCY_DEVICE in targets


def _kernel_limit_us() -> int:
    """The CPU latency limit now in force (reading the device opens no request of its own
    that counts: it reads the aggregate)."""
    with open(pr.CPU_LATENCY_DEVICE, "rb") as f:
        return int.from_bytes(f.read(4), sys.byteorder, signed=True)


@pytest.mark.skipif(not CAN_HOLD_LATENCY, reason=f"{pr.CPU_LATENCY_DEVICE} is not writable here")
def test_auto_keeps_the_cores_awake_while_a_bus_runs_and_lets_go_after_the_last():
    me = os.getpid()
    before = pr._hold["users"]  # buses other tests in this process may still run
    with SimulatedBus("dynamixel1", {1: "AX-12A"}) as one:
        assert one.cores_awake == pr.CoresAwake(True, pr.AWAKE_TEXT)
        # Held by the process that started the bus, not by the server process.
        assert _holds_latency_device(me) and not _holds_latency_device(one._proc.pid)
        assert _kernel_limit_us() == 0
        with SimulatedBus("feetech-sts", {1: "STS3215"}) as two:
            assert two.cores_awake == pr.CoresAwake(True, pr.AWAKE_TEXT)
            assert pr._hold["users"] == before + 2
        assert _holds_latency_device(me)  # the first bus still runs
    assert pr._hold["users"] == before
    assert _holds_latency_device(me) == bool(before)


def test_normal_leaves_the_cores_alone():
    with SimulatedBus("dynamixel1", {1: "AX-12A"}, priority="normal") as bus:
        assert bus.cores_awake is None
        assert not _holds_latency_device(os.getpid())
        assert not _holds_latency_device(bus._proc.pid)


def test_without_the_device_nothing_is_held_and_it_says_why(monkeypatch, tmp_path):
    missing = tmp_path / "no_such_device"
    monkeypatch.setattr(pr, "CPU_LATENCY_DEVICE", str(missing))
    got = pr.hold_cores_awake()
    assert not got.held
    assert str(missing) in got.text and "No such file or directory" in got.text
    assert "root or write access" in got.text
    pr.release_cores_awake()  # a release without a hold changes nothing
    assert pr._hold == {"fd": None, "users": 0}

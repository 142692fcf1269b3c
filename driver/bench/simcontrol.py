"""The simulator's control channel: what a `move` costs, and what a busy control client
costs the wire.

- ``move_socket_us``: one `SimControl.move` round trip (socket → the ``sim serve``
  process → its bus child's pipe → back), median and 99th percentile; against
  ``move_pipe_us``, the same operation straight over a `SimulatedBus` pipe.
- ``read_quiet_us`` / ``read_busy_us``: a 10-servo GroupSyncRead of present position
  at 1 Mbps from the real SDK, median per read, with a second process sending
  moves as fast as the socket answers them (busy) or stopped (quiet), phases
  interleaved; ``ratio`` = busy / quiet, 1.0 = no cost. On a loaded 2-core machine
  most of any difference is the three processes' CPU, not the simulator's timing:
  ``server_late_*_us`` is the simulator's own lateness (the mean time a read's last
  reply reached the pty after the moment it would have on a real wire, from its
  ``stats``), and ``busy_moves_per_s_upper`` is how hard that client pushed.
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from driver.bench._children import kill

NAME = "simcontrol"
TITLE = "Simulator control channel: move round trip, and a busy control client's cost to the wire"
SERVOS = 10
PRESENT_POSITION = 132
_HAMMER = """
import signal, sys
from driver.simcontrol import SimControl
count = 0
def done(*_):
    print(count, flush=True)
    sys.exit(0)
signal.signal(signal.SIGTERM, done)
with SimControl(sys.argv[1]) as sim:
    while True:
        sim.move(1, 1000 + 2000 * (count % 2))
        count += 1
        if count == 1:
            print("ready", flush=True)
"""


def _serve(socket_path: Path) -> tuple[subprocess.Popen, str]:
    args = [sys.executable, "-m", "driver.cli", "sim", "serve", "--protocol", "dynamixel2",
            "--control", str(socket_path)]
    for i in range(1, SERVOS + 1):
        args += ["--servo", f"{i}:XL430-W250"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError("the simulator did not start")
    return proc, line.split()[1]


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        kill(proc)


def _round_trips_us(call, n: int) -> list[float]:
    times = []
    for k in range(n):
        start = time.perf_counter()
        call(k)
        times.append((time.perf_counter() - start) * 1e6)
    return sorted(times)


def run(quick: bool = False) -> dict:
    from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, PacketHandler, PortHandler

    from driver.simcontrol import SimControl
    from sim import SimulatedBus

    moves, rounds, reads = (200, 3, 30) if quick else (2000, 10, 100)
    figures: dict[str, float] = {"load_avg_1min": os.getloadavg()[0]}
    with SimulatedBus("dynamixel2", {1: "XL430-W250"}, name="bench") as bus:
        pipe = _round_trips_us(lambda k: bus.move(1, 1000 + k % 2000), moves)
    with tempfile.TemporaryDirectory(prefix="skb") as tmp:
        sock = Path(tmp) / "c.sock"
        proc, port_path = _serve(sock)
        try:
            with SimControl(sock) as sim:
                socket_us = _round_trips_us(lambda k: sim.move(1, 1000 + k % 2000), moves)
                for i in range(1, SERVOS + 1):  # as a configured rig has it
                    sim.poke(i, "return_delay_time", 0)
            port = PortHandler(port_path)
            port.openPort()
            port.setBaudRate(1_000_000)
            reader = GroupSyncRead(port, PacketHandler(2.0), PRESENT_POSITION, 4)
            for i in range(1, SERVOS + 1):
                reader.addParam(i)
            hammer = subprocess.Popen([sys.executable, "-c", _HAMMER, str(sock)],
                                      stdout=subprocess.PIPE, text=True,
                                      env=dict(os.environ, PYTHONPATH=os.pathsep.join(
                                          p for p in (str(Path(__file__).parents[2]),
                                                      os.environ.get("PYTHONPATH")) if p)))
            if hammer.stdout.readline().strip() != "ready":  # connected: its first move made
                raise RuntimeError(f"bench: the busy client exited ({hammer.wait()}) at its start")
            phases: dict[str, list[float]] = {"quiet": [], "busy": []}
            late = {"quiet": [0.0, 0], "busy": [0.0, 0]}  # end-late seconds, transactions
            failed = {"quiet": 0, "busy": 0}
            busy_s = 0.0
            with SimControl(sock) as sim:
                try:
                    for _ in range(rounds):
                        for phase in ("quiet", "busy"):
                            hammer.send_signal(signal.SIGCONT if phase == "busy"
                                               else signal.SIGSTOP)
                            time.sleep(0.05)
                            before = sim.request("stats")["buses"]["bus"]
                            start = time.perf_counter()
                            for _ in range(reads):
                                failed[phase] += reader.txRxPacket() != COMM_SUCCESS
                            took = time.perf_counter() - start
                            after = sim.request("stats")["buses"]["bus"]
                            phases[phase].append(took / reads * 1e6)
                            late[phase][0] += after["end_late_total_s"] - before["end_late_total_s"]
                            late[phase][1] += reads
                            if phase == "busy":
                                busy_s += took + 0.05
                finally:
                    hammer.send_signal(signal.SIGCONT)
                    hammer.terminate()
                    out, _ = hammer.communicate(timeout=10)
                    port.closePort()
            hammer_moves = int(out.split()[0]) if out.split() else 0
        finally:
            _stop(proc)
    quiet, busy = statistics.median(phases["quiet"]), statistics.median(phases["busy"])
    figures.update({
        "move_socket_us": statistics.median(socket_us),
        "move_socket_p99_us": socket_us[int(0.99 * (len(socket_us) - 1))],
        "move_pipe_us": statistics.median(pipe),
        "socket_vs_pipe": statistics.median(socket_us) / statistics.median(pipe),
        "read_quiet_us": quiet,
        "read_busy_us": busy,
        "ratio": busy / quiet,
        # How late the simulator put a read's last reply on the pty, past its wire time.
        "server_late_quiet_us": late["quiet"][0] / late["quiet"][1] * 1e6,
        "server_late_busy_us": late["busy"][0] / late["busy"][1] * 1e6,
        "failed_reads_quiet": failed["quiet"],
        "failed_reads_busy": failed["busy"],
        # Moves while it ran, over the busy phases' time (it also ran during warm-up).
        "busy_moves_per_s_upper": hammer_moves / busy_s if busy_s else 0.0,
    })
    return figures


def headline(f: dict):
    from driver.bench import Headline, detail

    return Headline(
        f"{SERVOS}-servo sync read at 1 Mbps with a control client busy",
        f["read_busy_us"] / 1e3, "ms",
        baseline=f["read_quiet_us"] / 1e3, baseline_name="the control channel quiet",
        ratio=f["ratio"], ratio_name="× quiet (1 = no cost)",
        details=[
            detail("move round trip over the socket, median / p99",
                   f"{f['move_socket_us']:.0f} / {f['move_socket_p99_us']:.0f} µs"),
            detail("  the same over SimulatedBus's pipe", f["move_pipe_us"], "µs"),
            detail("simulator's own lateness, quiet / busy",
                   f"{f['server_late_quiet_us']:.0f} / {f['server_late_busy_us']:.0f} µs"),
            detail("the busy client's moves a second, at most", f["busy_moves_per_s_upper"], ""),
            detail("load average", f["load_avg_1min"], ""),
        ])

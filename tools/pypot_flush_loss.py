"""How often pypot's `DxlIO` loses a write on the simulated Protocol 1.0 bus.

    .venv/bin/python tools/pypot_flush_loss.py [RUNS]   # needs pypot: pip install pypot==5.0.2

pypot flushes its port both ways before every packet, so a write that gets no reply (a
SYNC WRITE) can be discarded by the next call's flush before the kernel has handed it to
the simulator (docs/simulator.md, "A client that flushes its output"). RUNS runs (30 by
default) of 40 rounds of enable_torque, set_goal_position, get_goal_position,
disable_torque, is_torque_enabled on four servos (an AX-12A, an MX-28, an AX-18A, an
MX-64 at 1 Mbps), each run on a fresh `sim.SimulatedBus`; it prints the rounds whose goal
was not applied and those whose torque stayed on (each a lost SYNC WRITE), the runs with
any loss, and the load average before and after. A measurement, not a test: pypot is not among the test extras.
"""

from __future__ import annotations

import os
import sys

from sim import SimulatedBus

SERVOS = {1: "AX-12A", 2: "MX-28", 3: "AX-18A", 4: "MX-64"}
ROUNDS = 40


def main() -> int:
    try:
        from pypot.dynamixel import DxlIO
    except ImportError:
        print("pypot is not installed: pip install pypot==5.0.2", file=sys.stderr)
        return 2
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 30
    ids = tuple(SERVOS)
    goal_lost = torque_left = runs_lossy = 0
    load = os.getloadavg()[0]
    for _ in range(runs):
        before = goal_lost + torque_left
        with SimulatedBus("dynamixel1", SERVOS) as bus:
            io = DxlIO(bus.port, baudrate=1_000_000, timeout=0.05)
            try:
                for k in range(ROUNDS):
                    goal = 10.0 if k % 2 else -10.0
                    io.enable_torque(ids)
                    io.set_goal_position(dict.fromkeys(ids, goal))
                    goal_lost += any(abs(g - goal) > 1 for g in io.get_goal_position(ids))
                    io.disable_torque(ids)
                    torque_left += any(io.is_torque_enabled(ids))
            finally:
                io.close()
        runs_lossy += goal_lost + torque_left > before
    print(f"pypot DxlIO, {runs} runs of {ROUNDS} rounds: goal not applied in {goal_lost}, "
          f"torque left on in {torque_left} of {runs * ROUNDS} rounds; a loss in {runs_lossy} "
          f"of {runs} runs; "
          f"load {load:.1f} -> {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

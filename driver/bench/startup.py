"""Start-up: how long `spatialkey perform` takes to put its first goal on the wire, cold
(nothing compiled: an empty cache) and warm (the cache from the cold run), and the tick.

Each run is a real ``python -m driver.cli perform`` process for the shipped Dynamixel
figure and its example keys (``--input figure8 --duration 0.1``), its port a simulator
pty that logs when every request's first byte reached the wire (`driver.bench._wiretap`,
the same monotonic clock as this process). Time to the first goal: from just before the
process is started to the wire start of its first SYNC_WRITE (the bumpless start's
goal := present, sent before torque goes on). ``first_to_second_goal_ms`` is the gap to
the next SYNC_WRITE, the first tick's, which spans torque going on: with the tick math
prepared before the bus opens nothing compiles in it, so it is milliseconds, not the
compiler's seconds. The cache is emptied by pointing ``NUMBA_CACHE_DIR`` at a new empty
folder (`spatialkey.jit` files kernels there first); ``printed_first_run_line`` says
whether the run printed `driver.tickmath.FIRST_RUN_LINE` (cold: 1, warm: 0).

Baseline, measured in the same run: the obvious script, ``python`` importing
``dynamixel_sdk`` and numpy, opening the same pty and sending one GroupSyncWrite of the
same servos: what any Python tool pays before its first goal. ``cold_ratio`` and
``warm_ratio`` are ours over it. The goals (`COLD_GOAL_S`, `WARM_GOAL_S`) are for a quiet
machine; the 1-minute load average is given alongside.

The tick: `TickMath.goal_ticks` + `safety.step` for the same rig and keys in this process,
against the numpy reference of the same math (`KeyframeSet.pose_at`, then
`servo_angles_deg` per joint) in the same rounds.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from driver.profile import Profile

NAME = "startup"
TITLE = "Start-up: perform's first goal on the wire, cold (empty JIT cache) and warm; the tick"
COLD_GOAL_S, WARM_GOAL_S = 15.0, 5.0
INST_SYNC_WRITE = 0x83
ROOT = Path(__file__).resolve().parents[2]
PROFILE = ROOT / "hw_profiles" / "dxl_figure.toml"
KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"

_BASELINE = """
import sys
import numpy
import dynamixel_sdk as sdk
port = sdk.PortHandler(sys.argv[1])
port.openPort()
port.setBaudRate(int(sys.argv[2]))
write = sdk.GroupSyncWrite(port, sdk.PacketHandler(2.0), 116, 4)
for servo_id in map(int, sys.argv[3:]):
    write.addParam(servo_id, [0, 8, 0, 0])
write.txPacket()
port.closePort()
"""


def _first_goals(sim, command: list[str], env: dict) -> tuple[float, float, str]:
    """(seconds from launch to the first SYNC_WRITE on the wire, seconds to the second
    (nan if none), the process's stderr) for one process talking to `sim`."""
    sim.requests()  # drain what came before
    start_s = time.perf_counter()
    done = subprocess.run(command, env=env, stdin=subprocess.DEVNULL, capture_output=True,
                          text=True, timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command[:4])} ... exited {done.returncode}: "
                           f"{done.stderr[-2000:]}")
    writes = [t for inst, t, _ in sim.requests() if inst == INST_SYNC_WRITE and t >= start_s]
    if not writes:
        raise RuntimeError("no SYNC_WRITE reached the wire")
    second = writes[1] - start_s if len(writes) > 1 else float("nan")
    return writes[0] - start_s, second, done.stdout + done.stderr


def _tick_us(profile: Profile, keys, quick: bool) -> tuple[float, float]:
    from driver import safety
    from driver.bench._timing import per_call_us
    from driver.kinematics import servo_angles_deg
    from driver.tickmath import TickMath

    rig = TickMath(profile, [keys])
    cursors = np.random.default_rng(9).uniform(-1, 1, (100 if quick else 500, 3))
    state = {"angles": np.zeros(len(rig.servo_names)),
             "safety": safety.start(safety.Limits.from_profile(profile),
                                    rig.angles_to_ticks(np.zeros(len(rig.servo_names))))}
    specs = [profile.joint(j) for j in keys.joints]
    slots = [[rig.index[s] for s in spec.servos] for spec in specs]
    limits = [rig.limits_deg(spec.servos) for spec in specs]

    def tick(cursor):
        goal, state["angles"] = rig.goal_ticks(cursor, state["angles"])
        state["safety"] = safety.step(state["safety"], goal, 0.01)

    def reference(cursor):
        pose, angles = keys.pose_at(cursor), state["angles"].copy()
        for j, spec in enumerate(specs):
            angles[slots[j]] = servo_angles_deg(spec.axes, pose.rotations[j], angles[slots[j]],
                                                limits[j])
        return angles

    ours, theirs = per_call_us([tick, reference], cursors, 3 if quick else 7)
    return ours, theirs


def run(quick: bool = False) -> dict:
    from driver.bench._wiretap import TappedBus
    from driver.profile import load_profile
    from driver.tickmath import FIRST_RUN_LINE
    from spatialkey import KeyframeSet

    load_before = os.getloadavg()[0]
    shipped = load_profile(PROFILE)
    (bus_spec,) = shipped.buses
    servos = {s.id: s.model for s in shipped.servos}
    out: dict = {}
    with TappedBus(bus_spec.protocol, servos, baudrate=bus_spec.baudrate,
                   name=bus_spec.name) as sim, tempfile.TemporaryDirectory() as tmp:
        profile_path = Path(tmp) / "figure.toml"
        profile_path.write_text(PROFILE.read_text().replace('port = "/dev/ttyUSB0"',
                                                            f'port = "{sim.port}"'))
        env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "jit"),
                   PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        perform = [sys.executable, "-m", "driver.cli", "perform", str(profile_path), str(KEYS),
                   "--input", "figure8", "--duration", "0.1", "--status", "off"]
        baseline = [sys.executable, "-c", _BASELINE, sim.port, str(bus_spec.baudrate),
                    *map(str, servos)]
        base_s = min(_first_goals(sim, baseline, env)[0] for _ in range(1 if quick else 3))
        cold_s, cold_second_s, cold_text = _first_goals(sim, perform, env)
        warm = [_first_goals(sim, perform, env) for _ in range(1 if quick else 3)]
        warm_s, warm_second_s, warm_text = min(warm)
    tick_us, reference_us = _tick_us(shipped, KeyframeSet.load(KEYS), quick)
    out.update(
        cold_first_goal_s=cold_s, warm_first_goal_s=warm_s, baseline_first_goal_s=base_s,
        cold_ratio=cold_s / base_s, warm_ratio=warm_s / base_s, ratio=cold_s / base_s,
        cold_goal_s=COLD_GOAL_S, warm_goal_s=WARM_GOAL_S,
        cold_first_to_second_goal_ms=(cold_second_s - cold_s) * 1e3,
        warm_first_to_second_goal_ms=(warm_second_s - warm_s) * 1e3,
        printed_first_run_line_cold=int(FIRST_RUN_LINE in cold_text),
        printed_first_run_line_warm=int(FIRST_RUN_LINE in warm_text),
        tick_us=tick_us, reference_tick_us=reference_us, tick_ratio=tick_us / reference_us,
        load_avg_before=load_before, load_avg_after=os.getloadavg()[0],
    )
    return out


def headline(f: dict):
    from driver.bench import Headline, at_most, detail

    base = dict(baseline=f["baseline_first_goal_s"],
                baseline_name="a script sending one GroupSyncWrite", ratio_name="× the script")
    return [
        Headline("cold start (empty JIT cache) to the first goal on the wire",
                 f["cold_first_goal_s"], "s", ratio=f["cold_ratio"],
                 goal=at_most(f["cold_goal_s"], source="first run after install, quiet machine"), **base),
        Headline("warm start to the first goal on the wire", f["warm_first_goal_s"], "s",
                 ratio=f["warm_ratio"], goal=at_most(f["warm_goal_s"], source="a restart mid-show"),
                 **base, details=[
                     detail("first → second goal (torque on), cold / warm",
                            f"{f['cold_first_to_second_goal_ms']:.0f} / "
                            f"{f['warm_first_to_second_goal_ms']:.0f} ms"),
                     detail("tick of the shipped figure / its numpy reference",
                            f"{f['tick_us']:.3g} / {f['reference_tick_us']:.3g} µs"),
                     detail("load average, before / after",
                            f"{f['load_avg_before']:.1f} / {f['load_avg_after']:.1f}"),
                 ]),
    ]

"""Per-tick cost of the rig math: cursor → pose → servo angles → limited goal ticks.

A synthetic rig of 20 joints (10 one-axis, 5 "zy", 5 "zyx": 35 servos) and 32
keys. Measured in the same run: (a) the pose alone (`KeyframeSet.compile()`,
the core's evaluator: the RBF blend and a polar factor per joint), (b) the
whole tick as the live loop runs it, `Ticker.step` (blend, polar factors,
kinematics, ticks and the safety ramp in one compiled call), and the same tick
in two calls, `TickMath.goal_ticks` then `safety.step`, as `play` and the benches of
the loop call it; and the inverse kinematics of the 5 three-axis joints by
`driver.kinematics.solve` against scipy's `Rotation.as_euler` (one call per
joint, no branch choice), the obvious way to write it. The tick is also given
as a share of the wire time of the same servos' SYNC_WRITE (14 + N·5 bytes, 10
bits a byte) at 1 and 4 Mbps. `tick_figures` is the tick and its baseline
alone, which the core section shows too.
"""

from __future__ import annotations

import numpy as np

NAME = "tick"
TITLE = "The tick: cursor → 20 joints' goal ticks (32 keys), per tick"
CHAINS = ["z"] * 10 + ["zy"] * 5 + ["zyx"] * 5
KEYS = 32
GOAL_US = 10.0
GOAL_SOURCE = "a small share of a 20-servo SYNC_WRITE's 285 µs at 4 Mbps"


def _setup(quick: bool):
    from driver.bench._synthetic import rig_and_keys
    from driver.tickmath import TickMath

    profile, keys = rig_and_keys(CHAINS, KEYS, seed=11)
    cursors = np.random.default_rng(12).uniform(-1, 1, (300 if quick else 3000, 3))
    return profile, keys, TickMath(profile, [keys]), cursors


def tick_figures(quick: bool = False, setup=None) -> dict:
    """{"pose_only_us", "full_tick_us", "two_call_tick_us", "ratio", "servos", ...}: the
    live tick (`Ticker.step`), the same in two calls, and the pose alone, in one run."""
    from driver.bench._timing import per_call_us
    from driver.safety import Limits, start, step
    from driver.tickmath import Ticker

    profile, keys, rig, cursors = setup or _setup(quick)
    evaluator = keys.compile()
    ticker = Ticker(rig, start(Limits.from_profile(profile), rig.zero_ticks))
    state = {"angles": np.zeros(len(rig.servo_names)),
             "safety": start(Limits.from_profile(profile), rig.zero_ticks)}

    def live_tick(cursor):
        ticker.step(cursor, 0.01)

    def two_calls(cursor):
        goal, state["angles"] = rig.goal_ticks(cursor, state["angles"])
        state["safety"] = step(state["safety"], goal, 0.01)

    pose_us, tick_us, two_us = per_call_us([evaluator, live_tick, two_calls], cursors,
                                           3 if quick else 7)
    return {"joints": len(CHAINS), "servos": len(rig.servo_names), "keys": KEYS,
            "pose_only_us": pose_us, "full_tick_us": tick_us, "two_call_tick_us": two_us,
            "ratio": tick_us / pose_us}


def run(quick: bool = False) -> dict:
    from scipy.spatial.transform import Rotation

    from driver.bench._timing import per_call_us
    from driver.kinematics import chain, solve

    setup = _setup(quick)
    figures = tick_figures(quick, setup)
    _, keys, rig, cursors = setup
    evaluator = keys.compile()
    rounds = 3 if quick else 7

    three = [i for i, a in enumerate(CHAINS) if len(a) == 3]
    zyx = chain("zyx")
    poses = [evaluator(c)[0][three] for c in cursors[: len(cursors) // 3]]
    prev, lo, hi, out = np.zeros(3), np.full(3, -np.inf), np.full(3, np.inf), np.zeros(3)
    work = np.empty((3, 3, 3))

    def ours(rotations):
        for r in rotations:
            solve(zyx.kind, zyx.index, zyx.sign, zyx.third_sign, r, prev, 0.0, lo, hi, out, work)

    def scipy_euler(rotations):
        for r in rotations:
            Rotation.from_matrix(r).as_euler("ZYX")

    # The fast path must give the right angles, or its speed means nothing.
    for r in poses[0]:
        solve(zyx.kind, zyx.index, zyx.sign, zyx.third_sign, r, prev, 0.0, lo, hi, out, work)
        if not np.allclose(Rotation.from_euler("ZYX", out).as_matrix(), r, atol=1e-12):
            raise RuntimeError("kinematics.solve does not reproduce the rotation")
    ours_us, scipy_us = (t / len(three) for t in per_call_us([ours, scipy_euler], poses, rounds))
    n = len(rig.servo_names)
    wire = {baud: (14 + n * 5) * 10 / baud * 1e6 for baud in (1_000_000, 4_000_000)}
    tick_us = figures["full_tick_us"]
    return {
        **figures,
        "euler_solve_us": ours_us,
        "scipy_as_euler_us": scipy_us,
        "scipy_over_solve": scipy_us / ours_us,
        "tick_share_of_wire_1mbps": tick_us / wire[1_000_000],
        "tick_share_of_wire_4mbps": tick_us / wire[4_000_000],
    }


def tick_headline(f: dict, details=()):
    """The live tick against the pose alone, with the 10 µs goal (this section's and
    core's)."""
    from driver.bench import Headline, at_most

    return Headline(
        f"tick, cursor → {f['servos']} goal ticks ({f['keys']} keys, {f['joints']} joints)",
        f["full_tick_us"], "µs",
        baseline=f["pose_only_us"], baseline_name="the pose alone, KeyframeSet.compile()",
        ratio=f["ratio"], ratio_name="× the pose alone",
        goal=at_most(GOAL_US, source=GOAL_SOURCE), details=details)


def headline(f: dict):
    from driver.bench import detail

    return tick_headline(f, details=[
        detail("  the same in two calls, TickMath.goal_ticks + safety.step", f["two_call_tick_us"],
               "µs"),
        detail("3-axis inverse kinematics, kinematics.solve", f["euler_solve_us"], "µs"),
        detail("  scipy Rotation.as_euler, same rotations", f["scipy_as_euler_us"], "µs"),
        detail("tick as a share of its SYNC_WRITE's wire time, 1 / 4 Mbps",
               f"{f['tick_share_of_wire_1mbps']:.1%} / {f['tick_share_of_wire_4mbps']:.1%}"),
    ])

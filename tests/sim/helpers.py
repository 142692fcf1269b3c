"""Small helpers shared by the simulator tests."""

from __future__ import annotations

import contextlib
import time


def wait_for(predicate, timeout_s: float = 5.0) -> bool:
    """Poll `predicate` until it holds (True) or `timeout_s` passes (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def start_all(sims) -> None:
    """Start the simulators of `sims` (their values) at once, each its own process, rather
    than one after another. Stops them all if one fails."""
    from concurrent.futures import ThreadPoolExecutor

    sims = list(sims)
    try:
        with ThreadPoolExecutor(len(sims)) as pool:
            list(pool.map(lambda sim: sim.start(), sims))
    except BaseException:
        for sim in sims:
            sim.stop()
        raise


def fresh(sims) -> None:
    """Each simulator of `sims` (their values) `reset` to fresh servos on its process; one
    whose port a test made vanish is started again (a new port: read `port` afresh)."""
    for sim in sims:
        try:
            sim.reset()
        except ValueError as exc:
            if "port is gone" not in str(exc):
                raise
            sim.stop()
            sim.start()


def fresh_in(sims: dict, key):
    """`sims[key]`, `fresh` for this test: one of a module's simulators (`served_together`)."""
    sim = sims[key]
    fresh([sim])
    return sim


@contextlib.contextmanager
def served_together(sims: dict):
    """The simulators of `sims` (its values, none started) served by one process for the
    block (`SimulatedBus.start_together`): one interpreter started, not one a bus; each
    keeps its own pty and servos. Yields `sims`; stops them all after."""
    from sim import SimulatedBus

    SimulatedBus.start_together(list(sims.values()))
    try:
        yield sims
    finally:
        for sim in sims.values():
            sim.stop()

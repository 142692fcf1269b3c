"""`spatialkey setup PROFILE` walks a bag of factory-fresh servos (every one id 1 at the
factory rate) on the simulator as on a real bench: the simulator's `plug`/`unplug` connect
one servo at a time, by its place on the bus, as the walk asks."""

from __future__ import annotations

import contextlib
import io
import re
import sys

from driver.bringup.scan import scan
from driver.cli import main
from driver.profile import load_profile
from sim import SimulatedBus
from tests.e2e.conftest import FIGURE


class Bench:
    """Standard input for the walk: before each Enter it answers, the servo the prompt
    names is the only one plugged in (slot k for the k-th prompt)."""

    def __init__(self, sim: SimulatedBus):
        self.sim, self.answered = sim, 0

    def readline(self) -> str:
        self.answered += 1
        self.sim.unplug()
        self.sim.plug(self.answered)
        return "\n"


def test_the_setup_walk_runs_on_a_simulated_bag_of_factory_servos(tmp_path):
    profile = load_profile(FIGURE)
    (bus,) = profile.buses
    with SimulatedBus(bus.protocol, [(1, s.model) for s in profile.servos],
                      factory=True) as sim:
        assert {(s["id"], s["baudrate"]) for s in sim.state()} == {(1, 57_600)}
        out, saved = io.StringIO(), sys.stdin
        bench = Bench(sim)
        sys.stdin = bench
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
                code = main(["setup", str(FIGURE), "--port", sim.port])
        finally:
            sys.stdin = saved
        text = out.getvalue()
        assert code == 0, text
        assert bench.answered == len(profile.servos)
        for n, servo in enumerate(profile.servos, 1):
            assert f"[{n}/{len(profile.servos)}] connect only `{servo.name}`" in text
            assert re.search(rf"{servo.name}: id 1 -> {servo.id}, 57600 -> {bus.baudrate} baud; "
                             "ok", text), text
        assert f"all {len(profile.servos)} servo(s) set up" in text
        # Daisy-chained at the end: every servo answers at its own id and the bus's rate.
        sim.plug()
        found = scan([sim.port], [bus.protocol], [bus.baudrate]).found
        assert sorted((f.id, f.model) for f in found) == sorted(
            (s.id, s.model) for s in profile.servos)


def test_unplugged_servos_hear_nothing_and_plugging_in_boots_one(tmp_path):
    with SimulatedBus("dynamixel2", [(1, "XL430-W250"), (1, "XM430-W350")],
                      factory=True) as sim:
        sim.unplug()
        assert all(s["unplugged"] for s in sim.state())
        assert scan([sim.port], ["dynamixel2"], [57_600]).found == []  # nothing answers
        sim.plug(2)
        (found,) = scan([sim.port], ["dynamixel2"], [57_600]).found
        assert (found.id, found.model) == (1, "XM430-W350")  # the second one, alone
        assert [s["unplugged"] for s in sim.state()] == [True, False]

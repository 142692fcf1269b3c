"""One feedback read of 6 servos on each registered protocol, through the driver and its
vendor SDK against the simulator (which paces replies at the wire's speed), against the
wire time the read itself takes (`ServoBus.feedback_wire_s`): how much the host adds on top.

The cases come from `driver.protocols.PROTOCOLS`: each protocol's first model, and the first
of its models that reads another way (`ServoModel.bulk_read`), so a new protocol is measured
without an edit here. Protocol 1.0 with an AX and the Feetech SCS are read one servo at a
time (no sync read), so they pay the host's turnaround once a servo: their label says
"(in turn)"; an all-MX 1.0 bus is one BULK_READ.
"""

from __future__ import annotations

NAME = "protocols"
TITLE = "Feedback read of 6 servos per protocol: measured vs wire time"
SERVOS = 6
_OVER = ": over_wire"


def cases() -> list[tuple[str, str, int]]:
    """(protocol, model, zero ticks) to measure, in registry order: per protocol its first
    model, then the first model of each other read path; zero in the model's range."""
    from driver.protocols import PROTOCOLS

    out = []
    for protocol in PROTOCOLS.values():
        paths = set()
        for model in protocol.models:
            if model.bulk_read not in paths:
                paths.add(model.bulk_read)
                out.append((protocol.name, model.name,
                            (model.min_position_ticks + model.max_position_ticks + 1) // 2))
    return out


def run(quick: bool = False) -> dict:
    from driver.bench._timing import per_call_us
    from driver.bus import open_bus
    from driver.profile import BusSpec, ServoSpec
    from sim import SimulatedBus

    repeats = 20 if quick else 200
    out: dict = {"servos": SERVOS}
    worst = 0.0
    for protocol, model, zero in cases():
        ids = range(1, SERVOS + 1)
        with SimulatedBus(protocol, dict.fromkeys(ids, model), name="bench") as sim:
            spec = BusSpec("bench", protocol, sim.port, 1_000_000, feedback_every=1)
            servos = [ServoSpec(f"s{i}", "bench", i, model, zero, 1, -45.0, 45.0, 100.0)
                      for i in ids]
            with open_bus(spec, servos) as bus:
                (us,) = per_call_us([lambda _: bus.read_feedback()], [None], repeats)
                wire_ms = bus.feedback_wire_s(SERVOS) * 1000
                # Buses that may read in turn say which way they read once connected.
                in_turn = getattr(bus, "group_read", True) is False
        label = f"{protocol} {model}" + (" (in turn)" if in_turn else "")
        out[f"{label}: read_ms"] = us / 1000
        out[f"{label}: wire_ms"] = wire_ms
        out[f"{label}: bytes"] = round(wire_ms * 100)  # 10 bits a byte at 1 Mbps
        out[f"{label}{_OVER}"] = us / 1000 / wire_ms
        worst = max(worst, us / 1000 / wire_ms)
    out["ratio"] = worst  # the largest measured/wire of them
    return out


def labels(f: dict) -> list[str]:
    """The cases' labels in `run`'s figures, in the order measured."""
    return [key.removesuffix(_OVER) for key in f if key.endswith(_OVER)]


def headline(f: dict):
    from driver.bench import Headline, detail

    worst = max(labels(f), key=lambda label: f[f"{label}{_OVER}"])
    return Headline(
        f"feedback read of {f['servos']} servos on {worst}, the most over its wire",
        f[f"{worst}: read_ms"], "ms", baseline=f[f"{worst}: wire_ms"],
        baseline_name="the read's own wire time", ratio=f["ratio"], ratio_name="× the wire",
        details=[detail(label, f"{f[f'{label}: read_ms']:.2f} ms of {f[f'{label}: wire_ms']:.2f}"
                        f" ms on the wire (× {f[f'{label}{_OVER}']:.2f})")
                 for label in labels(f)])

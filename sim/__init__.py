"""Simulated smart servos that speak the real wire protocols behind a pseudo-terminal.

Judged by the unmodified vendor SDKs; never imports `driver`.

- `sim.tables`: control tables and models, as data.
- `sim.motion`: the horn's motion model (a closed-form trapezoid).
- `sim.servo`: one servo's registers, access rules and faults, protocol neutral.
- `sim.protocols`: the wire protocols, servo side, one unit each (codec and firmware),
  registered in `sim.protocols.PROTOCOLS`.
- `sim.server`: the serving process (pty, timing, collisions, the control dispatch).
- `sim.bus.SimulatedBus`: the Python API that starts, inspects and poses a bus.
- `sim.control`: the control socket of ``sim serve --control`` (JSON Lines).
"""

from __future__ import annotations

import importlib

__all__ = ["MODELS", "PROTOCOLS", "SimulatedBus", "running_buses"]
_HOME = {"MODELS": "sim.tables", "PROTOCOLS": "sim.protocols", "SimulatedBus": "sim.bus",
         "running_buses": "sim.bus"}


def __getattr__(name: str):
    # Lazy (PEP 562): importing the package must not import `sim.server` (through
    # `sim.bus`), or ``python -m sim.server`` warns that it ran a module already imported.
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module 'sim' has no attribute {name!r}")

"""The registry of wire protocols: one unit (a subpackage) per protocol, each owning its
servo models, control table, bus backend and packet code, review of servo settings and the
facts bring-up, the tick's wire budget, reboot and the stage need. Every consumer asks `get_protocol` / `PROTOCOLS` / `MODELS`;
no other module keeps a dict keyed by protocol name.

Adding a protocol: a subpackage defining `PROTOCOL` (a `spec.Protocol`), its backend in
its own `bus.py`, named in `UNITS` and in pyproject.toml's contract that keeps `driver.bus`
(which the backends build on) from importing any unit: it reaches them through here.
`tests/e2e/test_every_protocol.py` runs every consumer against every unit named here.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from types import MappingProxyType

from driver.errors import ProfileError
from driver.protocols.spec import Protocol, ServoModel

# Module names of the units, in the order bring-up searches them.
UNITS = ("dynamixel2", "dynamixel1", "feetech_sts", "feetech_scs")

PROTOCOLS: Mapping[str, Protocol] = MappingProxyType({
    p.name: p for p in (importlib.import_module(f"{__name__}.{u}").PROTOCOL for u in UNITS)})
MODELS: Mapping[str, ServoModel] = MappingProxyType({
    m.name: m for p in PROTOCOLS.values() for m in p.models})


def get_protocol(name: str, *, path: str | None = None, key: str | None = None) -> Protocol:
    """The protocol called `name`; an unknown one is a ProfileError listing the known ones."""
    return _lookup(PROTOCOLS, "protocol", "protocols", name, path, key)


def get_model(name: str, *, path: str | None = None, key: str | None = None) -> ServoModel:
    """The model called `name`; an unknown one is a ProfileError listing the known ones."""
    return _lookup(MODELS, "servo model", "models", name, path, key)


def same_framing(name: str) -> tuple[str, ...]:
    """The other protocols whose PING and READ are framed byte for byte like `name`'s: a
    servo of one answers the others', from its own register layout."""
    framing = PROTOCOLS[name].framing
    return tuple(p.name for p in PROTOCOLS.values() if p.framing == framing and p.name != name)


def _lookup(table: Mapping, kind: str, plural: str, name: str, path: str | None,
            key: str | None):
    try:
        return table[name]
    except KeyError:
        raise ProfileError(f"unknown {kind} {name!r}; known {plural}: {', '.join(sorted(table))}",
                           path=path, key=key) from None


__all__ = ["MODELS", "PROTOCOLS", "UNITS", "Protocol", "ServoModel", "get_model", "get_protocol",
           "same_framing"]

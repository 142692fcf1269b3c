"""What goes over Zenoh: the key expressions and their payloads (plain JSON, docs/hosts.md).

Every key is under ``spatialkey/<figure>/`` (`figure_key`: the profile's name). A figure
publishes `JOINTS`, `STATUS` and `EVENTS`; it subscribes to `CURSOR` (and
``<layer>/cursor``), ``action/<name>`` and `ESTOP`, and to `ALL_ESTOP` (every figure).
An input publisher declares a liveliness token ``inputs/<zid>`` while it runs, so the
figure can tell a silent performer from a vanished host. Payloads are UTF-8 JSON
objects; `encode` refuses NaN. `cursor_of` reads a cursor sample, raising `BadSample`
with the kind of fault (`BAD_KINDS`) for the receiver to count.
"""

from __future__ import annotations

import json
import math
from typing import Any

from driver.errors import HostsError

ROOT = "spatialkey"
JOINTS, STATUS, EVENTS = "joints", "status", "events"
CURSOR, ACTION, ESTOP, INPUTS = "cursor", "action", "estop", "inputs"
#: The e-stop every figure honours.
ALL_ESTOP = f"{ROOT}/{ESTOP}"
#: The characters a figure's name cannot have in a key expression.
_RESERVED = set("/*$?#")

#: Each kind of bad sample, as its report says it.
BAD_KINDS = {
    "malformed": "a sample that is no JSON object",
    "type": "a cursor that is not 3 numbers",
    "nonfinite": "a cursor with a NaN or infinite value",
    "unknown": "a sample on a key spatialkey does not have",
    "action": "an action spatialkey does not have",
}


class BadSample(ValueError):
    def __init__(self, kind: str, detail: str):
        self.kind, self.detail = kind, detail
        super().__init__(f"{BAD_KINDS[kind]} ({detail})")


def figure_key(name: str) -> str:
    """`name` as the chunk of a key expression, or a HostsError saying how to fix it."""
    if not name or _RESERVED & set(name) or name != name.strip():
        raise HostsError(f"figure name {name!r} cannot be a Zenoh key (no / * $ ? # and no "
                         "spaces at its ends); rename the profile's name, or give --figure NAME")
    return name


def key(figure: str, *parts: str) -> str:
    """``spatialkey/<figure>/<parts...>``."""
    return "/".join((ROOT, figure_key(figure), *parts))


def encode(payload: dict[str, Any]) -> bytes:
    """A payload as compact JSON bytes (NaN refused: no reader could parse it)."""
    return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()


def decode(data: bytes) -> dict[str, Any]:
    """A payload as an object, or BadSample("malformed")."""
    try:
        got = json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise BadSample("malformed", f"{len(data)} bytes: {exc}") from None
    if not isinstance(got, dict):
        raise BadSample("malformed", f"a JSON {type(got).__name__}, not an object")
    return got


def cursor_of(data: bytes) -> tuple[float, float, float]:
    """The ``cursor`` of a cursor sample ``{"cursor": [x, y, z], ...}``."""
    cursor = decode(data).get("cursor")
    if (not isinstance(cursor, list) or len(cursor) != 3
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in cursor)):
        raise BadSample("type", f"cursor {str(cursor)[:40]}")
    x, y, z = (float(v) for v in cursor)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise BadSample("nonfinite", f"cursor {cursor}")
    return x, y, z

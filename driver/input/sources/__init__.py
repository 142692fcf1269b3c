"""The input sources' registry: one module here per kind of source, found by name.

A spec is ``KIND[:ARG]``; `open_source` opens it with the module ``KIND`` of this
package (``-`` in a kind is ``_`` in its module's name: ``midi-file``, `midi_file`). A source module defines

- ``SPEC``: how its spec is written, e.g. ``"script:FILE"`` (an ARG it must have) or
  ``"spacemouse[:SELECTOR]"`` (one it may have); a plain ``"keyboard"`` takes none;
- ``LIVE = False`` if it replays a take rather than follow a performer now
  (``devices --watch`` shows live sources only); left out, it is live;
- ``make(arg, config, clock, backend)``: the open `driver.input.base.InputSource`
  (`arg` "" when the spec has none; `backend`, a `driver.input.devices.HidBackend`
  or None, is for HID sources).

``SPEC`` and ``LIVE`` are plain literals: `driver.input.kinds` reads them without
importing the module. Modules whose names start with ``_`` are helpers.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from driver.errors import InputError
from driver.input.config import InputConfig
from driver.input.kinds import DEFAULT, kinds, specs, spoken

if TYPE_CHECKING:
    from driver.input.base import InputSource
    from driver.input.devices import HidBackend


def open_source(spec: str | None, config: InputConfig | None = None,
                clock: Callable[[], float] = time.monotonic, *,
                backend: HidBackend | None = None, live_only: bool = False) -> InputSource:
    """Open the input named by `spec` (default: the config's `source`, else `DEFAULT`);
    with `live_only`, only a live kind (``devices --watch``)."""
    config = config or InputConfig()
    spec = spec or config.source or DEFAULT
    name, _, arg = spec.partition(":")
    kind = kinds().get(name)
    if live_only and kind is not None and not kind.live:
        raise InputError(f"{name}: replays a take, it is no live input; use "
                         f"{spoken(specs(live_only))}")
    if kind is None or not kind.accepts(arg):
        raise InputError(f"unknown input {spec!r}; use {spoken(specs(live_only))}")
    module = importlib.import_module(f"{__name__}.{name.replace('-', '_')}")
    return module.make(arg, config, clock, backend)

"""Servo bus backends: `open_bus` for one bus, `RigBus` for every bus of a profile.

The backends live in their protocols' units (`driver/protocols/NAME/bus.py`), built on
this package's base and transport; this package reaches them only through the registry
(`driver.protocols`), which names each and imports it on first use, so a missing vendor SDK
only fails the rig that needs it.
"""

from __future__ import annotations

from collections.abc import Iterable

from driver.bus.base import (
    BusStats,
    Feedback,
    FeedbackFault,
    FeedbackTimeout,
    ServoBus,
)
from driver.bus.rigbus import RigBus
from driver.bus.sdkport import latency_advice, latency_timer_ms
from driver.bus.servoconfig import Finding, ServoConfigError, ServoConfigWarning, ServoReport
from driver.errors import BusError
from driver.protocols import PROTOCOLS


def backend(protocol: str) -> type[ServoBus]:
    """The ServoBus class for `protocol` (its unit in driver.protocols names it), imported now."""
    try:
        spec = PROTOCOLS[protocol]
    except KeyError:
        raise BusError(f"no bus backend for protocol {protocol!r}; "
                       f"known: {', '.join(sorted(PROTOCOLS))}") from None
    return spec.bus_class()


def open_bus(bus_spec, servo_specs: Iterable, **options) -> ServoBus:
    """A ServoBus for `bus_spec` and the servos on it (not yet connected: call
    `connect()` or use it as a context manager). `options` go to the backend
    (`retries`, `timeout_slack_ms`, `check_settings`)."""
    return backend(bus_spec.protocol)(bus_spec, servo_specs, **options)


__all__ = [
    "BusStats", "Feedback", "FeedbackFault", "FeedbackTimeout", "Finding", "RigBus",
    "ServoBus", "ServoConfigError", "ServoConfigWarning", "ServoReport", "backend",
    "latency_advice", "latency_timer_ms", "open_bus",
]

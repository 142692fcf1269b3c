"""What a live run is given and what it gives back: each `Layer` (a keyframe set and the
input that drives its cursor) in, a `RunResult` out (`driver.live.LiveLoop.run`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from driver.tickstats import Timing

if TYPE_CHECKING:
    from driver.input.base import CursorSource
    from spatialkey import KeyframeSet


@dataclass(frozen=True)
class Layer:
    """One keyframe set of a performance and the input that drives its cursor."""

    name: str
    keys: KeyframeSet
    keys_path: str
    source: CursorSource  # poll(now_s) -> InputState
    input_spec: str


@dataclass(frozen=True)
class RunResult:
    event: str  # one of driver.events.EVENTS (each explained there)
    message: str
    # What the policy did at the stop: "hold" or "torque_off"; "none" when the run stopped
    # before it switched torque on and the policy is hold (nothing held, nothing sent).
    action: str
    ticks: int
    duration_s: float
    timing: Timing
    max_tracking_error_deg: float | None  # |command − present| over feedback ticks
    # Servos (names) the torque policy could not confirm: torque off sent but not read back
    # off (absent, their port gone, or read back on); or, holding after a start that failed
    # part way, torque on not confirmed. The message names them too, with bus and id.
    torque_off_failed: tuple[str, ...] = ()
    # The stop signal that arrived during the run (SIGINT, SIGTERM, SIGHUP), if one did:
    # the command's exit status is 128 + it (`driver.signals.exit_status`).
    signal: int | None = None
    # The loop thread's scheduling: "realtime", "nice" or "normal" (`driver.realtime`).
    priority: str = "normal"
    # The servos the stop was about (`driver.events.OFFENDING`: outside their limits, not
    # tracking, a hardware error), switched off whatever `action` says of the rest.
    offending: tuple[str, ...] = ()
    # Servos torque off went to (the policy's, or the offending ones) read back off.
    torque_off_read: tuple[str, ...] = ()

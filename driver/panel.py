"""The live status of a run, as an observer of the loop (`driver.observers`).

`StatusPanel` builds the `driver.status.Snapshot` of the loop's state and hands it to
a `StatusView` in the loop's slack (the view decides when a frame is due and fits);
its note line joins the run's own notes (a recording, playback progress, the takes)
and, for a few seconds, what a key that does nothing here would do elsewhere. At the
stop it draws the final state, or gives the terminal back when the run ends in an error.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from driver import signals
from driver.observers import LoopObserver, RunInfo, Stop, Tick
from driver.status import (
    LayerStatus,
    ServoStatus,
    Snapshot,
    StatusView,
    nearest_weights,
    outside_keys,
)
from driver.tickstats import STATUS_TICKS

#: How long a one-off message (a key that does nothing here) stays on the status line.
FLASH_S = 4.0
#: What keys of teach's, or a record key with no takes, say when pressed in a performance.
IDLE_ACTIONS = {
    "set_key": "space/Enter capture keys in spatialkey teach, not here",
    "delete_key": "Delete deletes keys in spatialkey teach, not here",
    "undo": "u undoes edits in spatialkey teach, not here",
    "move_key": "m moves keys in spatialkey teach, not here",
    "list_keys": "l lists keys in spatialkey teach (or: spatialkey keys KEYFILE)",
    "where": "w says where the cursor is in spatialkey teach; here the status line shows it",
    "teach": "t: teaching is spatialkey teach, not here",
    "record": "r records takes only with --takes OUT: nothing recorded",
    **dict.fromkeys(("go", "back", "stop"), "go, back and stop run a cue list in spatialkey "
                                            "show, not here"),
    **dict.fromkeys(("pose_prev", "pose_next", "pose_minus", "pose_plus", "pose_minus10",
                     "pose_plus10"), "[ ] , . < > move simulated servos in teach --sim, not here"),
}


class StatusPanel(LoopObserver):
    """Shows the run on `view`. `notes`: texts, or callables giving one, for the note line
    (empty ones left out); `legend`: the keys and how to stop, under the status."""

    every_tick = False
    run: RunInfo  # the run being shown, from its start

    def __init__(self, view: StatusView, *, notes: Sequence[str | Callable[[], str]] = (),
                 legend: str = ""):
        self.view, self.notes, self.legend = view, tuple(notes), legend
        self.flash, self.flash_until_s = "", -1.0  # a one-off message, until then
        self._idle: dict[str, str] = {}

    def on_start(self, run: RunInfo) -> None:
        self.run = run
        self._idle = {a: text for a, text in IDLE_ACTIONS.items()
                      if a not in run.handled_actions}

    def on_tick(self, tick: Tick) -> None:
        if tick.actions:
            idle = list(dict.fromkeys(self._idle[a] for a in sorted(tick.actions)
                                      if a in self._idle))
            if idle:
                self.flash, self.flash_until_s = "; ".join(idle), tick.t_s + FLASH_S
        self.view.show(tick.now_s, self.snapshot, tick.budget_s)

    def on_stop(self, stop: Stop) -> None:
        with signals.unless_terminal_gone():
            if stop.error is not None:
                self.view.close()  # give the terminal back before the traceback
            else:
                # The stop itself is the command's one summary line, printed after this.
                self.view.final(self.snapshot(note=self.note(final=True), last=None))

    def note(self, final: bool = False) -> str:
        """The note line: the run's notes, and a one-off message for a key that does
        nothing here (not in the final frame)."""
        notes = [n() if callable(n) else n for n in self.notes]
        tick = self.run.tick
        notes.append(self.flash if tick.t_s < self.flash_until_s and not final else "")
        return "; ".join(n for n in notes if n)

    def snapshot(self, note: str | None = None, last: int | None = STATUS_TICKS) -> Snapshot:
        """The loop's state now, for the view; its timing over the `last` ticks (None: the
        whole window), so a frame's cost stays flat however long the run."""
        run = self.run
        tick = run.tick
        timing = tick.stats.summary(last)
        cursors = tick.cursors
        layers = tuple(
            LayerStatus(la.name, cursors[i].copy(), nearest_weights(la.keys, cursors[i]),
                        outside_keys(la.keys, cursors[i]))
            for i, la in enumerate(run.layers))
        servos = []
        for i, spec in enumerate(run.profile.servos):
            fb = tick.feedback.get(spec.name)
            error = ""
            if fb is not None and fb.hardware_error:
                table = run.tables[spec.bus]
                error = ", ".join(table.fault_names(fb.hardware_error)) or hex(fb.hardware_error)
            at_read = tick.goal_at_read_ticks[i]
            servos.append(ServoStatus(
                key=tick.keys[i], name=spec.name,
                goal_deg=spec.ticks_to_angle(tick.command_ticks[i]),
                present_deg=None if fb is None else spec.ticks_to_angle(fb.position_ticks),
                load=None if fb is None else 100.0 * fb.load,
                temperature_c=None if fb is None else fb.temperature_c, error=error,
                goal_at_read_deg=None if np.isnan(at_read) else spec.ticks_to_angle(at_read),
                torque_on=None if fb is None else fb.torque_on))
        return Snapshot(t_s=tick.t_s, ticks=tick.ticks, target_rate_hz=run.rate_hz,
                        rate_hz=timing.rate_hz, tick_p50_ms=timing.tick_p50_ms,
                        tick_p99_ms=timing.tick_p99_ms, jitter_p99_ms=timing.jitter_p99_ms,
                        write_jitter_p99_ms=timing.write_jitter_p99_ms,
                        layers=layers, servos=tuple(servos),
                        note=self.note() if note is None else note, legend=self.legend)

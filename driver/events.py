"""The events a run can end with: what the live loop reports (`RunResult.event`), the
reason a `SafetyStop` carries, and what the torque policy (`SafetyPolicy.action_for`)
acts on. Every event but "exit" falls under the profile's `on_fault`, unless its
`[safety.on_event]` names the event; the servos an `OFFENDING` event is about are
switched off whatever either says.

One home, so a new stop cannot be raised without being listed (and explained) here:
`SafetyStop` refuses a reason that is not an event.
"""

from __future__ import annotations

from types import MappingProxyType

#: Each event and what it means, in the order docs/safety.md lists them.
MEANINGS = MappingProxyType({
    "fault": "a servo reported a hardware error, a port or input device vanished, or the "
             "host failed (a full disk under the recording)",
    "stall": "the host's own tick was later than stall_timeout_s",
    "servo_late": "a servo's replies were later than stall_timeout_s",
    "estop": "the performer pressed the input's e-stop",
    "interrupt": "Ctrl-C, SIGTERM or SIGHUP",
    "limit": "the bus refused a goal outside a servo's limits (nothing was sent)",
    "out_of_limits": "a servo was found outside its limits (at start, or by more than "
                     "limit_margin_deg while running)",
    "torque_lost": "a servo was found with torque off that the run did not switch off "
                   "(a brown-out, a reset)",
    "tracking": "a servo was further than tracking_error_deg from its goal for longer "
                "than tracking_timeout_s",
    "exit": "the run ended normally (its duration, or the end of a scripted input)",
})

#: The event names.
EVENTS: tuple[str, ...] = tuple(MEANINGS)

#: Events that name the servos they are about: one found outside its limits, one not
#: following its goals, one reporting a hardware error. Those servos may be running
#: away (a servo left in wheel mode, a wrong homing offset), so a stop switches them
#: off whatever the policy; the rest of the figure follows it. ("fault" names servos
#: only for a hardware error; a vanished port or input names none.)
OFFENDING: tuple[str, ...] = ("fault", "out_of_limits", "tracking")

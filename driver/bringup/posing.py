"""`Poser`: keys that turn a simulated servo's horn by hand, through the simulator's
control channel (`driver.simcontrol.SimControl`), for `teach --sim` and
`calibrate --sim`: on hardware a hand moves the figure, on the simulator these keys do.

``[`` / ``]`` choose the servo, ``,`` / ``.`` turn it 1 degree down / up, ``<`` / ``>``
10 degrees (degrees as the profile counts them: its zero and direction; each step
lands on a whole degree). The horn goes
where a hand would take it: free with torque off, against the servo with torque on.
A move never leaves the model's position range.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from driver.profile import Profile

STEPS_DEG = {",": -1.0, ".": 1.0, "<": -10.0, ">": 10.0}
SELECT = {"[": -1, "]": 1}
# The keyboard input's names for these keys (driver.input.KEY_ACTIONS), for teach.
ACTIONS = {"pose_prev": "[", "pose_next": "]", "pose_minus": ",", "pose_plus": ".",
           "pose_minus10": "<", "pose_plus10": ">"}
KEYS = tuple(STEPS_DEG) + tuple(SELECT)
HELP = ("simulator: [ ] choose the servo to move by hand, , . turn it 1 degree, "
        "< > 10 degrees")


class Poser:
    help = HELP

    def __init__(self, control, profile: Profile, servo_names: Sequence[str]):
        if not servo_names:
            raise ValueError("no servos to pose")
        self.control, self.profile = control, profile
        self.names = list(servo_names)
        self.index = 0

    @property
    def selected(self) -> str:
        return self.names[self.index]

    def select(self, name: str) -> None:
        self.index = self.names.index(name)

    def handle_action(self, action: str) -> str | None:
        """A keyboard input action (``pose_plus`` ...), as `handle` does its key."""
        key = ACTIONS.get(action)
        return None if key is None else self.handle(key)

    def handles(self, key: str) -> bool:
        return key in STEPS_DEG or key in SELECT

    def handle(self, key: str) -> str | None:
        """Act on one key; a message saying what happened, None for a key not ours."""
        if key in SELECT:
            self.index = (self.index + SELECT[key]) % len(self.names)
            return f"moving {self.selected} by hand ({self.index + 1}/{len(self.names)})"
        if key not in STEPS_DEG:
            return None
        servo = self.profile.servo(self.selected)
        bus = self.profile.bus(servo.bus).name
        present = self.control.peek(servo.id, "present_position", bus=bus)
        model = servo.model_info
        # To the nearest whole degree past the step, so repeated steps do not drift by
        # rounding (10 degrees is 113.8 ticks).
        angle = round(servo.ticks_to_angle(present) + STEPS_DEG[key])
        target = round(servo.angle_to_ticks(angle))
        target = min(max(target, model.min_position_ticks), model.max_position_ticks)
        now = self.control.move(servo.id, target, bus=bus)
        return f"{self.selected}: {servo.ticks_to_angle(now):+.1f} deg ({now} ticks)"

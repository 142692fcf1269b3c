"""The figure's skeleton for the stage: where each joint sits, posed by servo angles.

A profile's joints form a tree (`JointSpec.parent`; by default each joint hangs
from the one before it in the file, the first from the base). A joint sits at
`offset` in its parent's turned frame, and turns by its chain's rotation
(`driver.kinematics`: axes "zy" is R_z(θ1) · R_y(θ2), intrinsic). A joint
nothing hangs from draws a link to its `tip`. Without geometry the defaults
stack the joints `DEFAULT_OFFSET` apart, so a new profile still draws a figure
whose joints turn the right way, just not at the right places.

Forward kinematics here is a few 3×3 products per joint: a viewer's job, done in
the stage's own process at frame rate, never in the live loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from driver.profile import BASE

if TYPE_CHECKING:
    from driver.profile import Profile

#: Where a joint without `offset` sits in its parent's frame (metres): straight up.
DEFAULT_OFFSET = (0.0, 0.0, 0.08)
#: Where the link of a joint nothing hangs from ends, without `tip`.
DEFAULT_TIP = (0.0, 0.0, 0.05)
_UNIT = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]),
         "z": np.array([0.0, 0.0, 1.0])}


def axis_rotation(axis: str, angle_deg: float) -> np.ndarray:
    """The rotation (3, 3) by `angle_deg` about unit axis `axis` ("x", "y" or "z")."""
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    if axis == "x":
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if axis == "y":
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Pose:
    """The figure at one set of servo angles, joints in `Figure.joints` order."""

    positions: np.ndarray  # (J, 3) each joint's origin
    frames: np.ndarray  # (J, 3, 3) each joint's frame after its own rotation
    tips: np.ndarray  # (J, 3) each link's far end (a child's origin, or the tip)
    # (S, 2, 3) one short segment per servo along the axis it turns about, at its joint
    servo_axes: np.ndarray

    def links(self, parents: tuple[int, ...]) -> np.ndarray:
        """(K, 2, 3) the segments to draw: base/parent → joint, joint → tip. A segment of
        no length is kept (a node's point count stays the same from frame to frame)."""
        segments = []
        for j, p in enumerate(parents):
            if p < 0:  # from the base: up its axis, then across (a spine and a shoulder)
                riser = np.array([0.0, 0.0, self.positions[j][2]])
                segments += [(np.zeros(3), riser), (riser, self.positions[j])]
            else:
                segments.append((self.positions[p], self.positions[j]))
        segments += [(self.positions[j], self.tips[j]) for j in range(len(parents))]
        return np.array(segments).reshape(-1, 2, 3)


class Figure:
    """A profile's skeleton. `pose(angles_deg)` takes servo angles by servo name."""

    def __init__(self, profile: Profile, axis_length: float = 0.03):
        specs = list(profile.joints)
        names = [j.name for j in specs]
        parent_name = {j.name: (j.parent if j.parent is not None
                                else (names[i - 1] if i else BASE))
                       for i, j in enumerate(specs)}
        # Parents before children (the profile checked there is no loop).
        order: list[str] = []
        while len(order) < len(specs):
            for j in specs:
                p = parent_name[j.name]
                if j.name not in order and (p == BASE or p in order):
                    order.append(j.name)
        self.joints = tuple(order)
        self.specs = tuple(profile.joint(n) for n in order)
        self.parents = tuple(-1 if parent_name[n] == BASE else order.index(parent_name[n])
                             for n in order)
        carries = {p for p in self.parents if p >= 0}
        self.offsets = np.array([s.offset if s.offset is not None else DEFAULT_OFFSET
                                 for s in self.specs], dtype=float)
        self.tip_offsets = np.array([
            s.tip if s.tip is not None else ((0.0, 0.0, 0.0) if j in carries else DEFAULT_TIP)
            for j, s in enumerate(self.specs)], dtype=float)
        self.servos = tuple(s for spec in self.specs for s in spec.servos)
        self.axis_length = axis_length

    def pose(self, angles_deg) -> Pose:
        """The figure with its servos at `angles_deg` ({servo name: degrees}); a servo
        missing (or None, or NaN: not read yet) counts as at 0°."""
        n = len(self.specs)
        positions, frames = np.zeros((n, 3)), np.zeros((n, 3, 3))
        tips, axes = np.zeros((n, 3)), []
        for j, spec in enumerate(self.specs):
            p = self.parents[j]
            base_r = np.eye(3) if p < 0 else frames[p]
            positions[j] = (np.zeros(3) if p < 0 else positions[p]) + base_r @ self.offsets[j]
            r = base_r
            for letter, servo in zip(spec.axes, spec.servos, strict=True):
                direction = r @ _UNIT[letter]
                axes.append((positions[j] - 0.5 * self.axis_length * direction,
                             positions[j] + 0.5 * self.axis_length * direction))
                angle = angles_deg.get(servo)
                r = r @ axis_rotation(letter, 0.0 if angle is None or angle != angle else angle)
            frames[j] = r
            tips[j] = positions[j] + r @ self.tip_offsets[j]
        return Pose(positions, frames, tips, np.array(axes).reshape(-1, 2, 3))

    def size(self) -> float:
        """The figure's reach at rest (metres), to scale the scene around it."""
        rest = self.pose({})
        points = np.vstack([rest.positions, rest.tips, np.zeros((1, 3))])
        return float(np.max(np.linalg.norm(points, axis=1))) or 0.1

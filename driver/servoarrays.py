"""A profile's servos as arrays (`driver.profile.Profile.servo_arrays`): their limits and
tick conversions, read-only, in profile servo order, for the tick math and the safety
checks. Its own module so that reading a profile does not import numpy."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class ServoArrays:
    """Every servo's `ServoSpec` figures as read-only arrays in profile servo order,
    built once (`Profile.servo_arrays`) for the tick math and the safety checks."""

    names: tuple[str, ...]
    zero_ticks: np.ndarray  # (N,) float
    direction: np.ndarray  # (N,) +1 / -1
    ticks_per_deg: np.ndarray  # (N,) unsigned: a distance in ticks per degree
    min_deg: np.ndarray
    max_deg: np.ndarray
    low_ticks: np.ndarray  # (N,) int: `ServoSpec.tick_limits`
    high_ticks: np.ndarray
    max_speed_dps: np.ndarray

    @classmethod
    def of(cls, servos) -> ServoArrays:
        def frozen(values, dtype=float):
            a = np.array(values, dtype=dtype).reshape(len(servos))
            a.flags.writeable = False
            return a

        lows, highs = zip(*(s.tick_limits for s in servos), strict=True) if servos else ((), ())
        return cls(
            names=tuple(s.name for s in servos),
            zero_ticks=frozen([s.zero_ticks for s in servos]),
            direction=frozen([s.direction for s in servos]),
            ticks_per_deg=frozen([s.ticks_per_deg for s in servos]),
            min_deg=frozen([s.min_deg for s in servos]),
            max_deg=frozen([s.max_deg for s in servos]),
            low_ticks=frozen(lows, np.int64),
            high_ticks=frozen(highs, np.int64),
            max_speed_dps=frozen([s.max_speed_dps for s in servos]),
        )

    @property
    def conversion(self) -> np.ndarray:
        """(2, N): zero ticks and signed ticks per degree, ticks = [0] + [1] · angle."""
        return np.stack([self.zero_ticks, self.direction * self.ticks_per_deg])

    def angles_to_ticks(self, angles_deg) -> np.ndarray:
        """`ServoSpec.angle_to_ticks` of every servo (to rounding)."""
        return self.zero_ticks + self.direction * self.ticks_per_deg * np.asarray(
            angles_deg, dtype=float)

    def ticks_to_angles(self, ticks) -> np.ndarray:
        """`ServoSpec.ticks_to_angle` of every servo (to rounding)."""
        return (np.asarray(ticks, dtype=float) - self.zero_ticks) / (
            self.direction * self.ticks_per_deg)

"""``figure8``: a smooth, deterministic 3D figure-eight inside the cursor box, for runs
with no performer (demos, benchmarks, tests)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from driver.input import mapping
from driver.input.base import PathSource
from driver.input.config import InputConfig

SPEC = "figure8"


def make(arg: str, config: InputConfig, clock: Callable[[], float], backend) -> PathSource:
    settings = config.settings_for("script")
    return PathSource(settings, clock, figure8_path(settings), "figure8",
                      "built-in figure-eight", None, buttons=False)


def figure8_path(settings: mapping.MapSettings, period_s: float = 8.0):
    """x = sin ωt, y = sin 2ωt, z = -cos 2ωt / 2, scaled into the box: smooth and periodic."""
    center = (settings.lo + settings.hi) / 2.0
    amp = 0.8 * settings.half_box
    omega = 2.0 * math.pi / period_s

    def at(t_s: float) -> tuple[np.ndarray, int]:
        a = omega * t_s
        return center + amp * np.array([math.sin(a), math.sin(2 * a), -0.5 * math.cos(2 * a)]), 0

    return at

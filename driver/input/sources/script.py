"""``script:FILE``: a cursor path from CSV or JSON Lines (``t, x, y, z, buttons``),
linear in time between samples; its buttons still fire their actions."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from driver.errors import InputError
from driver.input.base import PathSource
from driver.input.config import InputConfig

SPEC = "script:FILE"


def make(arg: str, config: InputConfig, clock: Callable[[], float], backend) -> PathSource:
    t, xyz, buttons = load_script(arg)
    return PathSource(config.settings_for("script"), clock, script_path(t, xyz, buttons),
                      "script", f"script {arg}", float(t[-1]))


def load_script(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A cursor script → (t (n,), xyz (n,3), buttons (n,)); errors name the file and line.

    CSV: a header naming t, x, y, z and optionally buttons, then one row per
    sample; JSON Lines: one object per line with those keys. Lines starting
    with ``#`` and blank lines are skipped. Times must increase.
    """
    from spatialkey.files import parse_json

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the cursor script ({exc.strerror})") from exc
    rows: list[tuple[int, dict]] = []
    lines = [(n, s.strip()) for n, s in enumerate(text.splitlines(), 1)]
    lines = [(n, s) for n, s in lines if s and not s.startswith("#")]
    if not lines:
        raise InputError(f"{path}: the cursor script has no samples; add lines of t, x, y, z")
    if lines[0][1].startswith("{"):
        for n, s in lines:
            try:
                row = parse_json(s)
            except json.JSONDecodeError as exc:
                raise InputError(f"{path} line {n}: not valid JSON ({exc.msg})") from exc
            if not isinstance(row, dict):
                raise InputError(f"{path} line {n}: expected an object with t, x, y, z")
            rows.append((n, row))
    else:
        header = [h.strip() for h in lines[0][1].split(",")]
        missing = [k for k in ("t", "x", "y", "z") if k not in header]
        if missing:
            raise InputError(f"{path} line {lines[0][0]}: the CSV header must name t, x, y, z "
                             f"(and optionally buttons); missing {', '.join(missing)}")
        for n, s in lines[1:]:
            cells = [c.strip() for c in s.split(",")]
            if len(cells) != len(header):
                raise InputError(f"{path} line {n}: {len(cells)} values, the header has "
                                 f"{len(header)}")
            rows.append((n, dict(zip(header, cells, strict=True))))
        if not rows:
            raise InputError(f"{path}: the cursor script has a header but no samples; add "
                             f"lines of {', '.join(header)} after it")
    t: list[float] = []
    xyz: list[list[float]] = []
    buttons: list[int] = []
    for n, row in rows:
        try:
            values = [float(row[k]) for k in ("t", "x", "y", "z")]
            pressed = int(row.get("buttons", 0) or 0)
        except KeyError as exc:
            raise InputError(f"{path} line {n}: missing {exc.args[0]!r}") from exc
        except (TypeError, ValueError) as exc:
            raise InputError(f"{path} line {n}: t, x, y, z must be numbers and buttons an "
                             f"integer bitmask ({exc})") from exc
        if not all(math.isfinite(v) for v in values) or pressed < 0:
            raise InputError(f"{path} line {n}: values must be finite, buttons >= 0")
        if t and values[0] <= t[-1]:
            raise InputError(f"{path} line {n}: t = {values[0]:g} does not increase "
                             f"(previous {t[-1]:g})")
        t.append(values[0])
        xyz.append(values[1:])
        buttons.append(pressed)
    return np.array(t), np.array(xyz), np.array(buttons, dtype=np.int64)


def script_path(t: np.ndarray, xyz: np.ndarray, buttons: np.ndarray):
    """Linear in time between samples, held before the first and after the last; buttons step.

    O(log n) a call: one binary search, then the two samples around ``t_s`` (np.interp
    per axis would copy each strided column of the whole path every call). The
    arithmetic is np.interp's, so the cursor is the same to the bit."""
    t = np.ascontiguousarray(t, dtype=float)
    xyz = np.ascontiguousarray(xyz, dtype=float)
    buttons = np.asarray(buttons)
    last = len(t) - 1

    def at(t_s: float) -> tuple[np.ndarray, int]:
        index = int(np.searchsorted(t, t_s, side="right")) - 1  # t[index] <= t_s
        if index < 0:
            return xyz[0].copy(), 0
        if index >= last:
            return xyz[last].copy(), int(buttons[last])
        t0, before, after = t[index], xyz[index], xyz[index + 1]
        slope = (after - before) / (t[index + 1] - t0)
        return slope * (t_s - t0) + before, int(buttons[index])

    return at

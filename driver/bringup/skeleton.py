"""`skeleton`: a rig profile's text from a scan: one bus, every servo found with its id
and model, one placeholder joint per servo, ready for `spatialkey calibrate`.

The text is written out by hand (not through tomlkit) so it carries comments saying
what to edit. It is checked with `load_profile` before it is written."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from driver.bringup.scan import Found
from driver.errors import ProfileError
from driver.protocols import MODELS
from spatialkey.files import atomic_write_text, check_output

PLACEHOLDER_LIMIT_DEG = 90.0


def skeleton(found: list[Found], port: str, name: str) -> str:
    """The profile text for the servos `found` on `port` (one protocol, one rate)."""
    if not found:
        raise ProfileError(f"no servo answered on {port}; power the servos and check the cable "
                           "(`spatialkey scan` shows what answers), then try again")
    rates = sorted({(f.protocol, f.baud) for f in found})
    if len(rates) > 1:
        listed = "; ".join(f"{p} at {b} baud: ids "
                           + ", ".join(str(f.id) for f in found if (f.protocol, f.baud) == (p, b))
                           for p, b in rates)
        raise ProfileError(f"the servos on {port} do not share one protocol and baud rate "
                           f"({listed}); one adapter is one bus: give them one rate with "
                           "`spatialkey setup`, or scan with --protocol/--baud for one group")
    unknown = [f for f in found if f.model not in MODELS]
    if unknown:
        raise ProfileError(
            f"{port}: servo(s) of models spatialkey does not know: "
            + ", ".join(f"id {f.id} ({f.model}{': ' + f.note if f.note else ''})"
                        for f in unknown)
            + f"; known models: {', '.join(sorted(MODELS))}")
    protocol, baud = rates[0]
    lines = [
        f"# TickMath profile skeleton written by `spatialkey profile new` from a scan of {port}.",
        "# Rename the servos and joints, give each joint its axes (a chain such as \"zy\"),",
        "# then run `spatialkey calibrate` on this file: it measures zero, direction and the",
        "# limits by hand and writes them here.",
        f'name = "{name}"',
        "",
        "[safety]",
        'on_fault = "hold"',
        'on_exit = "torque_off"',
        "stall_timeout_ms = 250",
        "",
        "[buses.bus]",
        f'protocol = "{protocol}"',
        f'port = "{port}"',
        f"baudrate = {baud}",
        "",
    ]
    for f in sorted(found, key=lambda f: f.id):
        model = MODELS[f.model]
        zero = (model.min_position_ticks + model.max_position_ticks + 1) // 2
        speed = round(min(120.0, model.no_load_speed_dps / 2))
        lines += [
            f"[servos.servo_{f.id}]  # firmware {f.firmware}; mode {f.operating_mode_name or '?'}",
            'bus = "bus"',
            f"id = {f.id}",
            f'model = "{f.model}"',
            f"zero = {zero}              # placeholder: `spatialkey calibrate` measures it",
            "direction = 1",
            f"min_deg = {-PLACEHOLDER_LIMIT_DEG}",
            f"max_deg = {PLACEHOLDER_LIMIT_DEG}",
            f"max_speed_dps = {speed:.1f}",
        ]
        # What the servo holds already: the connect check refuses a servo that differs.
        if f.homing_offset:
            lines.append(f"homing_offset = {f.homing_offset}  # as the servo holds it")
        if f.drive_mode is not None and f.drive_mode & 1:
            lines.append("drive_reverse = true  # the servo's Drive Mode reverse bit is set")
        lines.append("")
    for f in sorted(found, key=lambda f: f.id):
        lines += [
            f"[joints.joint_{f.id}]",
            'axes = "z"               # placeholder: the axis this servo turns the joint about',
            f'servos = ["servo_{f.id}"]',
            "",
        ]
    return "\n".join(lines)


def write_skeleton(text: str, out: str | Path, *, force: bool = False) -> None:
    from driver.profile import load_profile

    out = Path(out)
    check_output(out, force=force)
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        raise ProfileError(f"the folder {folder} does not exist; create it or choose another",
                           path=str(out))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{out.name}.", suffix=".check.toml")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        load_profile(tmp)
    finally:
        os.unlink(tmp)
    atomic_write_text(out, text, replace=force)

"""``spatialkey calibrate PROFILE [SERVO ...]``: measure each servo's zero, direction and
limits by moving the figure by hand, and write them into the profile."""

from __future__ import annotations

import contextlib
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from driver.profile import Profile


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate", help="measure zero, direction and limits by hand; write them into the profile",
        description="Torque goes off on the servos calibrated. Step 1: move every joint through "
                    "its whole range by hand (a live table shows each servo's angle and the "
                    "range seen); step 2: hold the rest pose; step 3: move each joint in its "
                    "positive direction. zero, direction, min_deg and max_deg (2 degrees inside "
                    "the range seen) are written into the profile: only those keys change, the "
                    "diff is shown first. From a script, each stdin line is a confirmation (an "
                    "empty line) or keys.")
    p.add_argument("profile", metavar="PROFILE", help="rig profile (TOML) to update")
    p.add_argument("servos", nargs="*", metavar="SERVO",
                   help="servos (or joints) to calibrate (default: all); the others are untouched")
    p.add_argument("--sim", action="store_true",
                   help="on the simulator: the keys [ ] , . < > move its servos by hand")
    p.add_argument("--control", metavar="SOCKET",
                   help="with --sim: the simulator's control socket path (default: a temporary one)")
    p.add_argument("--port", metavar="[BUS=]PORT", action="append", default=[],
                   help="use this port for the bus (e.g. `spatialkey sim serve`'s); repeatable")
    p.add_argument("--no-direction", action="store_false", dest="direction",
                   help="keep each servo's direction; skip the positive-direction step")
    p.add_argument("--yes", "-y", action="store_true", help="write without asking")
    p.add_argument("--dry-run", action="store_true", dest="dry_run",
                   help="show the diff, write nothing")
    p.set_defaults(func=_run)


def servo_names(profile: Profile, wanted) -> list[str]:
    """Servo names for `wanted` servo or joint names (default every servo), profile order."""
    if not wanted:
        return [s.name for s in profile.servos]
    names: list[str] = []
    joints = {j.name: j for j in profile.joints}
    for w in wanted:
        picked = list(joints[w].servos) if w in joints else [profile.servo(w).name]
        names += [n for n in picked if n not in names]
    return [s.name for s in profile.servos if s.name in names]


def port_overrides(profile: Profile, specs) -> dict[str, str]:
    ports = {}
    for spec in specs:
        bus, sep, port = spec.rpartition("=")
        if not sep:
            if len(profile.buses) != 1:
                raise ValueError(f"--port {spec!r}: the profile has buses "
                                 f"{', '.join(b.name for b in profile.buses)}; give BUS=PORT")
            bus = profile.buses[0].name
        profile.bus(bus)
        ports[bus] = port
    return ports


def _run(args) -> int:
    from driver.bringup.calibrate import CalibrationError, run_calibration
    from driver.bringup.edit import ProfileEdit
    from driver.bringup.ui import open_keys
    from driver.cli._edits import apply_edit
    from driver.profile import load_profile

    profile = load_profile(args.profile)
    names = servo_names(profile, args.servos)
    if args.control and not args.sim:
        raise ValueError("--control is for --sim (the simulator's control socket)")
    edit = ProfileEdit(profile.path)  # a file tomlkit cannot read fails before any bus opens
    keys = open_keys()
    try:
        with contextlib.ExitStack() as stack:
            rig_profile, bus, poser = _connect(stack, profile, args, names)
            try:
                results = run_calibration(rig_profile, bus, names, keys, sys.stdout,
                                          ask_direction=args.direction, poser=poser)
            except CalibrationError as exc:
                print(f"spatialkey calibrate: {exc}", file=sys.stderr)
                return 1
            print(f"torque stays off on {', '.join(names)} (hold the figure)")
    finally:
        keys.close()
    for r in results:
        print(f"{r.servo}: zero {r.zero}, direction {r.direction:+d}, {r.min_deg:g}..{r.max_deg:g} "
              f"deg (range seen {r.seen_ticks[0]}..{r.seen_ticks[1]} ticks)")
        edit.set_servo(r.servo, zero=r.zero, direction=r.direction, min_deg=r.min_deg,
                       max_deg=r.max_deg)
    return apply_edit(edit, yes=args.yes, dry_run=args.dry_run)


def _connect(stack, profile: Profile, args, names):
    from driver.bus import RigBus

    overrides = port_overrides(profile, args.port)
    poser = None
    if args.sim:
        from driver.bringup.posing import Poser
        from driver.simcontrol import SimControl
        from driver.simlaunch import simulated_ports

        control = args.control or str(Path(stack.enter_context(
            tempfile.TemporaryDirectory(prefix="spatialkey-"))) / "sim.sock")
        profile = stack.enter_context(simulated_ports(profile, control=control))
        poser = Poser(stack.enter_context(SimControl(control)), profile, names)
        print(f"simulator control socket: {control}", flush=True)
    elif overrides:
        profile = profile.with_ports(overrides)
    bus = stack.enter_context(RigBus(profile))
    return profile, bus, poser

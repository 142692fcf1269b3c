"""``spatialkey profile PROFILE``: check a rig profile and show what it means in
ticks: per servo its bus, id, model, zero, limits in degrees and in ticks, and
speed; per joint its chain. A profile with a mistake prints the error (file, key,
what to do) and exits 1, so it can be run after every edit, before any hardware.

``spatialkey profile new PORT OUT.toml``: a profile skeleton from a scan of PORT
(driver.bringup.skeleton), ready for `spatialkey calibrate`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from driver.cli.scan import PROTOCOL_CHOICES

if TYPE_CHECKING:
    from driver.profile import Profile


def register(sub) -> None:
    p = sub.add_parser(
        "profile", help="check a rig profile and show its servos in ticks; `new`: one from a scan",
        usage="%(prog)s [-h] [--json] PROFILE\n       %(prog)s new PORT OUT.toml "
              "[--protocol P] [--baud B] [--name NAME] [--force]",
        description="Check PROFILE and show its servos in ticks. `profile new PORT OUT.toml` "
                    "scans PORT and writes a profile skeleton (a bus, every servo found with "
                    "its id and model, a placeholder joint per servo) for `spatialkey calibrate`.")
    p.add_argument("profile", metavar="PROFILE", help="rig profile (TOML), or `new`")
    p.add_argument("new_args", nargs="*", metavar="PORT OUT.toml", help=argparse.SUPPRESS)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--protocol", choices=PROTOCOL_CHOICES, action="append",
                   help="new: scan only this protocol")
    p.add_argument("--baud", type=int, action="append", metavar="B",
                   help="new: scan only this baud rate")
    p.add_argument("--name", help="new: the rig's name (default: OUT's file name)")
    p.add_argument("--force", action="store_true", help="new: replace OUT.toml if it exists")
    p.set_defaults(func=_run)


def summary(profile: Profile) -> dict:
    return {
        "name": profile.name,
        "buses": [{"name": b.name, "protocol": b.protocol, "port": b.port,
                   "baudrate": b.baudrate} for b in profile.buses],
        "servos": [{"name": s.name, "bus": s.bus, "id": s.id, "model": s.model,
                    "zero_ticks": s.zero_ticks, "direction": s.direction,
                    "min_deg": s.min_deg, "max_deg": s.max_deg, "tick_limits": list(s.tick_limits),
                    "max_speed_dps": s.max_speed_dps} for s in profile.servos],
        "joints": [{"name": j.name, "axes": j.axes, "servos": list(j.servos), "space": j.space}
                   for j in profile.joints],
        "safety": {"on_fault": profile.safety.on_fault, "on_exit": profile.safety.on_exit,
                   "on_event": dict(profile.safety.on_event),
                   "stall_timeout_ms": profile.safety.stall_timeout_s * 1000.0,
                   "limit_margin_deg": profile.safety.limit_margin_deg,
                   "tracking_error_deg": profile.safety.tracking_error_deg,
                   "tracking_timeout_ms": profile.safety.tracking_timeout_s * 1000.0},
    }


def render(profile: Profile) -> str:
    lines = [f"{profile.name} ({profile.path}): ok"]
    for b in profile.buses:
        lines.append(f"bus {b.name}: {b.protocol} at {b.baudrate} baud on {b.port}")
        for s in profile.servos_on(b.name):
            low, high = s.tick_limits
            lines.append(f"  id {s.id:>3} {s.name:<20} {s.model:<11} zero {s.zero_ticks:>4} "
                         f"dir {s.direction:+d}  {s.min_deg:>7.1f}..{s.max_deg:<6.1f} deg = "
                         f"ticks {low:>4}..{high:<4}  {s.max_speed_dps:g} dps")
    for j in profile.joints:
        lines.append(f"joint {j.name}: axes {j.axes!r} ({', '.join(j.servos)}), {j.space} space")
    if profile.root is not None:
        r = profile.root
        lines.append(f"root: axes {r.axes!r} ({', '.join(r.servos)}), "
                     f"{', '.join(f'{d:g}' for d in r.deg_per_unit)} deg per unit")
    p = profile.safety
    events = "".join(f", on {e} {a}" for e, a in p.on_event.items())
    lines.append(f"safety: on_fault {p.on_fault}{events}, on_exit {p.on_exit}, "
                 f"stall after {p.stall_timeout_s * 1000:g} ms; stop a servo read "
                 f"{p.limit_margin_deg:g} deg outside its limits, or over "
                 f"{p.tracking_error_deg:g} deg off its goal for {p.tracking_timeout_s * 1000:g} ms")
    return "\n".join(lines)


def _run(args) -> int:
    if args.profile == "new" and (args.new_args or not Path("new").exists()):
        return _new(args)
    if args.new_args:
        raise ValueError(f"unexpected arguments {' '.join(args.new_args)}; to write a skeleton: "
                         "spatialkey profile new PORT OUT.toml")
    from driver.profile import load_profile

    profile = load_profile(args.profile)
    print(json.dumps(summary(profile), indent=2) if args.json else render(profile))
    return 0


def _new(args) -> int:
    from driver.bringup.scan import estimate_s, scan
    from driver.bringup.skeleton import skeleton, write_skeleton
    from spatialkey.files import check_output

    if len(args.new_args) != 2:
        raise ValueError("usage: spatialkey profile new PORT OUT.toml (the port to scan, the "
                         "profile to write)")
    port, out = args.new_args
    check_output(out, force=args.force)  # before the scan's seconds, not after
    print(f"spatialkey profile new: searching {port} takes about "
          f"{estimate_s([port], args.protocol, args.baud):.0f} s (more for each servo found; "
          "--protocol and --baud narrow it)", file=sys.stderr, flush=True)
    report = scan([port], args.protocol, args.baud)
    name = args.name or Path(out).stem
    text = skeleton(report.found, port, name)
    write_skeleton(text, out, force=args.force)
    print(f"wrote {out}: {len(report.found)} servo(s) on {port} (scan took "
          f"{report.elapsed_s:.1f} s); rename its servos and joints, set each joint's axes, "
          f"then `spatialkey calibrate {out}`")
    return 0

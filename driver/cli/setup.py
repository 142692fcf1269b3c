"""``spatialkey setup PORT --id N`` / ``spatialkey setup PROFILE``: give servos their ids
and baud rates, one servo on the line at a time."""

from __future__ import annotations

import sys
from pathlib import Path

from driver.cli.scan import PROTOCOL_CHOICES


def register(sub) -> None:
    p = sub.add_parser(
        "setup", help="set the id and baud rate of the one servo on a port (or walk a profile)",
        description="With exactly one servo connected to PORT, set its id (and baud rate) and "
                    "check it answers at the new ones; more than one servo answering, or none, "
                    "is an error and nothing is written. With a PROFILE (a .toml file), walk "
                    "through its servos one by one, asking you to connect each alone.")
    p.add_argument("target", metavar="PORT|PROFILE",
                   help="serial port of the one servo, or a rig profile (TOML)")
    p.add_argument("--id", type=int, metavar="N", help="new id (with a PORT)")
    p.add_argument("--baud", type=int, metavar="B",
                   help="new baud rate (default: keep the servo's; with a PROFILE, its bus's)")
    p.add_argument("--protocol", choices=PROTOCOL_CHOICES,
                   help="look only for servos of this protocol")
    p.add_argument("--from-baud", type=int, metavar="B", dest="from_baud",
                   help="look only at this baud rate (default: the factory rate first, then all)")
    p.add_argument("--port", metavar="PORT",
                   help="with a PROFILE: the port to use for every bus (default: each bus's port)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    if args.target.endswith(".toml") or Path(args.target).is_file():
        return _walk_profile(args)
    if args.id is None:
        raise ValueError("give the new id with --id N (or a PROFILE to walk through its servos)")
    from driver.bringup.setup import setup_servo

    try:
        result = setup_servo(args.target, args.id, args.baud, protocol=args.protocol,
                             baud=args.from_baud, progress=_progress())
    finally:
        _clear_progress()  # an error is printed on a line of its own
    b, a = result.before, result.after
    print(f"{a.model} ({a.protocol}): id {b.id} -> {a.id}, {b.baud} -> {a.baud} baud; "
          f"it answers at the new ones")
    print("next: unplug it (or leave it daisy-chained only once every servo has its own id), "
          "connect the next servo alone, and run setup again with its id")
    return 0


def _walk_profile(args) -> int:
    from driver.bringup.setup import SetupError, setup_servo
    from driver.profile import load_profile

    if args.id is not None:
        raise ValueError("--id is for a PORT; a PROFILE gives each servo its id")
    profile = load_profile(args.target)
    servos = list(profile.servos)
    print(f"{profile.name}: {len(servos)} servo(s) to set up, one at a time. For each, connect "
          "only that servo to the adapter (power it), press Enter; s Enter skips it, q Enter "
          "stops.", flush=True)
    done = 0
    for n, servo in enumerate(servos, 1):
        bus = profile.bus(servo.bus)
        port = args.port or bus.port
        baud = args.baud or bus.baudrate
        print(f"[{n}/{len(servos)}] connect only `{servo.name}` ({servo.model}, to become id "
              f"{servo.id} at {baud} baud on bus {bus.name}, port {port}) now, press Enter",
              flush=True)
        while True:
            answer = sys.stdin.readline()
            if not answer or answer.strip().lower() == "q":
                print(f"stopped; {done} of {len(servos)} set up")
                return 1 if not answer else 0
            if answer.strip().lower() == "s":
                print(f"skipped {servo.name}")
                break
            try:
                result = setup_servo(port, servo.id, baud, protocol=bus.protocol,
                                     baud=args.from_baud, model=servo.model, progress=_progress())
            except SetupError as exc:
                _clear_progress()
                print(f"not done: {exc}\nfix that and press Enter to try again (s skips, q "
                      "stops)", flush=True)
                continue
            finally:
                _clear_progress()  # whatever ends the search, the next line starts clean
            print(f"{servo.name}: id {result.before.id} -> {servo.id}, {result.before.baud} -> "
                  f"{baud} baud; ok", flush=True)
            done += 1
            break
    print(f"all {done} servo(s) set up; now daisy-chain them all and check with "
          f"`spatialkey scan`, then `spatialkey calibrate {args.target}`")
    return 0


def _progress():
    if not sys.stderr.isatty():
        return None
    return lambda text: print(f"\rlooking for the servo: {text} ...\033[K", end="",
                              file=sys.stderr, flush=True)


def _clear_progress() -> None:
    if sys.stderr.isatty():
        print("\r\033[K", end="", file=sys.stderr, flush=True)

"""``spatialkey scan [PORT]``: every servo on a port (or on every serial adapter), across
the four protocols (Dynamixel 2.0 and 1.0, Feetech STS and SCS) and their usual baud rates,
with what each says about itself."""

from __future__ import annotations

import json
import sys

from driver.protocols import PROTOCOLS

# Every protocol bring-up searches (pure data: --help stays quick).
PROTOCOL_CHOICES = tuple(PROTOCOLS)


def register(sub) -> None:
    p = sub.add_parser(
        "scan", help="find every servo on a port: id, model, firmware, baud, protocol, limits",
        description="Search PORT (default: every serial adapter found) for Dynamixel 2.0 "
                    "servos (broadcast ping at 57600, 1M, 115200, 2M, 3M, 4M and 9600 baud), "
                    "Dynamixel Protocol 1.0 servos (AX, MX: each id pinged at 1M, 57600, "
                    "115200, 3M and 2.5M (the MX only), 500k, 19200 and 9600 baud), and Feetech STS and SCS servos (each "
                    "id pinged at 1M, 500k, 250k, 128k, 115200, 57600 and 38400 baud). Rates "
                    "the vendor SDK cannot drive are listed as skipped. Nothing is written to "
                    "the servos.")
    p.add_argument("port", nargs="?", metavar="PORT", help="serial port (default: all)")
    p.add_argument("--protocol", choices=PROTOCOL_CHOICES, action="append",
                   help="search only this protocol (repeat for more)")
    p.add_argument("--baud", type=int, action="append", metavar="B",
                   help="search only this baud rate (repeat for more)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON list of servos (protocol, baud, id, model, firmware, ...)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from driver.bringup.scan import estimate_s, render, scan, serial_ports
    from driver.errors import PortError

    if args.port:
        ports = [args.port]
    else:
        ports, others = serial_ports()
        if others:
            print(f"spatialkey scan: not searching {', '.join(others)} (no USB serial adapter; "
                  "a servo adapter is one): name a port to search it", file=sys.stderr)
    if not ports:
        raise PortError("no USB serial adapter found; plug in the servos' USB adapter (U2D2, "
                        "URT-1, Waveshare board ...) and give its port, e.g. "
                        "`spatialkey scan /dev/ttyUSB0`, or scan `spatialkey sim serve`'s port")
    if not args.json:
        print(f"spatialkey scan: searching {', '.join(ports)} takes about "
              f"{estimate_s(ports, args.protocol, args.baud):.0f} s (more for each servo "
              "found; Ctrl-C stops)", file=sys.stderr, flush=True)
    progress = None if args.json or not sys.stderr.isatty() else (
        lambda text: print(f"\rscanning {text} ...\033[K", end="", file=sys.stderr, flush=True))
    report = scan(ports, args.protocol, args.baud, progress=progress)
    if progress:
        print("\r\033[K", end="", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps([f.as_json() for f in report.found], indent=2))
    else:
        print(render(report))
    if not report.found and report.shared_factory_id:
        print("spatialkey scan: servos answered, but several share one id, so none could be "
              "read; set them up one at a time (see the warning above)", file=sys.stderr)
        return 1
    if not report.found:
        print("spatialkey scan: no servo answered; check that the servos are powered (they need "
              "their own supply: USB does not power them), that the cable is plugged into the "
              "adapter's servo port, and for a Dynamixel adapter that it is set to TTL or RS-485 "
              "as the servos need", file=sys.stderr)
        return 1
    return 0

"""``spatialkey input publish SPEC --figure NAME``: read an input on this host (a 3D mouse,
a joystick, MIDI, OSC, a script) and publish its cursor and actions on Zenoh for a figure
on another (docs/hosts.md)."""

from __future__ import annotations

import sys

from driver.input import kinds


def register(sub) -> None:
    p = sub.add_parser("input", help="publish this host's input for a figure on another host")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    pub = verbs.add_parser(
        "publish", help="publish an input's cursor and actions on Zenoh",
        description="Read an input here and publish its cursor (every poll) and actions "
                    "for the figure NAME: spatialkey/NAME/cursor, action/<name>, estop.")
    pub.add_argument("spec", metavar="SPEC", help=" | ".join(kinds.specs(live_only=False)))
    pub.add_argument("--figure", required=True, metavar="NAME",
                     help="the figure's name (its profile's name)")
    pub.add_argument("--layer", metavar="LAYER",
                     help="publish for this layer only (spatialkey/NAME/LAYER/cursor)")
    pub.add_argument("--profile", metavar="PROFILE",
                     help="the figure's profile: its [input] settings and [cursor] box")
    pub.add_argument("--zenoh", nargs="?", const="", default="", metavar="CONFIG",
                     help="a Zenoh JSON5 config (default: this machine only)")
    pub.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                     help="cursor samples a second (default 100)")
    pub.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    pub.add_argument("--estop-all", action="store_true",
                     help="the input's e-stop stops every figure (spatialkey/estop)")
    pub.set_defaults(func=_publish)


def _publish(args) -> int:
    import warnings

    from driver import signals
    from driver.hosts.performer import publish
    from driver.input.config import InputConfig
    from driver.input.sources import open_source
    from driver.zenoh import hosts, wire

    figure = wire.figure_key(args.figure)
    if args.layer is not None:
        wire.figure_key(args.layer)
    for flag, value in (("--rate", args.rate), ("--duration", args.duration)):
        if value is not None and not value > 0:
            raise ValueError(f"{flag} {value:g}: give a positive number")
    config = args.zenoh or None
    for text in hosts.exposure(hosts.load_config(config)):
        warnings.warn(text, stacklevel=1)
    if args.profile:
        from driver.profile import load_profile
        from driver.session import input_config

        input_settings = input_config(load_profile(args.profile))
    else:
        input_settings = InputConfig()
    with hosts.open_host(config) as host, open_source(args.spec, input_settings) as source:
        key = wire.key(figure, *((args.layer,) if args.layer else ()), wire.CURSOR)
        signals.printed(f"spatialkey input: publishing {source.description or source.kind} as "
                        f"{key} at {args.rate:g} Hz on {host.where}; Ctrl-C stops",
                        file=sys.stderr)
        done = publish(source, host, figure, layer=args.layer, rate_hz=args.rate,
                       duration_s=args.duration, estop_all=args.estop_all)
    signals.printed(f"spatialkey input: {done.ended}: {done.samples} cursor sample(s), "
                    f"{done.actions} action(s), {done.estops} e-stop(s) sent", file=sys.stderr)
    return 0

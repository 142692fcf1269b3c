"""``spatialkey status --zenoh``: the figures this host can hear on Zenoh, their states and
their hosts' clock offsets (docs/hosts.md)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("status", help="list the figures heard on Zenoh and their states")
    p.add_argument("--zenoh", nargs="?", const="", default=None, metavar="CONFIG",
                   help="a Zenoh JSON5 config (default: this machine only)")
    p.add_argument("--wait", type=float, default=1.5, metavar="S",
                   help="listen this long (figures publish their status once a second)")
    p.add_argument("--json", action="store_true", help="one JSON object per figure")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import json

    from driver import signals
    from driver.hosts.listing import listen, render
    from driver.zenoh import hosts

    if args.zenoh is None:
        raise ValueError("status: give --zenoh (this machine's figures) or --zenoh CONFIG "
                         "(a network's)")
    if not args.wait > 0:
        raise ValueError(f"--wait {args.wait:g}: give a positive number of seconds")
    with hosts.open_host(args.zenoh or None) as host:
        heard = listen(host, args.wait)
    if args.json:
        for h in heard:
            signals.printed(json.dumps({"figure": h.figure, "offset_s": h.offset_s,
                                        "age_s": h.age_s, **h.status}))
    else:
        signals.printed(render(heard))
    return 0

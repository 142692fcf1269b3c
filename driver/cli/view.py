"""``spatialkey view``: the stage on its own; the cursor is dragged on the page (or any --input)."""

from __future__ import annotations

import contextlib
import sys

from driver import realtime, signals
from driver.stage import view_port


def register(sub) -> None:
    p = sub.add_parser(
        "view", help="open the stage: the figure live in the browser, the cursor dragged there",
        description="Drive the figure from the stage, a live 3D page: drag the handle in a "
                    "layer's cursor space to move its cursor (or give --input). With --sim the "
                    "figure is the simulator's. Prints `view: http://HOST:PORT` when the page "
                    "is up; q or Ctrl-C stops.")
    p.add_argument("profile", metavar="PROFILE", help="rig profile (TOML)")
    p.add_argument("keys", metavar="KEYS", nargs="+", help="keyframe file(s) (JSON), one per layer")
    p.add_argument("--input", metavar="SPEC",
                   help="move the cursor with this input instead of the page (as for perform)")
    p.add_argument("--rate", default="100", metavar="HZ|max", help="loop rate (default 100)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--status", default="off", choices=("auto", "rich", "plain", "off"),
                   help="terminal status as well (default off: the page shows it)")
    p.add_argument("--sim", action="store_true", help="run against the simulator, no hardware")
    realtime.add_argument(p)
    p.add_argument("--view", type=view_port, default=8080, metavar="PORT",
                   help="the stage's port (default 8080)")
    p.add_argument("--view-host", default="127.0.0.1", metavar="HOST",
                   help="where the stage listens (0.0.0.0: the LAN too)")
    p.set_defaults(func=_run)


class PageCursor:
    """An input source whose cursor is the one dragged on the stage, in `layer`'s space
    (before the first drag: the middle of its box)."""

    kind = "page"
    duration_s = None

    def __init__(self, slot, box, layer: int = 0):
        self.slot, self.layer = slot, layer
        self.description = f"the stage's cursor handle of layer {layer}"
        import numpy as np

        self.rest = (np.asarray(box[0]) + np.asarray(box[1])) / 2

    def poll(self, now_s: float):
        from driver.input import InputState

        cursor = self.slot.page_cursor(self.layer)
        return InputState(self.rest.copy() if cursor is None else cursor, 0, ())

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _run(args) -> int:
    from driver.cli.perform import exit_code, parse_rate, phases, summary, with_quit_key
    from driver.live import Layer, LiveLoop, check_timing, make_tick_math
    from driver.panel import StatusPanel
    from driver.profile import load_profile
    from driver.session import connected_rig, layer_name, open_input
    from driver.stage import open_stage
    from driver.stage.process import LoopPublisher
    from driver.status import StatusView
    from spatialkey import KeyframeSet

    rate_hz = parse_rate(args.rate)
    # Said whatever --status is: the page shows the status (the default is off), and the
    # terminal is where the loop's priority, and how to raise it, can be read.
    say = phases("view")
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration {args.duration}: give a positive number")
    profile = load_profile(args.profile)
    check_timing(profile, rate_hz)
    sets = [KeyframeSet.load(k) for k in args.keys]
    make_tick_math(profile, sets, args.keys)
    names: list[str] = []
    for path in args.keys:
        names.append(layer_name(path, names))
    with contextlib.ExitStack() as stack:
        source = stack.enter_context(open_input(args.input, profile, key_sets=sets,
                                                       layers=names)) \
            if args.input else None
        profile, bus = stack.enter_context(connected_rig(profile, sim=args.sim))
        stage = open_stage(profile, list(zip(names, args.keys, strict=True)), args, mode="view",
                           rate_hz=rate_hz)
        stack.callback(stage.close)
        # Each layer its own handle on the page, unless one --input drives them all; the
        # terminal's q quits beside any of them.
        sources = with_quit_key(stack, [
            source or PageCursor(stage.slot, stage.config["boxes"][i], i)
            for i in range(len(names))])
        layers = [Layer(n, s, p, src, args.input or "page")
                  for n, s, p, src in zip(names, sets, args.keys, sources, strict=True)]
        loop = LiveLoop(profile, bus, layers, rate_hz=rate_hz, duration_s=args.duration,
                        observers=[StatusPanel(StatusView(args.status)),
                                   LoopPublisher(stage.slot, profile, stage=stage)],
                        priority=args.priority, announce=lambda text: say(f"loop at {text}"))
        result = loop.run()
    with signals.holding():
        signals.printed(summary(result), file=sys.stderr if args.status == "off" else sys.stdout)
    return exit_code(result)  # as perform's: 0 for q, 128 + a stop signal

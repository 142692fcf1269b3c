"""What ``--zenoh [CONFIG]`` adds to a command's run: the session (warned about when it
listens off loopback unprotected), the e-stops, and the figure's publisher.

`add_arguments(parser)` adds the flags; `hosts_for(args, figure)` opens a `RunHosts`
(None without ``--zenoh``) before the inputs open, so ``--input zenoh`` shares its
session. The command then wraps its layers' sources (`RunHosts.wrap`), adds
`RunHosts.observers` to the loop and gives it `RunHosts.sleep`.
"""

from __future__ import annotations

import time
import warnings
from typing import TYPE_CHECKING

from driver.zenoh import hosts, wire

if TYPE_CHECKING:
    from driver.zenoh.estop import EstopWatch

#: A show's pre-roll: a GO's cue starts on every host this long after it (`driver.hosts.cues`).
PREROLL_S = 0.5


def add_arguments(parser) -> None:
    parser.add_argument(
        "--zenoh", nargs="?", const="", default=None, metavar="CONFIG",
        help="publish this figure on Zenoh and take its e-stops (docs/hosts.md); CONFIG: a "
             "Zenoh JSON5 config, default this machine only (loopback, no multicast)")
    parser.add_argument("--zenoh-rate", type=float, metavar="HZ",
                        help="publish the joints at most HZ times a second (default: every tick)")


def add_show_arguments(parser) -> None:
    """``show``'s flags for a show across hosts (with `driver.hosts.run`'s ``--zenoh``)."""
    parser.add_argument("--follow", action="store_true",
                        help="with --zenoh: take the cues from the show's master on another "
                             "host (the host that runs the show without --follow)")
    parser.add_argument("--preroll", type=float, default=PREROLL_S, metavar="S",
                        help=f"with --zenoh: a GO's cue starts on every host S seconds later "
                             f"(default {PREROLL_S:g})")
    parser.add_argument("--figure", action="append", metavar="NAME",
                        help="run only this figure of the show here (repeat; default all): "
                             "the others run on other hosts")


class RunHosts:
    """A run's Zenoh side, for the figure named `figure`; `close` ends it."""

    def __init__(self, config: str | None, figure: str, *, joints_hz: float | None = None):
        from driver.zenoh.estop import EstopWatch

        self.figure = wire.figure_key(figure)
        self.joints_hz = joints_hz
        for text in hosts.exposure(hosts.load_config(config)):
            warnings.warn(text, stacklevel=2)
        hosts.configure(config)
        self.host = hosts.open_host(config)
        try:
            self.estops = EstopWatch(self.host.session, self.figure)
        except BaseException:
            self.host.release()
            raise
        self._observers: list = []

    def wrap(self, sources: list) -> list:
        return with_estops(self.estops, sources)

    @property
    def sleep(self):
        return self.estops.sleep

    def observers(self) -> list:
        from driver.hosts.publisher import ZenohPublisher

        pub = ZenohPublisher(self.host, self.figure, joints_hz=self.joints_hz)
        self._observers.append(pub)
        return [pub]

    def close(self) -> None:
        for pub in self._observers:
            pub.close()
        self._observers = []
        self.estops.close()
        self.host.release()
        hosts.configure(None)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def hosts_for(stack, args, figure: str) -> RunHosts | None:
    """The run's `RunHosts` if the command was given ``--zenoh`` (closed with `stack`)."""
    if getattr(args, "zenoh", None) is None:
        return None
    rate = getattr(args, "zenoh_rate", None)
    if rate is not None and not rate > 0:
        raise ValueError(f"--zenoh-rate {rate:g}: give a positive number of Hz")
    return stack.enter_context(RunHosts(args.zenoh or None, figure, joints_hz=rate))


def loop_sleep(run_hosts: RunHosts | None):
    """The sleep a loop waits with: cut short by an e-stop when on Zenoh."""
    return time.sleep if run_hosts is None else run_hosts.sleep


def with_estops(watch: EstopWatch, sources: list) -> list:
    """Each source (one wrapper per shared source) with `watch`'s e-stop among its actions."""
    from driver.input.base import WithAction

    wrapped = {id(s): WithAction(s, "estop", watch.event.is_set,
                                 lambda: f"Zenoh {watch.origin}") for s in sources}
    return [wrapped[id(s)] for s in sources]

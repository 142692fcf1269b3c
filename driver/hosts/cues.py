"""A show across hosts: the master's GO starts a cue on every host at one instant.

The host that runs ``show SHOW.toml --zenoh`` is the master: each GO schedules its cue's
take `preroll_s` ahead (`driver.show.run.ShowRunner.preroll_s`, default 0.5 s) and puts
``spatialkey/show/<show>/cue`` (`CueMaster`), ``{"cue": index, "number", "name", "at":
wall clock seconds, "from": zid}``. Every host that runs ``show SHOW.toml --follow
--zenoh`` (its own figures: ``--figure NAME``) starts that cue when the sample comes
(`CueFollower`, an observer of its first figure's loop, taking the samples from a Zenoh
channel without waiting), ramping at once and starting the take at the instant, on its
own clock: the wall time is turned into the loop's monotonic time on arrival. So the
hosts' clocks must agree (PTP or chrony across a network; one machine has one clock).
A cue whose ramp takes longer than the pre-roll starts late on that host.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from driver.hosts.run import PREROLL_S
from driver.observers import LoopObserver, Tick
from driver.zenoh import wire

#: Cue samples a follower takes at most per tick.
MAX_CUES = 16


def cue_key(show: str) -> str:
    return f"{wire.ROOT}/show/{wire.figure_key(show)}/cue"


class CueMaster:
    """Hooks `runner`'s GO: its cues scheduled `preroll_s` ahead and put on Zenoh."""

    def __init__(self, runner, host, *, preroll_s: float = PREROLL_S,
                 wall: Callable[[], float] = time.time,
                 clock: Callable[[], float] = time.monotonic):
        import zenoh

        self.runner, self.host, self.wall, self.clock = runner, host, wall, clock
        self.sent: list[dict] = []
        self._pub = host.session.declare_publisher(
            cue_key(runner.show.name), congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME, express=True)
        runner.preroll_s, runner.on_go = preroll_s, self._announce

    def _announce(self, index: int, at_s: float) -> None:
        cue = self.runner.show.cues[index]
        payload = {"cue": index, "number": cue.number, "name": cue.name,
                   "at": self.wall() + (at_s - self.clock()), "from": self.host.zid}
        self._pub.put(wire.encode(payload))
        self.sent.append(payload)

    def close(self) -> None:
        self.runner.on_go = None
        self._pub.undeclare()


class CueFollower(LoopObserver):
    """Starts the master's cues on `runner` (see the module's docstring); an observer of
    one figure's loop (the first's)."""

    every_tick = True

    def __init__(self, runner, host, *, say: Callable[[str], None] = lambda text: None,
                 wall: Callable[[], float] = time.time,
                 clock: Callable[[], float] = time.monotonic):
        import zenoh

        self.runner, self.host, self.say = runner, host, say
        self.wall, self.clock = wall, clock
        self.started: list[tuple[int, float]] = []  # (cue index, at_s on the loop's clock)
        self.bad = 0
        self._sub = host.session.declare_subscriber(
            cue_key(runner.show.name), zenoh.handlers.FifoChannel(MAX_CUES))

    def on_tick(self, tick: Tick) -> None:
        for _ in range(MAX_CUES):
            sample = self._sub.try_recv()
            if sample is None:
                return
            self._start(sample, tick.now_s)

    def _start(self, sample, now_s: float) -> None:
        cues = self.runner.show.cues
        try:
            got = wire.decode(sample.payload.to_bytes())
            index, at = got["cue"], got["at"]
            if not (isinstance(index, int) and 0 <= index < len(cues)
                    and isinstance(at, int | float) and cues[index].name == got.get("name")):
                raise wire.BadSample("type", f"{str(got)[:80]}")
        except (wire.BadSample, KeyError) as exc:
            self.bad += 1
            if self.bad == 1:
                self.say(f"{sample.key_expr}: dropped a cue this show does not have ({exc}); "
                         "is the master running the same show file?")
            return
        # The master's wall clock instant on the loop's clock (`clock`).
        at_s = self.clock() + (float(at) - self.wall())
        self.started.append((index, at_s))
        self.runner.start_cue(index, now_s, at_s=at_s)

    def close(self) -> None:
        self._sub.undeclare()


def local_plan(plan, names):
    """`plan` with only the figures `names` (None: all), or a ValueError naming them."""
    import dataclasses

    if not names:
        return plan
    known = [f.figure.name for f in plan.figures]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"--figure {unknown[0]}: the show {plan.show.path} has no such "
                         f"figure; it has {', '.join(known)}")
    return dataclasses.replace(plan, figures=tuple(f for f in plan.figures
                                                   if f.figure.name in names))


class ShowHosts:
    """A show's Zenoh side: one `RunHosts` per figure (its publisher and e-stops, one
    session), and the cues' master or follower (`attach`)."""

    def __init__(self, stack, args, figures: list[str]):
        from driver.hosts.run import hosts_for

        if not args.preroll >= 0:
            raise ValueError(f"--preroll {args.preroll:g}: give 0 or more seconds")
        self.args = args
        opened = [hosts_for(stack, args, name) for name in figures]
        self.hosts = [h for h in opened if h is not None]  # all: --zenoh was given
        self.master: CueMaster | None = None
        self.follower: CueFollower | None = None
        stack.callback(self.close)

    def attach(self, runner, say) -> list:
        """Make this host the show's master or a follower; the observers for the first
        figure's loop."""
        host = self.hosts[0].host
        if self.args.follow:
            self.follower = CueFollower(runner, host, say=say)
            return [self.follower]
        self.master = CueMaster(runner, host, preroll_s=self.args.preroll)
        return []

    def wrap(self, k: int, source):
        return self.hosts[k].wrap([source])[0]

    def observers(self, k: int) -> list:
        return self.hosts[k].observers()

    def sleep(self, k: int):
        return self.hosts[k].sleep

    def close(self) -> None:
        for side in (self.master, self.follower):
            if side is not None:
                side.close()
        self.master = self.follower = None


def show_hosts(stack, args, figures: list[str]) -> ShowHosts | None:
    """The show's `ShowHosts` with ``--zenoh``; None without (``--follow`` needs it)."""
    if getattr(args, "zenoh", None) is None:
        if args.follow:
            raise ValueError("--follow takes the cues from a master on Zenoh: give --zenoh "
                             "(this machine) or --zenoh CONFIG")
        return None
    return ShowHosts(stack, args, figures)

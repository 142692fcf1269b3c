"""``spatialkey show``: run a show file's cue list on the figure, from GO (docs/show.md)."""

from __future__ import annotations

import contextlib
import dataclasses
import sys

from driver import realtime
from driver.hosts.run import add_arguments as zenoh_arguments
from driver.hosts.run import add_show_arguments
from driver.input import kinds
from driver.osc_out import add_arguments as osc_out_arguments
from driver.osc_out import watch as osc_out
from driver.stage import add_view_arguments


def control_specs() -> list[str]:
    """The input kinds that can press the show's buttons (not the terminal's own keys, nor
    a path with no buttons)."""
    return [s for s in kinds.specs() if not s.startswith(("keyboard", "figure8", "recording"))]


def register(sub) -> None:
    p = sub.add_parser(
        "show", help="run a show file's cue list from GO: takes, an idle loop, bumpless cues",
        description="Run a show file (TOML, docs/show.md): its cues play takes through the "
                    "current keys, each started by GO (space on the terminal, OSC "
                    "/spatialkey/action/go, a MIDI note bound to go) or after its wait, each "
                    "ramped bumplessly from where the figure is; the idle take loops between "
                    "cues. b goes back a cue, s stops the show (the profile's on_exit), e "
                    "and every input's e-stop stop it (on_fault), q quits. With --check it "
                    "only checks the show and prints its cue list: nothing opens or moves.")
    p.add_argument("show", metavar="SHOW.toml", help="the show file")
    p.add_argument("--check", action="store_true",
                   help="check the show and print each cue's length and its poses (servo "
                        "angles) at its start and end; no bus is opened, nothing moves")
    p.add_argument("--input", action="append", metavar="SPEC", default=[],
                   help=f"an input whose actions (go, back, stop, estop) drive the show "
                        f"(repeat): {' | '.join(control_specs())}; its cursor moves nothing")
    p.add_argument("--record", metavar="OUT.jsonl",
                   help="log what played when (JSON Lines, flushed line by line)")
    p.add_argument("--force", action="store_true", help="let --record replace a file")
    p.add_argument("--status", default="auto", choices=("auto", "rich", "plain", "off"),
                   help="live status display (auto: rich on a terminal, plain lines otherwise)")
    p.add_argument("--timecode", metavar="SPEC",
                   help="chase timecode: ltc[:DEVICE|FILE.wav] (SMPTE LTC, audio) or "
                        "mtc[:PORT|FILE.mid] (MIDI Time Code); cues with a start run at it "
                        "(docs/timecode.md)")
    p.add_argument("--freewheel-frames", type=int, default=10, metavar="N",
                   help="with --timecode: run on over a dropout of up to N frames, then hold "
                        "(default 10)")
    p.add_argument("--sim", action="store_true", help="run against the simulator, no hardware")
    p.add_argument("--audio-device", metavar="NAME|N",
                   help="the sound output for the cues' sounds: a device's name (or part of "
                        "it) or index (default: the system's default output)")
    realtime.add_argument(p)
    zenoh_arguments(p)
    add_show_arguments(p)
    add_view_arguments(p)
    osc_out_arguments(p)
    p.set_defaults(func=_run)


def _run(args) -> int:
    from driver.cli.perform import exit_code, phases, summary
    from driver.live import Layer, LiveLoop
    from driver.panel import StatusPanel
    from driver.session import connected_rig, open_input
    from driver.show import load_show
    from driver.show.plan import check_text, plan_show
    from driver.show.run import ShowKeys, ShowLog, ShowRunner, ShowSource, live_inputs
    from driver.stage import watch
    from driver.status import StatusView
    from spatialkey.files import check_output

    for spec in args.input:
        if spec.partition(":")[0] == "keyboard":
            raise ValueError("--input keyboard: the show reads the terminal's keys itself "
                             "(space GO, b back, s stop, e e-stop, q quit); drop it")
    show = load_show(args.show)
    for cue in show.cues:
        if cue.live is not None and cue.live.input.partition(":")[0] == "keyboard":
            raise ValueError(f"{show.path}, {cue.label}, key 'live.input': the show reads "
                             "the terminal's keys itself (space GO, ...), so the keyboard "
                             "cannot drive a layer here; use another input (midi, osc, "
                             "spacemouse, ...)")
    if args.record:
        check_output(args.record, force=args.force, inputs=[args.show], verb="record")
    plan = plan_show(show)  # every take rendered, every ramp checked: before anything opens
    if args.check:
        print(check_text(plan))
        return 0
    from driver.hosts.cues import local_plan, show_hosts
    from driver.hosts.run import loop_sleep

    plan = local_plan(plan, args.figure)  # the figures of this host
    figures = plan.figures
    say = phases("show", args.status != "off")
    with contextlib.ExitStack() as stack:
        net = show_hosts(stack, args, [f.figure.name for f in figures])  # before the inputs
        first = figures[0]
        controls = [stack.enter_context(open_input(spec, first.profile, key_sets=first.sets,
                                                   layers=first.layer_names))
                    for spec in args.input]
        live = live_inputs(plan, lambda spec, fig, i: stack.enter_context(open_input(
            spec, fig.profile, key_sets=[fig.sets[i]], layers=[fig.layer_names[i]])))

        def note(text: str) -> None:
            print(f"spatialkey show: note: {text}", file=sys.stderr)

        timecode = None
        if args.timecode:  # the cues' clocks on timecode (driver.timecode.show)
            from driver.timecode.show import TimecodeRunner, open_timecode

            timecode = open_timecode(stack, args, plan, note)
        sounds = open_sounds(stack, show, args.audio_device)
        keys = stack.enter_context(ShowKeys())
        log = ShowLog(args.record, plan, replace=args.force) if args.record else None
        if log is not None:
            stack.callback(log.close)
        runner: ShowRunner
        if timecode is not None:
            runner = TimecodeRunner(plan, timecode, log, note, sounds)
        else:
            runner = ShowRunner(plan, log, say=note, sounds=sounds)
        cues = net.attach(runner, runner.say) if net is not None else []
        rigs = [stack.enter_context(connected_rig(f.profile, sim=args.sim, say=say))
                for f in figures]
        legend = ("space GO · b back · s stop · e e-stop · q quit" if keys.active
                  else "GO from the inputs' go action · Ctrl-C stops")
        estops = sorted({c.estop for c in controls if getattr(c, "estop", "")})
        if estops:
            legend += f" · e-stop: {' / '.join(estops)}"
        if len(figures) > 1:
            legend += f" · the panel shows figure {first.figure.name!r}"
        loops = []
        for k, (fig, (profile, bus)) in enumerate(zip(figures, rigs, strict=True)):
            name = fig.figure.name
            layers = [Layer(layer, kset, path, ShowSource(
                runner, name, i, controls if k == 0 and i == 0 else (),
                keys if k == 0 and i == 0 else None, live.get((name, i))), "show")
                for i, (layer, kset, path) in enumerate(zip(fig.layer_names, fig.sets,
                                                             fig.keys_paths, strict=True))]
            if net is not None:
                layers = [dataclasses.replace(la, source=net.wrap(k, la.source))
                          for la in layers]
            observers: list = [*(cues if k == 0 else []), runner.observer(name),
                               *(net.observers(k) if net is not None else [])]
            if k == 0:  # the panel and the stage follow the first figure's loop
                observers += [StatusPanel(StatusView(args.status), notes=[runner.status_line],
                                          legend=legend),
                              *watch(args, profile, layers, show.rate_hz,
                                     notes=[runner.status_line]),
                              *osc_out(args, cue=runner.cue_now)]
            loops.append(LiveLoop(profile, bus, layers, rate_hz=show.rate_hz,
                                  observers=observers, priority=args.priority,
                                  sleep=loop_sleep(None) if net is None else net.sleep(k),
                                  announce=(lambda text: say(f"loop at {text}")) if k == 0
                                  else None))
        results = run_loops(loops, runner)
    from driver import signals

    with signals.holding():
        for fig, result in zip(figures, results, strict=True):
            signals.printed((f"{fig.figure.name}: " if len(figures) > 1 else "")
                            + summary(result),
                            file=sys.stderr if args.status == "off" else sys.stdout)
    return next((c for c in map(exit_code, results) if c), 0)


def open_sounds(stack, show, device: str | None) -> dict:
    """The cues' sounds (`driver.sound.open_sound`, closed with `stack`) by path, on
    ``--audio-device`` `device`; with no output device, one line says they play silently."""
    from driver import signals
    from driver.sound import open_sound

    paths = list(dict.fromkeys(c.sound for c in show.cues if c.sound is not None))
    if device is not None and not paths:
        raise ValueError(f"--audio-device {device}: no cue of {show.path} has a sound")
    sounds = {p: stack.enter_context(open_sound(p, device=int(device) if device and
                                                device.isdigit() else device))
              for p in paths}
    silent = [s for s in sounds.values() if s.silent]
    if silent:
        more = f" (and {len(silent) - 1} more sound(s))" if len(silent) > 1 else ""
        signals.printed(f"spatialkey show: note: {silent[0].output}{more}", file=sys.stderr)
    return sounds


def run_loops(loops, runner) -> list:
    """Run each figure's loop, the first in this thread (it takes the stop signals, the
    terminal and the panel), the others each in a thread of its own; their results. A
    loop that stops stops the others (`ShowRunner.stopped`), so the figures end together;
    an error in any is raised once every loop has ended."""
    import threading

    from driver import signals

    results: list = [None] * len(loops)
    errors: list = [None] * len(loops)

    def run(k: int) -> None:
        try:
            results[k] = loops[k].run()
        except BaseException as exc:  # raised here once all have ended
            errors[k] = exc

    threads = [threading.Thread(target=run, args=(k,), name=f"show figure {k + 1}",
                                daemon=True) for k in range(1, len(loops))]
    for thread in threads:
        thread.start()
    try:
        run(0)
    finally:
        with signals.holding():  # the others are ending: their policy goes out whole
            if not runner.abort:  # the first never started, or raised before its stop
                runner.end_event, runner.end_message = "fault", "the first figure's loop failed"
                runner.abort = "end"
            for thread in threads:
                thread.join()
    for error in errors:
        if error is not None:
            raise error
    return results

"""``spatialkey perform``: puppeteer the figure live, optionally recording the performance."""

from __future__ import annotations

import contextlib
import os
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from driver import osc_out, realtime, signals
from driver.hosts.run import add_arguments as zenoh_arguments
from driver.input import kinds
from driver.stage import add_view_arguments

if TYPE_CHECKING:
    from driver.sound import SoundInfo


def register(sub) -> None:
    p = sub.add_parser(
        "perform", help="drive the figure live from a 3D mouse, joystick, keyboard or script",
        description="Drive the figure live: input → cursor → pose → servo goals → safety → bus. "
                    "Several KEYS files are layers (each covers some joints); give one --input "
                    "per layer, or one for all.")
    p.add_argument("profile", metavar="PROFILE", help="rig profile (TOML)")
    p.add_argument("keys", metavar="KEYS", nargs="+", help="keyframe file(s) (JSON), one per layer")
    p.add_argument("--input", action="append", metavar="SPEC",
                   help=f"{' | '.join(kinds.specs())} (repeat: one per KEYS); default: the "
                        f"profile's [input] source, else {kinds.DEFAULT}")
    p.add_argument("--box", choices=("profile", "keys"), default=None,
                   help="where the cursor may go: profile (the profile's [cursor] box, or "
                        "around the keys with room to spare) or keys (the keys' own box: the "
                        "pose never goes past what was taught); default profile, keys for "
                        "figure8")
    p.add_argument("--record", metavar="OUT.jsonl", help="record the performance (JSON Lines)")
    p.add_argument("--audio", metavar="FILE",
                   help="play a sound (WAV, FLAC, OGG) and time the run on its sample clock "
                        "(t = 0 at its first sample; the recording names it); the run stops "
                        "at its end unless --duration says otherwise")
    add_audio_device_argument(p)
    p.add_argument("--force", action="store_true",
                   help="let --record/--takes replace an existing recording")
    p.add_argument("--takes", metavar="OUT",
                   help="the input's record button starts and stops takes, each its own "
                        "recording: OUT-1.jsonl, OUT-2.jsonl, ...")
    p.add_argument("--rate", default="100", metavar="HZ|max",
                   help="loop rate in Hz, or max: as fast as the bus allows (default 100)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--feedback-every", type=int, metavar="N",
                   help="ticks between feedback reads (default: the profile's)")
    p.add_argument("--feedback-group", type=int, metavar="N",
                   help="servos per feedback read, in turn (default: all); smaller groups "
                        "hold the bus shorter, so the input waits less")
    p.add_argument("--status", default="auto", choices=("auto", "rich", "plain", "off"),
                   help="live status display (auto: rich on a terminal, plain lines otherwise)")
    p.add_argument("--sim", action="store_true", help="run against the simulator, no hardware")
    realtime.add_argument(p)
    add_view_arguments(p)
    osc_out.add_arguments(p)
    zenoh_arguments(p)
    p.set_defaults(func=_run)


def parse_rate(text: str) -> float | None:
    if text == "max":
        return None
    try:
        rate = float(text)
    except ValueError:
        rate = 0.0
    if not rate > 0:
        raise ValueError(f"--rate {text!r}: give a positive number of Hz, or max")
    return rate


def _run(args) -> int:
    say = phases("perform", args.status != "off")
    say("loading the profile and keys")
    from driver.profile import load_profile
    from spatialkey import KeyframeSet

    rate_hz = parse_rate(args.rate)
    _check_options(args)
    specs = args.input or [None]
    if len(specs) not in (1, len(args.keys)):
        raise ValueError(f"{len(args.keys)} KEYS file(s) take one --input each, or one for all; "
                         f"got {len(specs)}")
    # The files first, before the loop's imports (numba and the rest: most of a second of
    # CPU), so a wrong path or a bad file costs little.
    profile = load_profile(args.profile)
    sets = [KeyframeSet.load(k) for k in args.keys]
    from driver.hosts.run import hosts_for, loop_sleep
    from driver.live import Layer, LiveLoop, check_timing, make_tick_math
    from driver.panel import StatusPanel
    from driver.recorders import Recorder, Takes
    from driver.session import connected_rig, layer_name, open_input, recording_header
    from driver.stage import watch
    from driver.status import StatusView
    from spatialkey.performance import PerformanceWriter

    check_timing(profile, rate_hz, args.feedback_every, args.feedback_group)
    make_tick_math(profile, sets, args.keys)  # a set that does not fit fails before the bus opens
    names: list[str] = []
    for path in args.keys:
        names.append(layer_name(path, names))
    with contextlib.ExitStack() as stack:
        sound = open_audio(stack, args.audio, "perform", args.audio_device)  # before anything
        hosts = hosts_for(stack, args, profile.name)  # before the inputs: --input zenoh
        # Inputs first: a missing device fails before a bus or simulator is started. Each
        # keeps its cursor in the box of the keys it drives (or the profile's [cursor] box).
        one = len(specs) == 1
        sources = [stack.enter_context(open_input(s, profile, key_sets=sets if one
                                                  else [sets[i]], box=args.box,
                                                  layers=names if one else [names[i]]))
                   for i, s in enumerate(specs)]
        if sound is not None:  # a scripted path or a take being overdubbed: on the sound
            from driver.input.base import PathSource
            from driver.sound import timed_by

            sources = [timed_by(s, sound) if isinstance(s, PathSource) else s for s in sources]
        sources = with_quit_key(stack, sources)
        if hosts is not None:
            sources = hosts.wrap(sources)
        profile, bus = stack.enter_context(connected_rig(profile, sim=args.sim, say=say))
        layers = []
        for i, (path, kset) in enumerate(zip(args.keys, sets, strict=True)):
            source = sources[i if len(sources) > 1 else 0]
            layers.append(Layer(names[i], kset, path, source,
                                specs[i if len(specs) > 1 else 0] or source.kind))
        observers: list = []
        notes: list = []
        takes = None
        duration_s = args.duration
        if sound is not None:
            from driver.sound import SoundPlays

            observers.append(SoundPlays(sound))  # first: the first tick is the sound's start
            if duration_s is None:  # to its last sample heard
                duration_s = sound.length_s + sound.latency_s
        if args.record:
            writer = PerformanceWriter(args.record, recording_header(profile, layers, rate_hz,
                                                                     sound), replace=args.force)
            stack.push(_stop_line_if_unrun(writer))
            observers.append(Recorder(writer))
            notes.append(f"recording to {args.record}")
        if args.takes:
            takes = Takes(lambda n: PerformanceWriter(  # its own header: its own start time
                take_path(args.takes, n), recording_header(profile, layers, rate_hz, sound),
                replace=args.force), rebase=sound is None)  # on a sound: its position
            observers.append(takes)
            notes.append(takes.note)
        observers.append(StatusPanel(StatusView(args.status), notes=notes,
                                     legend=legend(sources, duration_s, bool(args.takes))))
        observers += watch(args, profile, layers, rate_hz)
        observers += osc_out.watch(args, takes)
        observers += hosts.observers() if hosts is not None else []
        loop = LiveLoop(profile, bus, layers, rate_hz=rate_hz, duration_s=duration_s,
                        feedback_every=args.feedback_every, feedback_group=args.feedback_group,
                        observers=observers, priority=args.priority, sleep=loop_sleep(hosts),
                        announce=lambda text: say(f"loop at {text}"),
                        timebase=None if sound is None else sound.position_s)
        result = loop.run()
    with signals.holding():
        signals.printed(summary(result), file=sys.stderr if args.status == "off" else sys.stdout)
    return exit_code(result)


def add_audio_device_argument(p) -> None:
    p.add_argument("--audio-device", metavar="NAME|N",
                   help="the sound output for --audio: a device's name (or part of it) or "
                        "index (default: the system's default output)")


def open_audio(stack, path: str | SoundInfo | None, command: str, device: str | None = None):
    """The sound of ``--audio PATH`` (`driver.sound.open_sound`, closed with `stack`; a
    `driver.sound.SoundInfo` already read is not read again) on
    ``--audio-device`` `device`, or None; with no output device, the one line that says
    it plays silently."""
    if path is None:
        if device is not None:
            raise ValueError(f"--audio-device {device}: is for --audio; give the sound too")
        return None
    from driver.sound import open_sound

    sound = stack.enter_context(open_sound(path, device=int(device) if device and
                                           device.isdigit() else device))
    if sound.silent:
        signals.printed(f"spatialkey {command}: note: {sound.output}", file=sys.stderr)
    return sound


def phases(command: str, enabled: bool = True):
    """A printer of startup phases, one line each (``spatialkey perform: connecting to
    ...``): the seconds before the first frame say what they are for."""
    def say(text: str) -> None:
        if enabled:
            signals.printed(f"spatialkey {command}: {text} ...")
    return say


def exit_code(result) -> int:
    """A run's exit status: 0 for a normal exit or q, 128 + the signal that stopped it (130 for
    Ctrl-C, 143 SIGTERM, 129 SIGHUP, as the shell counts), 1 for any other stop."""
    from driver.live import QUIT_MESSAGE

    if result.event == "interrupt" and result.signal is None and result.message == QUIT_MESSAGE:
        return 0  # q: the performer's own way out
    if result.signal is not None or result.event == "interrupt":
        return signals.exit_status(result.signal)
    return 0 if result.event == "exit" else 1


def _stop_line_if_unrun(writer):
    """An exit callback: a recording whose run never started (stopped while setting up)
    still gets a stop line. A run closes its recordings itself; closing is idempotent."""
    def close(exc_type, exc, tb) -> None:
        if isinstance(exc, KeyboardInterrupt):
            stop = signals.describe(getattr(exc, "signum", signals.signal.SIGINT))
            writer.close("interrupt", f"interrupted ({stop}) before the run started")
        elif exc is not None:
            writer.close("fault", f"stopped before the run started: {exc}")
    return close


def _check_options(args) -> None:
    """Refuse, before anything opens, options that would lose a file or make no sense."""
    for flag, value, low in (("--duration", args.duration, 0.0),
                             ("--feedback-every", args.feedback_every, 0),
                             ("--feedback-group", args.feedback_group, 0)):
        if value is not None and not value > low:
            raise ValueError(f"{flag} {value}: give a positive number")
    from spatialkey.files import check_output

    inputs = [args.profile, *args.keys, *([args.audio] if args.audio else [])]
    inputs += [s.split(":", 1)[1].split("#", 1)[0]
               for s in args.input or ()
               if s.startswith(("recording:", "script:", "midi-file:", "audio:"))]
    outputs = [args.record] if args.record else []
    if args.takes:
        # Every take of an earlier run under this name, not only the first: take 2 would
        # replace its namesake as surely as take 1.
        outputs += existing_takes(args.takes) or [take_path(args.takes, 1)]
    for out in outputs:
        check_output(out, force=args.force, inputs=inputs, verb="record")


def take_path(takes: str, n: int) -> str:
    """Take n of ``--takes OUT``: ``OUT-n.jsonl``."""
    return f"{takes.removesuffix('.jsonl')}-{n}.jsonl"


def existing_takes(takes: str) -> list[str]:
    """The files ``OUT-1.jsonl``, ``OUT-2.jsonl``, ... of ``--takes OUT`` there already."""
    stem = Path(takes.removesuffix(".jsonl"))
    folder = stem.parent
    pattern = re.compile(re.escape(stem.name) + r"-[0-9]+\.jsonl")
    try:
        names = [n for n in os.listdir(folder) if pattern.fullmatch(n)]
    except OSError:  # no such folder: the recorder says so when it opens the first take
        return []
    return [str(folder / n) for n in sorted(names, key=lambda n: (len(n), n))]  # 2 before 10


def summary(result) -> str:
    """The run's one closing line: how it stopped, what torque did, the figures, rounded."""
    t = result.timing
    track = ("" if result.max_tracking_error_deg is None
             else f", max tracking error {result.max_tracking_error_deg:.1f}°")
    from driver.live import result_torque_text
    from driver.status import jitter_text

    return (f"{result.event}: {result.message}; {result_torque_text(result)}. {result.ticks} "
            f"ticks in {result.duration_s:.1f} s at {t.rate_hz:.0f} Hz (tick p50 "
            f"{t.tick_p50_ms:.2f} ms, p99 {t.tick_p99_ms:.1f} ms; "
            f"{jitter_text(t.fixed_rate, t.write_jitter_p99_ms, t.jitter_p99_ms, 1)}){track}")


def with_quit_key(stack, sources: list) -> list:
    """`sources`, with the terminal's q as a ``quit`` action when no keyboard input owns
    the terminal (the keyboard input has q itself)."""
    if any(s.kind == "keyboard" for s in sources):
        return sources
    from driver.input import QuitKey

    keys = stack.enter_context(QuitKey())
    if not keys.active:
        return sources
    wrapped = {id(s): keys.wrap(s) for s in sources}  # one wrapper per shared source
    return [wrapped[id(s)] for s in sources]


def legend(sources, duration_s: float | None, takes: bool) -> str:
    """The keys that work in this run and how it stops, for the status panel's last line."""
    parts = []
    if any(s.kind == "keyboard" for s in sources):
        parts.append("keys: arrows x/y, PgUp/PgDn z (Shift: fine, Ctrl/Alt: coarse)")
        parts.append("c recenter, h home")
        if takes:
            parts.append("r start/stop a take")
    elif takes:
        parts.append("the input's record button starts/stops a take")
    # A scripted path's "button" is no button a performer can press: no e-stop to show.
    estops = sorted({s.estop for s in sources
                     if s.estop and s.kind not in ("script", "figure8", "recording")})
    if estops:
        parts.append(f"e-stop: {' / '.join(estops)}")
    stop = "q or Ctrl-C" if any(s.quit_key for s in sources) else "Ctrl-C"
    ends = [getattr(s, "duration_s", None) for s in sources]
    if duration_s is not None:
        parts.append(f"stops after {duration_s:g} s ({stop} sooner)")
    elif ends and all(e is not None for e in ends):
        end_s = max(e for e in ends if e is not None)
        parts.append(f"stops at the end of its input, {end_s:.1f} s ({stop} sooner)")
    else:
        parts.append(f"runs until you stop it: {stop}")
    lines = [parts[0]]
    for part in parts[1:]:  # packed into lines that fit 80 columns
        if len(lines[-1]) + 3 + len(part) <= LEGEND_WIDTH:
            lines[-1] += " · " + part
        else:
            lines.append(part)
    return "\n".join(lines)


LEGEND_WIDTH = 79

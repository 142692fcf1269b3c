"""``spatialkey play``: re-drive a recorded performance through the current keys."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time

from driver import osc_out, realtime
from driver.cli.perform import add_audio_device_argument
from driver.hosts.run import add_arguments as zenoh_arguments
from driver.stage import add_view_arguments


def register(sub) -> None:
    p = sub.add_parser(
        "play", help="replay a recorded performance through the current keys",
        usage="%(prog)s [options] PROFILE KEYS... RECORDING.jsonl...",
        description="Re-render a recording: its cursor path(s) drive the CURRENT keys, so an "
                    "edited key set re-renders the same performance. Give one recorded layer per "
                    "KEYS file, in order (a layered recording supplies several). With --export "
                    "it only writes the tracks (in seconds, no bus opened, nothing moved); add "
                    "--and-play to play the take on the figure too. With --view "
                    "the stage stays up after the take, to scrub it through the keys, until "
                    "q or Ctrl-C (or the end of standard input, off a terminal).")
    p.add_argument("profile", metavar="PROFILE", help="rig profile (TOML)")
    p.add_argument("files", metavar="FILE", nargs="+",
                   help="the keyframe file(s) (JSON), then the recording(s) (.jsonl): "
                        "KEYS... RECORDING.jsonl...")
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="play X times as fast (default 1)")
    p.add_argument("--export", metavar="CSV",
                   help="write per-servo angle tracks (degrees), the ticks play would send, "
                        "and stop there: no bus is opened and the figure does not move")
    p.add_argument("--and-play", action="store_true",
                   help="with --export: then play the take on the figure as well")
    p.add_argument("--audio", nargs="?", const="", metavar="FILE",
                   help="play the sound the take was timed on (perform --audio), or FILE, "
                        "with it, the take on the sound's clock (give it after the files, "
                        "or as --audio=FILE)")
    add_audio_device_argument(p)
    p.add_argument("--force", action="store_true",
                   help="let --export replace an existing CSV; let --audio play a sound "
                        "that differs from the one the take was timed on")
    # What --export alone does now; kept so scripts that say it still run.
    p.add_argument("--no-drive", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--rate", metavar="HZ|max", help="loop rate (default: the recording's)")
    p.add_argument("--status", default="auto", choices=("auto", "rich", "plain", "off"),
                   help="live status display (auto: rich on a terminal, plain lines otherwise)")
    p.add_argument("--sim", action="store_true", help="run against the simulator, no hardware")
    realtime.add_argument(p)
    add_view_arguments(p)
    osc_out.add_arguments(p)
    zenoh_arguments(p)
    p.set_defaults(func=_run)


def split_files(files: list[str]) -> tuple[list[str], list[str]]:
    keys = [f for f in files if not f.endswith(".jsonl")]
    recordings = [f for f in files if f.endswith(".jsonl")]
    if not keys or not recordings or files != keys + recordings:
        raise ValueError("give the keyframe file(s) first, then the recording(s) (.jsonl): "
                         f"got {' '.join(files)}")
    return keys, recordings


def _run(args) -> int:
    from driver import signals
    from driver.cli.perform import exit_code, legend, open_audio, parse_rate, phases, summary
    from driver.input import QuitKey
    from driver.input.sources.recording import check_speed, recording_source
    from driver.profile import load_profile
    from spatialkey import KeyframeSet
    from spatialkey.files import check_output

    if args.audio and args.audio.endswith((".jsonl", ".json")):  # FILE is optional: it took one
        raise ValueError(f"--audio {args.audio}: that is a take or keys file, not a sound; "
                         "give --audio after the files (or as --audio=FILE)")
    keys_paths, recordings = split_files(args.files)
    check_speed(args.speed)
    plays = _check_export_options(args)
    if args.export:
        check_output(args.export, force=args.force, inputs=[args.profile, *args.files],
                     verb="export")
    profile = load_profile(args.profile)
    sets = [KeyframeSet.load(k) for k in keys_paths]
    # The loop's imports (numba and the rest: most of a second of CPU) after the files are
    # read, so a wrong path or a bad file costs little.
    from driver.live import Layer, LiveLoop, check_timing, make_tick_math
    from driver.panel import StatusPanel
    from driver.play import (
        check_reach,
        export_csv,
        playback_sound,
        recorded_cursors,
        recording_notes,
        servo_tracks,
    )
    from driver.session import connected_rig, layer_name, playback_config
    from driver.sound import SoundPlays, timed_by
    from driver.stage import stay_up, watch
    from driver.status import StatusView

    rig = make_tick_math(profile, sets, keys_paths)  # a set that does not fit fails before the bus
    recorded = recorded_cursors(recordings, len(sets))
    header = recorded[0][0].header
    for note in recording_notes(profile, keys_paths, sets, recorded):
        print(f"spatialkey play: {note}", file=sys.stderr)
    check_reach(rig, keys_paths, recorded)  # a cursor the keys cannot pose: refused now
    audio = None
    if args.audio is not None and plays:
        if args.speed != 1:
            raise ValueError(f"--audio plays the sound at its own speed: drop --speed "
                             f"{args.speed:g}, or --audio")
        audio, notes = playback_sound(recorded[0][0], args.audio, args.force)
        for note in notes:
            print(f"spatialkey play: {note}", file=sys.stderr)
    if args.export:
        t_s, angles = servo_tracks(profile, sets, recorded, args.speed, keys_paths)
        export_csv(args.export, [s.name for s in profile.servos], t_s, angles,
                   replace=args.force)
        took = f"{t_s[-1]:.1f} s of take" if len(t_s) else "no ticks"
        print(f"wrote {args.export}: {len(t_s)} rows, {len(profile.servos)} servos, {took}"
              + ("" if plays else "; not played (--and-play plays it on the figure too)"))
    if not plays:
        if not args.export:  # the files were checked; nothing else was asked for
            raise ValueError("--no-drive without --export does nothing: give --export OUT.csv, "
                             "or drop --no-drive to play the recording on the figure")
        return 0
    rate_hz = parse_rate(args.rate) if args.rate else header.rate_hz
    check_timing(profile, rate_hz, rate_from="--rate" if args.rate else
                 f"{recorded[0][0].path}'s rate_hz")
    with contextlib.ExitStack() as stack:
        from driver.hosts.run import hosts_for, loop_sleep

        hosts = hosts_for(stack, args, profile.name)
        sound = open_audio(stack, audio, "play", args.audio_device)
        from_s = float(recorded[0][0].times_s[0])  # the sound's position at the take's start
        quit_key = stack.enter_context(QuitKey())
        say = phases("play", args.status != "off")
        profile, bus = stack.enter_context(connected_rig(profile, sim=args.sim, say=say))
        config = playback_config(profile, sets, recorded)
        names: list[str] = []
        layers = []
        for path, kset, (perf, i) in zip(keys_paths, sets, recorded, strict=True):
            names.append(layer_name(path, names))
            source = recording_source(perf, i, config, time.monotonic, args.speed)
            if sound is not None:
                source = timed_by(source, sound, from_s)
            if quit_key.active:
                source = quit_key.wrap(source)
            if hosts is not None:
                source = hosts.wrap([source])[0]
            layers.append(Layer(names[-1], kset, path, source, f"recording:{perf.path}#{i}"))
        total_s = max(la.source.duration_s or 0.0 for la in layers)  # each a recording's
        panel = StatusPanel(StatusView(args.status), notes=[lambda: progress(loop.t_s, total_s)],
                            legend=legend([la.source for la in layers], None, False))
        watching = watch(args, profile, layers, rate_hz, tracks=lambda: servo_tracks(
            profile, sets, recorded, args.speed, keys_paths))
        stage = watching[0].stage if watching else None
        watching += osc_out.watch(args)
        plays_sound = [] if sound is None else [SoundPlays(sound, from_s)]  # first
        published = hosts.observers() if hosts is not None else []
        loop = LiveLoop(profile, bus, layers, rate_hz=rate_hz,
                        observers=[*plays_sound, panel, *watching, *published],
                        priority=args.priority, sleep=loop_sleep(hosts),
                        announce=lambda text: say(f"loop at {text}"))
        result = loop.run()
    with signals.holding():
        signals.printed(summary(result), file=sys.stderr if args.status == "off" else sys.stdout)
    # The take is over and the bus closed (the figure as the torque policy left it): the
    # page stays up to scrub the take through the keys, until the user quits (a stop signal
    # there is the exit status's).
    if (stage is not None and result.signal is None and result.event != "interrupt"
            and stay_up(stage, "play: the take is over") == "interrupt"):
        return signals.exit_status(signals.received())
    return exit_code(result)


#: Options that only a playback uses, as argparse leaves them when not given.
PLAYBACK_OPTIONS = {"sim": False, "view": None, "rate": None, "status": "auto", "audio": None,
                    "audio_device": None, "osc_out": None, "zenoh": None, "zenoh_rate": None}


def _check_export_options(args) -> bool:
    """Whether the run plays the take on the figure: without --export, yes (unless the old
    --no-drive says no); with it, only given --and-play. Options that contradict each other
    are refused before anything is read; a playback option given to an export alone is
    noted (it does nothing)."""
    if args.and_play and not args.export:
        raise ValueError("--and-play is for --export (write the tracks, then play): without "
                         "--export, play plays the take anyway; drop --and-play")
    if args.and_play and args.no_drive:
        raise ValueError("--no-drive and --and-play contradict each other: --export alone "
                         "only writes the tracks, --and-play also plays the take")
    if not args.export:
        return not args.no_drive  # refused once the files are checked (it does nothing)
    if not args.and_play:
        unused = [f"--{name.replace('_', '-')}" for name, default in PLAYBACK_OPTIONS.items()
                  if getattr(args, name, default) != default]
        if unused:
            print(f"spatialkey play: note: {', '.join(unused)} "
                  f"{'is' if len(unused) == 1 else 'are'} for playing the take, and --export "
                  "alone only writes the tracks (add --and-play to play the take too)",
                  file=sys.stderr)
    return args.and_play


def progress(t_s: float, total_s: float) -> str:
    """``played 3.2 of 8.0 s (40%)``."""
    share = min(1.0, t_s / total_s) if total_s > 0 else 1.0
    return f"played {min(t_s, total_s):.1f} of {total_s:.1f} s ({share:.0%})"

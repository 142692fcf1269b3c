"""``spatialkey demo``: the main job on the built-in simulated rig, no hardware.

The shipped figure (`hw_profiles/dxl_figure.toml`) on a simulated Dynamixel bus
and the shipped key set (`spatialkey/examples/figure_keys.json`): the key
layout check, then a scripted figure-eight cursor performs live for a few
seconds while it is recorded, the recording is played back through the keys,
and the run is summarised (loop rate, tick p99, tracking error, how closely the
playback reproduced the recording) and plotted into ``--out``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from driver import realtime
from driver.stage import add_view_arguments

if TYPE_CHECKING:
    from driver.profile import Profile

PROFILE = Path(__file__).resolve().parents[2] / "hw_profiles" / "dxl_figure.toml"
SETTLE_S = 1.0  # the start ramp is over by then; tracking figures after it are the steady ones
#: The files the demo writes into --out.
WRITTEN = ("performance.jsonl", "playback.jsonl", "servo-tracks.csv", "keys_cursor_path.png",
           "goal_vs_present.png", "tracking_error.png")


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the built-in demo (no hardware needed)")
    p.add_argument("--out", default="out", help="folder for the demo's files (default: out)")
    p.add_argument("--duration", type=_seconds, default=8.0, metavar="S",
                   help=f"seconds of performance, more than {SETTLE_S:g} (default 8: one "
                        "figure-eight)")
    p.add_argument("--status", default="plain", choices=("auto", "rich", "plain", "off"),
                   help="live status while performing (default: a line per second)")
    realtime.add_argument(p)
    add_view_arguments(p)
    p.set_defaults(func=_run)


def _seconds(text: str) -> float:
    """A --duration: the tracking figures are taken after the start ramp, so longer than it."""
    value = float(text)
    if not value > SETTLE_S or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: give more than {SETTLE_S:g} s (the figures "
                                         "are taken after the start ramp)")
    return value


def _run(args) -> int:
    import time
    from importlib.resources import files

    from spatialkey.files import check_writable

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"cannot write the demo's files to {out}: {exc.strerror or exc}; give "
                      "--out a folder you may write to") from None
    for name in WRITTEN:  # every output checked before the simulator starts (and the imports)
        check_writable(out / name, "write the demo's")
    from driver import signals
    from driver.cli.core import layout_lines
    from driver.cli.perform import exit_code, legend, phases, summary
    from driver.input import QuitKey
    from driver.live import Layer, LiveLoop
    from driver.panel import StatusPanel
    from driver.play import export_csv, recorded_cursors, servo_tracks
    from driver.plots import goal_vs_present, key_layout, tracking_error
    from driver.profile import load_profile
    from driver.recorders import Recorder
    from driver.session import connected_rig, open_input, recording_header
    from driver.stage import watch
    from driver.status import StatusView
    from spatialkey import KeyframeSet
    from spatialkey.performance import PerformanceWriter, read_performance

    keys_path = str(files("spatialkey") / "examples" / "figure_keys.json")
    keys = KeyframeSet.load(keys_path)
    profile = load_profile(PROFILE)
    print(f"rig {profile.name} ({len(profile.servos)} servos on a simulated "
          f"{profile.buses[0].protocol} bus at {profile.buses[0].baudrate} baud), "
          f"keys {Path(keys_path).name}: {len(keys)} ({', '.join(keys.names)})")
    print("\n".join(layout_lines(keys)))
    recorded, replayed = out / "performance.jsonl", out / "playback.jsonl"
    started = time.monotonic()
    results = {}
    say, said = phases("demo"), set()

    def announce(text: str) -> None:
        # Both runs ask for the same priority: said once, and again only if the second got
        # something else.
        if text not in said:
            said.add(text)
            say(f"loop at {text}")

    with QuitKey() as quit_key, connected_rig(profile, sim=True) as (rig, bus):
        for label, spec, path in (("perform", "figure8", recorded),
                                  ("playback", f"recording:{recorded}", replayed)):
            print(f"\n{label}: {spec}, {args.duration:g} s at 100 Hz, recording to {path}")
            with open_input(spec, rig, key_sets=[keys]) as source:
                if quit_key.active:  # q stops the demo as Ctrl-C does
                    source = quit_key.wrap(source)
                layers = [Layer("figure", keys, keys_path, source, spec)]
                observers = [
                    Recorder(PerformanceWriter(path, recording_header(rig, layers, 100.0))),
                    StatusPanel(StatusView(args.status),
                                legend=legend([source], args.duration, False)),
                    *watch(args, rig, layers, 100.0)]
                loop = LiveLoop(rig, bus, layers, rate_hz=100.0, duration_s=args.duration,
                                feedback_every=2, observers=observers, priority=args.priority,
                                announce=announce)
                results[label] = loop.run()
            with signals.holding():
                signals.printed(summary(results[label]))
            if results[label].signal is not None or results[label].event == "interrupt":
                return exit_code(results[label])  # stopped: no playback, no plots
    perf, play = read_performance(recorded), read_performance(replayed)
    t_s, angles = servo_tracks(profile, [keys], recorded_cursors([recorded], 1),
                               keys_paths=[keys_path])
    export_csv(out / "servo-tracks.csv", [s.name for s in profile.servos], t_s, angles)
    key_layout(out / "keys_cursor_path.png", keys, perf,
               title=f"{Path(keys_path).name}: keys and the figure-eight cursor path")
    goal_vs_present(out / "goal_vs_present.png", profile,
                    [("perform", perf), ("playback", play)], settle_s=SETTLE_S)
    tracking_error(out / "tracking_error.png", profile, perf, settle_s=SETTLE_S)
    print("\n".join(summary_lines(profile, perf, play, results["perform"],
                                  time.monotonic() - started)))
    print(f"  files                {', '.join(str(out / n) for n in WRITTEN)}")
    if args.view is None:
        print("  watch it live        spatialkey demo --view, then open the view: address it "
              "prints in a browser")
    # A stall is the watchdog doing its job on a busy machine (servo_late: the busy one was
    # the simulator, answering late): the run stopped safely and everything above was still
    # made from it. Any other stop means something is broken.
    return 0 if all(res.event in ("exit", "stall", "servo_late")
                    for res in results.values()) else 1


def summary_lines(profile: Profile, perf, play, result, took_s: float) -> list[str]:
    """The summary block: the perform run's timing and tracking, and how closely the
    playback (`play`) reproduced the recording (`perf`).

    A run the watchdog stopped (a stall on a busy machine, which the demo accepts) may end
    before `SETTLE_S`, with no steady figures to take: the lines say so and when it
    stopped (a max over those no reads raised numpy's "zero-size array")."""
    import numpy as np

    from driver.play import goal_difference_deg, tracking_errors_deg
    from driver.status import jitter_text

    fed_s, tracking = tracking_errors_deg(profile, perf)
    settled = tracking[fed_s > SETTLE_S]  # past the bumpless start's ramp
    difference = goal_difference_deg(profile, perf, play)[play.times_s > SETTLE_S]
    t = result.timing
    lines = [f"\nsummary (demo took {took_s:.1f} s)",
             f"  loop rate achieved   {t.rate_hz:.1f} Hz of 100 Hz target",
             f"  tick p50 / p99       {t.tick_p50_ms:.3f} / {t.tick_p99_ms:.3f} ms"
             f" ({jitter_text(t.fixed_rate, t.write_jitter_p99_ms, t.jitter_p99_ms)})"]
    if not np.isfinite(tracking).any():
        lines.append(f"  max tracking error   none: no feedback read {_ended(perf)}")
    elif not np.isfinite(settled).any():
        lines.append(f"  max tracking error   {np.nanmax(tracking):.2f} deg (goal vs present over "
                     f"{len(tracking)} feedback reads); none after {SETTLE_S:g} s: "
                     f"{_ended(perf)}")
    else:
        lines.append(f"  max tracking error   {np.nanmax(tracking):.2f} deg (goal vs present over "
                     f"{len(tracking)} feedback reads); after {SETTLE_S:g} s "
                     f"{np.nanmax(settled):.2f} deg, p95 {np.nanpercentile(settled, 95):.2f} deg")
    if difference.size:
        lines.append(f"  playback vs record   goals within {difference.max():.2f} deg after "
                     f"{SETTLE_S:g} s (p95 {np.percentile(difference, 95):.2f} deg; ticks land "
                     "at slightly different times)")
    else:
        lines.append(f"  playback vs record   nothing to compare after {SETTLE_S:g} s: the "
                     f"playback {_ended(play)}")
    return lines


def _ended(recording) -> str:
    """When and why a recording's run stopped, for a figure it has no ticks for."""
    stop = recording.stop or {}
    return (f"(the run stopped at {stop.get('t', 0.0):.2f} s: "
            f"{stop.get('stop', 'no stop line')})")

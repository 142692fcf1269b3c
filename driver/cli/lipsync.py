"""``spatialkey lipsync``: a voice file's envelope as a jaw layer's recording."""

from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser(
        "lipsync", help="turn a voice file into a jaw layer's recording",
        description="Write a recording whose cursor x follows the voice's envelope (0 shut, 1 "
                    "fully open; y and z 0), the settings from the profile's [lipsync] table "
                    "(and --settings): band-passed to speech, RMS, gate, range, attack and "
                    "release, gamma. Its goals are the jaw keys' (as play --export renders "
                    "them); `perform RIG body.json jaw.json --input spacemouse --input "
                    "recording:OUT.jsonl` then talks while you work the body, and `play` "
                    "re-renders it through edited keys.")
    p.add_argument("voice", metavar="VOICE", help="the voice: a WAV, FLAC or OGG file")
    p.add_argument("out", metavar="OUT.jsonl", help="the recording to write")
    p.add_argument("--profile", required=True, metavar="RIG",
                   help="rig profile (TOML): the recording's rig, and its [lipsync] table")
    p.add_argument("--keys", required=True, metavar="JAW.json",
                   help="the jaw layer's keys (e.g. closed at x = 0, open at x = 1)")
    p.add_argument("--layer", metavar="NAME",
                   help="the recorded layer's name (default: the keys file's stem)")
    p.add_argument("--settings", metavar="FILE",
                   help="a TOML file with a [lipsync] table, over the profile's")
    p.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                   help="ticks per second of the recording (default 100)")
    p.add_argument("--force", action="store_true", help="replace an existing OUT.jsonl")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import dataclasses
    from pathlib import Path

    import numpy as np

    from driver import __version__
    from driver.lipsync import envelope_of, file_settings, profile_settings, read_sound
    from driver.live import make_tick_math
    from driver.play import servo_tracks
    from driver.profile import load_profile
    from driver.sound import read_info
    from spatialkey import KeyframeSet
    from spatialkey.files import check_output
    from spatialkey.performance import (
        Columns,
        Performance,
        RecordedLayer,
        file_sha256,
        new_header,
        servo_key,
        write_performance,
    )

    if not 1.0 <= args.rate <= 1000.0:
        raise ValueError(f"--rate {args.rate:g}: give 1 to 1000 ticks per second")
    if not args.out.endswith(".jsonl"):
        raise ValueError(f"{args.out}: a recording's name ends in .jsonl (play tells them "
                         "from keys files by it)")
    check_output(args.out, force=args.force, verb="write",
                 inputs=[args.voice, args.profile, args.keys, *([args.settings] * bool(
                     args.settings))])
    profile = load_profile(args.profile)
    kset = KeyframeSet.load(args.keys)
    make_tick_math(profile, [kset], [args.keys])  # keys that do not fit the rig: refused now
    settings = profile_settings(profile.path)
    if args.settings:
        settings = file_settings(args.settings, settings)
    samples, rate_hz = read_sound(args.voice)
    hop_t, values = envelope_of(samples, rate_hz, settings, what=args.voice)
    # The ticks: the envelope as the live source holds it, its newest hop at each tick.
    n = max(1, int(np.floor(len(samples) / rate_hz * args.rate + 1e-9)))
    t_s = np.arange(n) / args.rate
    newest = np.searchsorted(hop_t, t_s + 1e-9, side="right") - 1
    x = np.where(newest >= 0, values[np.maximum(newest, 0)], 0.0)
    cursors = np.zeros((n, 1, 3))
    cursors[:, 0, 0] = x
    servos = [profile.servo(s) for j in kset.joints for s in profile.joint(j).servos]
    name = args.layer or Path(args.keys).stem
    layer = RecordedLayer(name, args.keys, file_sha256(args.keys), kset.joints,
                          f"lipsync:{args.voice}")
    # Timed on the voice (tick 0 at its first sample), as `perform --audio` times a take on
    # its sound: `play ... --audio` plays the voice with the jaw.
    voice = read_info(args.voice)
    header = new_header(profile=profile.name, profile_path=str(profile.path),
                        rate_hz=args.rate, servos=[servo_key(s.bus, s.id) for s in servos],
                        layers=[layer], version=__version__, sound=voice.recorded())
    # The goals the keys give along the cursor, as play --export renders them.
    cursor_only = Performance(args.out, header, Columns(
        t_s=t_s, cursors=cursors, buttons=np.zeros((n, 1), dtype=np.int64),
        goals=np.zeros((n, 0), dtype=np.int64), present_rows=np.zeros(0, dtype=np.int64),
        present_read=np.zeros((0, 0), dtype=bool), present_ticks=np.zeros((0, 0), np.int64)),
        stop=None, truncated=False)
    _, angles = servo_tracks(profile, [kset], [(cursor_only, 0)], keys_paths=[args.keys])
    index = [list(profile.servos).index(s) for s in servos]
    ticks = np.rint(profile.servo_arrays.angles_to_ticks(angles)[:, index]).astype(np.int64)
    header = dataclasses.replace(header, extra={"lipsync": {
        "voice": args.voice, "voice_sha256": voice.sha256,
        "sample_rate_hz": rate_hz, "length_s": round(len(samples) / rate_hz, 6),
        "settings": settings.table(), "settings_from": settings.source}})
    write_performance(args.out, header, t_s, cursors, ticks,
                      message=f"the voice {args.voice} ended", replace=args.force)
    talking = float(np.mean(x > 0.05)) * 100
    print(f"wrote {args.out}: {n} ticks at {args.rate:g} Hz ({n / args.rate:.2f} s) of layer "
          f"{name!r} ({', '.join(kset.joints)}), the jaw open {talking:.0f}% of the time "
          f"(peak {float(x.max()):.2f}); settings from {settings.source}", file=sys.stdout)
    return 0


"""``spatialkey export``: a take or a show, with a player, for a board on the servo bus."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "export", help="export a take or a show to a microcontroller player (a sketch folder)",
        usage="%(prog)s [options] PROFILE (SHOW.toml | KEYS... TAKE.jsonl...) -o OUTDIR",
        description="Render the goal ticks `play` would send (limits and speed clamp applied) "
                    "for a show file, or for KEYS and recordings as `play` takes them, and "
                    "write a sketch folder for the Arduino IDE or PlatformIO: the player (C++ "
                    "for the Arduino framework: Dynamixel 2.0/1.0, Feetech STS/SCS), a board "
                    "file (UART, direction, GO and STOP pins), the show as show_data.h and "
                    "show.bin. A show the board cannot hold or play is refused, saying why. "
                    "Format and player: docs/export.md.")
    p.add_argument("profile", metavar="PROFILE", help="rig profile (TOML): the figure to export")
    p.add_argument("files", metavar="FILE", nargs="+",
                   help="a show file (.toml), or the keyframe file(s) then the recording(s) "
                        "(.jsonl), as for play")
    p.add_argument("-o", "--out", required=True, metavar="OUTDIR",
                   help="the sketch folder to write (created; its name is the sketch's)")
    p.add_argument("--target", default="esp32", choices=("esp32", "rp2040", "arduino"),
                   help="the board (default esp32: 4 MB flash); arduino is the Mega 2560")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="a take's tick rate (default: the recording's); a show has its own")
    p.add_argument("--loop", type=int, default=1, metavar="N",
                   help="a take: play it N times (0: until GO); default once")
    p.add_argument("--force", action="store_true",
                   help="write into an OUTDIR that already holds a sketch")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import sys
    from pathlib import Path

    from driver.cli.play import split_files
    from driver.export import export, state_bytes
    from driver.export.sketch import WRITTEN, sketch_name
    from driver.profile import load_profile

    if args.loop < 0:
        raise ValueError(f"--loop {args.loop}: give a count of plays (1 or more), or 0 to loop "
                         "until GO")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file; give a folder for the sketch")
    if out.is_dir() and any((out / n).exists() for n in WRITTEN) and not args.force:
        raise FileExistsError(f"{out} already holds a sketch; export to a new folder, or give "
                              "--force to replace it")
    keys: list[str] = []
    takes: list[str] = []
    show: str | None = None
    if len(args.files) == 1 and args.files[0].endswith(".toml"):
        show = args.files[0]
    else:
        show, (keys, takes) = None, split_files(args.files)
    profile = load_profile(args.profile)
    done = export(profile, out, args.target, show_path=show, keys=keys, takes=takes,
                  rate_hz=args.rate, loops=args.loop)
    image = done.image
    for note in done.notes:
        print(f"spatialkey export: {note}", file=sys.stderr)
    print(f"wrote {out}/: {len(image.cues)} cue(s), {len(image.takes)} take(s)"
          + (" with an idle loop" if image.idle is not None else "")
          + f", {len(image.servos)} servos at {1e6 / image.period_us:g} Hz, "
          f"{done.seconds:.1f} s of takes")
    print(f"show data {len(done.data):,} bytes ({done.bytes_per_servo_second:.1f} bytes per "
          f"servo-second); player state ~{state_bytes(len(image.servos)):,} bytes of RAM; "
          f"target {args.target}")
    print(f"next: open {out / (sketch_name(out) + '.ino')} in the Arduino IDE and upload; the "
          "wiring, arduino-cli and PlatformIO: docs/export.md")
    return 0

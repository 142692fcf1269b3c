"""``spatialkey devices``: list HID devices and what each was recognised as, and the
MIDI input ports; ``--watch SPEC`` shows the mapped cursor live (and, for MIDI, each
message and what it did), to check a device and its `[input]` settings before a
performance."""

from __future__ import annotations

import contextlib
import json

UDEV_RULES_FILE = "/etc/udev/rules.d/70-spatialkey.rules"
UDEV_RULE = """\
# 3Dconnexion 3D mice (both vendor ids)
KERNEL=="hidraw*", ATTRS{idVendor}=="256f", TAG+="uaccess"
KERNEL=="hidraw*", ATTRS{idVendor}=="046d", ATTRS{idProduct}=="c6[0-9a-f][0-9a-f]", TAG+="uaccess"
# a joystick or gamepad: its vendor and product ids (as listed by `spatialkey devices`)
KERNEL=="hidraw*", ATTRS{idVendor}=="VVVV", ATTRS{idProduct}=="PPPP", TAG+="uaccess"
"""
PERMISSION_HELP = f"""\
On Linux, reading a HID device needs permission on its /dev/hidraw node. Put these
lines in {UDEV_RULES_FILE} (the file name must sort before 73 for "uaccess"):

{UDEV_RULE}
then run `sudo udevadm control --reload-rules && sudo udevadm trigger` and replug the device.
"""


def register(sub) -> None:
    from driver.input import kinds

    p = sub.add_parser("devices", help="list input devices (3D mice, joysticks, gamepads, "
                                       "MIDI ports)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--watch", metavar="SPEC",
                   help=f"show the cursor from this input ({', '.join(kinds.specs(True))}) "
                        "until Ctrl-C")
    p.add_argument("--profile", help="rig profile whose [input] and [cursor] tables to use")
    p.add_argument("--seconds", type=float, help="with --watch: stop after this long")
    p.add_argument("--rate-hz", type=float, default=20.0, help="with --watch: lines per second")
    p.set_defaults(func=_run)


def survey(backend) -> list[dict]:
    """One entry per device: ids, path, names, and what `recognise` made of it."""
    from driver.input.devices import recognise

    out = []
    for info in backend.enumerate():
        r = recognise(info, backend)
        out.append({"ids": info.ids, "path": info.path.decode(errors="replace"),
                    "product": info.product, "manufacturer": info.manufacturer,
                    "kind": r.kind, "model": r.model, "axes": list(r.axes),
                    "buttons": r.buttons, "estop": r.estop, "problem": r.problem,
                    "denied": r.denied, "notes": list(r.notes)})
    return out


def render(devices: list[dict]) -> str:
    if not devices:
        return "No HID devices found.\n\n" + PERMISSION_HELP
    lines = []
    for d in devices:
        if d["kind"] == "spacemouse":
            what = (f"3D mouse: {d['model']}; {d['buttons']} buttons, e-stop {d['estop']} "
                    "(use --input spacemouse)")
            if d["problem"]:
                what = (f"3D mouse: {d['model']}, but unreadable: {d['problem']}" if d["denied"]
                        else f"3D mouse: {d['model']}, but refused: {d['problem']}")
        elif d["kind"] == "joystick":
            estop = f"e-stop {d['estop']}" if d["estop"] else "no e-stop button"
            what = (f"joystick/gamepad: axes {', '.join(d['axes'])}; {d['buttons']} buttons, "
                    f"{estop} (use --input joystick:{d['ids']})")
        else:
            what = "not an input device spatialkey uses"
            if d["problem"]:
                what = (f"unreadable: {d['problem']}" if d["denied"]
                        else f"refused: {d['problem']}")
        name = " ".join(p for p in (d["manufacturer"], d["product"]) if p) or "(no name)"
        lines.append(f"{d['ids']}  {d['path']}  {name}\n    {what}"
                     + "".join(f"\n    note: {n}" for n in d["notes"]))
    text = "\n".join(lines) + "\n"
    if not any(d["kind"] in ("spacemouse", "joystick") for d in devices):
        text += "\nNo 3D mouse, joystick or gamepad recognised.\n"
    if any(d["problem"] and not d["denied"] for d in devices):
        text += ("\nA refused device answered but declares a report descriptor spatialkey "
                 "cannot read\n(sizes the Linux kernel refuses too, or a malformed item); no "
                 "permission changes that.\n")
    if any(d["denied"] for d in devices):
        text += "\n" + PERMISSION_HELP
    return text


def watch(spec: str, config, seconds: float | None, rate_hz: float, backend=None,
          clock=None, sleep=None) -> int:
    """Poll `spec` at `rate_hz`, one line per poll: cursor, buttons, actions."""
    import time

    from driver.errors import InputError
    from driver.input import QuitKey, open_source

    clock = clock or time.monotonic
    sleep = sleep or time.sleep
    try:
        # A recording is no live input: `devices --watch` has no recording:.
        opened = open_source(spec, config, clock, backend=backend, live_only=True)
    except InputError as exc:
        # The input's advice is worded for perform and teach, whose option is --input.
        raise InputError(str(exc).replace("--input", "--watch")) from None
    with opened as source, (QuitKey() if source.kind != "keyboard"
                            else contextlib.nullcontext()) as keys:
        # q stops the watch as in every live screen: the keyboard input has it as an
        # action, any other input gets the terminal's q (`QuitKey`) beside it.
        quits = source.kind == "keyboard" or (keys is not None and keys.active)
        estop = f"e-stop: {source.estop}" if source.estop else "no e-stop on this input"
        print(f"watching {source.description} ({estop}); {'q or ' if quits else ''}Ctrl-C "
              "stops", flush=True)
        start = clock()
        # A MIDI input says what each message did: how to find a controller's numbers.
        heard = getattr(source, "take_heard", None)
        if heard is not None:
            source.listening = True
        while seconds is None or clock() - start < seconds:
            state = source.poll(clock())
            for line in heard() if heard is not None else ():
                print(f"midi {line}", flush=True)
            if "quit" in state.actions or (keys is not None and keys.pressed()):
                break
            x, y, z = state.cursor
            acts = " ".join(state.actions)
            print(f"cursor {x:+.3f} {y:+.3f} {z:+.3f}  buttons {state.buttons:#06x}  {acts}"
                  .rstrip(), flush=True)
            sleep(1.0 / rate_hz)
        if getattr(source, "report", None) and source.report():
            print(f"not used: {source.report()}")
        if source.stats["skipped"]:
            print(f"skipped {source.stats['skipped']} bad report(s); last: "
                  f"{source.stats['last_error']}")
    return 0


def _config(profile_path: str | None):
    from driver.input.config import parse_input_config

    if profile_path is None:
        return parse_input_config({}, None)
    from driver.profile import load_profile

    profile = load_profile(profile_path)
    return parse_input_config(profile.input, profile.path).with_box(profile.cursor_box)


def render_midi(names: list[str], problem: str) -> str:
    """The MIDI input ports, one line each, or why there are none."""
    if problem:
        return f"MIDI: {problem}\n"
    if not names:
        return "MIDI: no input ports.\n"
    return "MIDI input ports:\n" + "".join(f"{i}  {n}  (use --input midi:{i})\n"
                                           for i, n in enumerate(names))


def _run(args, backend=None, midi: tuple[list[str], str] | None = None) -> int:
    from driver.input.devices import HidapiBackend

    if getattr(args, "watch", None):
        return watch(args.watch, _config(args.profile), args.seconds, args.rate_hz, backend)
    devices = survey(backend if backend is not None else HidapiBackend())
    if midi is None:
        from driver.input.sources.midi import midi_ports

        midi = midi_ports()
    if args.json:
        print(json.dumps({"devices": devices, "midi": {"ports": midi[0], "problem": midi[1]}},
                         indent=2))
    else:
        print(render(devices) + "\n" + render_midi(*midi), end="")
    return 0

"""``spatialkey sim``: simulated servo buses, and a hand on them.

``sim serve``: one bus from the command line (``--protocol``, ``--baud``,
``--servo ID:MODEL[@BAUD]`` ...), or every bus of a rig profile. It prints one
``BUS_NAME PORT_PATH`` line per bus (flushed; ``--sim`` reads them) and serves
until Ctrl-C, SIGTERM or SIGHUP (exit status 128 + the signal, `driver.signals`),
or, with ``--parent PID``, until that process is gone (``--sim`` passes its own
pid, so the simulator never outlives the command that started it). ``--factory``
starts the servos as they come out of the box; ``--control SOCKET`` opens the
control channel (`sim.control`), ready before the port lines are printed.
Every bus of a profile is served by one process (`sim.SimulatedBus.start_together`),
each on its own pty with its own wire clock. ``--priority auto`` (the default) lets that
process take real-time scheduling where permitted (`sim.priority`); a fallback is said
once on stderr, before the port lines.

``sim move / inject / clear / peek / poke / state SOCKET ...`` are clients of
that channel (`driver.simcontrol`), for a person at a terminal or a script.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import re
import signal
import sys

from driver import signals
from driver.cli.scan import PROTOCOL_CHOICES

_SERVO = re.compile(r"^\s*(\d+)\s*:\s*([^@\s]+)\s*(?:@\s*(\d+)\s*)?$")
_DEG = re.compile(r"^([+-]?(?:\d+(?:\.\d*)?|\.\d+))deg$")


def register(sub) -> None:
    p = sub.add_parser("sim", help="simulated servo buses behind pseudo-terminals, and a hand on them")
    sim_sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)
    serve = sim_sub.add_parser(
        "serve", help="serve simulated buses; prints 'BUS_NAME PORT_PATH' per bus",
        description="Start simulated buses and serve until Ctrl-C, SIGTERM or SIGHUP. Give a rig "
                    "profile, or one bus with --protocol and --servo. Several --servo may "
                    "share an id, as real servos can: all of them obey, and their replies "
                    "collide into garbage on the wire.")
    serve.add_argument("profile", nargs="?", metavar="PROFILE",
                       help="rig profile (TOML): start every bus it names")
    serve.add_argument("--protocol", choices=PROTOCOL_CHOICES)
    serve.add_argument("--baud", type=int, default=None, metavar="B",
                       help="the bus's baud rate, every servo's without its own @BAUD (default "
                            "1000000; with --factory the factory rate: 57600 Dynamixel, "
                            "1000000 Feetech)")
    serve.add_argument("--servo", action="append", default=[], metavar="ID:MODEL[@BAUD]",
                       help="a servo on the bus, e.g. 1:XL430-W250, or 3:XM430-W350@57600 for "
                            "one set to its own baud rate (repeat for more)")
    serve.add_argument("--name", default="bus", help="bus name printed with its port (default bus)")
    serve.add_argument("--parent", type=int, metavar="PID",
                       help="stop when process PID (this one's parent) exits, even if it is "
                            "killed; --sim passes it")
    serve.add_argument("--factory", action="store_true",
                       help="servos as they come out of the box: the factory baud rate (every "
                            "EEPROM register at its default, as always but for id and baud); "
                            "with a PROFILE every servo also answers at id 1")
    serve.add_argument("--control", metavar="SOCKET",
                       help="listen for control requests (sim move/inject/state ...) on this "
                            "Unix socket, removed on exit")
    serve.add_argument("--priority", choices=("auto", "normal"), default="auto",
                       help="auto (default): each bus's process takes real-time scheduling "
                            "when permitted (else a negative nice, else normal, said once), as "
                            "a real servo answers from its own MCU whatever the host is doing, "
                            "and the host's cores are kept awake while it serves (a CPU "
                            "latency request, where permitted); normal: neither")
    serve.set_defaults(func=_serve)

    socket_help = ("the simulator's control socket: the path given to `sim serve --control` "
                   "or to a --sim command's --control")
    move = sim_sub.add_parser(
        "move", help="turn a simulated servo's horn by hand",
        description="Turn a horn by hand, as a person would: freely when torque is off; with "
                    "torque on, against the motor (load rises, and the overload shutdown "
                    "fires after the model's time) — the hand holds on until `sim clear`.")
    move.add_argument("socket", metavar="SOCKET", help=socket_help)
    move.add_argument("target", metavar="[BUS:]ID")
    move.add_argument("position", metavar="TICKS|ANGLEdeg",
                      help="present-position ticks (an integer), or degrees from the middle of "
                           "the encoder's turn with a 'deg' suffix, e.g. 30deg, -12.5deg")
    move.set_defaults(func=_move)
    # argparse takes "-30deg" for an option (it knows only plain negative numbers); this
    # parser has no option that looks like one, so let it see such angles as positional too.
    # Where the attribute is missing, "-- -30deg" still works.
    if hasattr(move, "_negative_number_matcher"):
        move._negative_number_matcher = re.compile(r"^-\d+$|^-\d*\.?\d+(deg)?$")

    inject = sim_sub.add_parser(
        "inject", help="inject a fault into simulated servos",
        description="Faults: absent, corrupt_reply, delay_reply delay_s=S, hardware_error "
                    "kind=overload|overheating|input_voltage (or just overload, overheating, "
                    "input_voltage), brownout, blocked, corrupt_request, supply_sag "
                    "to_v=V volts_per_s=R, line_noise bit_error_rate=P (ID all), "
                    "vanish_port (ID all).")
    inject.add_argument("socket", metavar="SOCKET", help=socket_help)
    inject.add_argument("target", metavar="[BUS:]ID|all")
    inject.add_argument("fault", metavar="FAULT")
    inject.add_argument("params", nargs="*", metavar="KEY=VALUE")
    inject.set_defaults(func=_inject)

    clear = sim_sub.add_parser(
        "clear", help="clear injected faults (and let go of held horns)",
        description="Clear the faults `sim inject` set on one servo or all, and let go of a horn "
                    "`sim move` holds against its motor. A latched hardware error stays latched, "
                    "as on a real servo: reboot it (or cycle its power).")
    clear.add_argument("socket", metavar="SOCKET", help=socket_help)
    clear.add_argument("target", nargs="?", default="all", metavar="[BUS:]ID|all")
    clear.set_defaults(func=_clear)

    for verb, does in (("plug", "plug a simulated servo in (it powers up) by its place on "
                                "the bus"),
                       ("unplug", "unplug a simulated servo by its place on the bus")):
        plug = sim_sub.add_parser(
            verb, help=does,
            description=f"{does[0].upper()}{does[1:]}: @N is the Nth servo in the order "
                        "`sim state` lists them, so servos that share an id (a bag fresh "
                        "from the factory, all id 1) can be connected one at a time, as "
                        "`spatialkey setup PROFILE` asks. An unplugged servo hears nothing "
                        "and answers nothing; plugged in, it boots with its RAM at the "
                        "defaults.")
        plug.add_argument("socket", metavar="SOCKET", help=socket_help)
        plug.add_argument("target", metavar="[BUS:]@N|all")
        plug.set_defaults(func=_plug, plugged=verb == "plug")

    peek = sim_sub.add_parser(
        "peek", help="read a control-table field of a simulated servo",
        description="Print one control-table field of one simulated servo, as the servo holds "
                    "it now (no bus traffic: the wire is left alone).")
    peek.add_argument("socket", metavar="SOCKET", help=socket_help)
    peek.add_argument("target", metavar="[BUS:]ID")
    peek.add_argument("field", metavar="FIELD", help="snake_case name, e.g. present_position")
    peek.set_defaults(func=_peek)

    poke = sim_sub.add_parser(
        "poke", help="set a control-table field of a simulated servo",
        description="Set one control-table field of one simulated servo behind the bus's back, "
                    "as another program or a corrupted write would (e.g. operating_mode 1 "
                    "mid-run).")
    poke.add_argument("socket", metavar="SOCKET", help=socket_help)
    poke.add_argument("target", metavar="[BUS:]ID")
    poke.add_argument("field", metavar="FIELD")
    poke.add_argument("value", type=int, metavar="VALUE")
    poke.set_defaults(func=_poke)

    state = sim_sub.add_parser(
        "state", help="every simulated servo's registers of interest",
        description="Print each simulated servo's id, model, baud rate, torque, mode, present "
                    "and goal position, load, temperature, whether it moves, latched hardware "
                    "error and injected faults, a line each (--json: every register of "
                    "interest, as one object).")
    state.add_argument("socket", metavar="SOCKET", help=socket_help)
    state.add_argument("--json", action="store_true", help="print the state as one JSON object")
    state.set_defaults(func=_state)


# --- serve ------------------------------------------------------------------------------------
def parse_servo(text: str) -> tuple[int, str, int | None]:
    """``ID:MODEL[@BAUD]`` → (id, model, baud rate or None)."""
    m = _SERVO.match(text)
    if not m:
        raise ValueError(f"--servo {text!r}: expected ID:MODEL or ID:MODEL@BAUD, "
                         "e.g. --servo 1:XL430-W250 or --servo 3:STS3215@500000")
    return int(m[1]), m[2], int(m[3]) if m[3] else None


#: (name, protocol, [(id, model, baud or None)], baudrate, {id: starting position},
#: {id: {register: value}} set before anyone connects): one bus `sim serve` serves.
BusConfig = tuple[str, str, list, int | None, dict[int, int], dict[int, dict[str, int]]]


def bus_configs(args) -> list[BusConfig]:
    """The config of each bus `sim serve ARGS` serves."""
    if args.profile:
        if args.protocol or args.servo or args.baud is not None:
            raise ValueError("give either a PROFILE or --protocol/--servo/--baud, not both")
        return profile_bus_configs(args.profile, factory=args.factory)
    if not args.protocol or not args.servo:
        raise ValueError("give a rig PROFILE, or --protocol and at least one --servo ID:MODEL")
    return [(args.name, args.protocol, [parse_servo(t) for t in args.servo], args.baud, {}, {})]


def profile_bus_configs(path, *, factory: bool = False) -> list[BusConfig]:
    """`bus_configs` of the rig profile at `path`: its servos as the figure's, or as they
    come out of the box (`factory`)."""
    from driver.profile import load_profile
    from driver.simlaunch import configured_registers

    profile = load_profile(path)
    configs = []
    for b in profile.buses:
        servos = [s for s in profile.servos if s.bus == b.name]
        if factory:
            # Out of the box: all on id 1 at the factory rate, horns wherever they are.
            configs.append((b.name, b.protocol, [(1, s.model) for s in servos], None, {}, {}))
            continue
        # The figure starts at rest in its zero pose, as if posed there before power-up,
        # and set up as `configure` leaves it.
        configs.append((b.name, b.protocol, [(s.id, s.model) for s in servos], b.baudrate,
                        {s.id: s.zero_ticks for s in servos},
                        configured_registers(profile, b.name)))
    return configs


def set_up(bus, start_ticks: dict[int, int], registers: dict[int, dict[str, int]]) -> None:
    """Give a started `sim.SimulatedBus` the registers and horn positions its config (see
    `bus_configs`) says, before anyone connects."""
    for servo_id, values in registers.items():
        for field, value in values.items():
            bus.poke(servo_id, field, value)
    for servo_id, ticks in start_ticks.items():
        bus.hand_move(servo_id, ticks)


def _shared_ids(specs) -> dict[int, int]:
    counts: dict[int, int] = {}
    for spec in specs:
        counts[spec[0]] = counts.get(spec[0], 0) + 1
    return {i: n for i, n in counts.items() if n > 1}


def _serve(args) -> int:
    from sim import SimulatedBus
    from sim.control import ControlSocket

    configs = bus_configs(args)
    if args.parent is not None:
        parent_watch(args.parent)
    buses = []
    control = None
    try:
        # The figure's buses in one process (`SimulatedBus.start_together`): on a machine
        # with fewer cores than buses, separate processes took turns and stamped requests late.
        buses = SimulatedBus.start_together([
            SimulatedBus(protocol, servos, baudrate=baud, name=name, factory=args.factory,
                         priority=args.priority) for name, protocol, servos, baud, *_ in configs])
        for bus, (name, _, servos, _, start_ticks, registers) in zip(buses, configs,
                                                                     strict=True):
            set_up(bus, start_ticks, registers)
            for servo_id, n in _shared_ids(servos).items():
                print(f"spatialkey sim: bus {name!r}: {n} servos share id {servo_id}; all of "
                      "them answer and their replies collide, as on a real bus", file=sys.stderr)
        fallback = next((b.scheduling for b in buses
                         if b.scheduling is not None and b.scheduling.note), None)
        if fallback is not None:  # once, not per bus: they all ran into the same limits
            print(f"spatialkey sim: the simulator runs at {fallback.text} priority: "
                  f"{fallback.note}", file=sys.stderr, flush=True)
        asleep = next((b.cores_awake for b in buses
                       if b.cores_awake is not None and not b.cores_awake.held), None)
        if asleep is not None:
            print(f"spatialkey sim: {asleep.text}; a client that flushes its port right "
                  "after a write may lose that write more often (docs/simulator.md)",
                  file=sys.stderr, flush=True)
        if args.control:
            control = ControlSocket(args.control, {b.name: b for b in buses})
        for bus in buses:
            print(f"{bus.name} {bus.port}", flush=True)
        # Until a stop signal, a bus dying, or the parent going away. The signal only sets
        # a flag here, checked between rounds: raised, it could land inside a check of a
        # bus's process and leave that process's wait lock taken for good.
        signals.check()  # a stop swallowed in an import (see there) still stops us
        stopped = signals.Flag()
        with signals.as_flag(stopped) as stop:
            while not stopped.is_set():
                for bus in buses:
                    if not bus.is_running:
                        print(f"spatialkey sim: bus {bus.name!r} stopped unexpectedly",
                              file=sys.stderr)
                        return 1
                if args.parent is not None and os.getppid() != args.parent:
                    return 0  # the process that started us is gone: so are its clients
                if control is not None:
                    control.poll(POLL_S)
                else:
                    stopped.wait(POLL_S)
        raise signals.Interrupted(stop.signum or signals.received() or signal.SIGTERM)
    finally:
        with signals.holding():  # a second signal cannot leave a bus server behind
            if control is not None:
                control.close()
            for bus in buses:
                bus.stop()


#: How often the serve loop checks its buses and its parent.
POLL_S = 0.2
_PR_SET_PDEATHSIG = 1


def parent_watch(parent_pid: int) -> None:
    """Stop (as for SIGTERM) when process `parent_pid`, our parent, exits, even by SIGKILL.
    On Linux the kernel says so at once (``prctl(PR_SET_PDEATHSIG)``); everywhere the
    serve loop also sees ``os.getppid()`` change within `POLL_S`. A parent already gone
    before the watch was set is caught by that check too."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent_pid:
        raise signals.Interrupted(signal.SIGTERM)


# --- clients of the control socket ------------------------------------------------------------
def parse_target(text: str, allow_all: bool = False) -> tuple[str | None, int | None]:
    """``[BUS:]ID`` (or ``[BUS:]all`` where allowed) → (bus or None, id or None for all)."""
    bus, sep, ident = text.rpartition(":")
    if sep and not bus:
        raise ValueError(f"{text!r}: expected [BUS:]ID, e.g. 3 or body:3")
    if allow_all and ident == "all":
        return bus or None, None
    if not ident.isdigit():
        what = "[BUS:]ID or all" if allow_all else "[BUS:]ID"
        raise ValueError(f"{text!r}: expected {what}, e.g. 3 or body:3")
    return bus or None, int(ident)


def parse_position(text: str) -> dict:
    """``2048`` → ticks; ``30deg`` / ``-12.5deg`` → degrees from the middle of the turn."""
    if re.fullmatch(r"[+-]?\d+", text):
        return {"ticks": int(text)}
    m = _DEG.match(text)
    if not m:
        raise ValueError(f"position {text!r}: expected integer ticks (e.g. 2048) or degrees "
                         "from the middle of the turn with a deg suffix (e.g. 30deg, -12.5deg)")
    return {"deg": float(m[1])}


def _parse_params(items: list[str]) -> dict:
    params = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"fault parameter {item!r}: expected KEY=VALUE, e.g. delay_s=0.01")
        try:
            params[key] = json.loads(value)
        except json.JSONDecodeError:
            params[key] = value  # a bare word, e.g. kind=overload
    return params


def _name(bus: str | None, servo_id: int) -> str:
    return f"{bus}:{servo_id}" if bus else str(servo_id)


def _move(args) -> int:
    from driver.simcontrol import SimControl

    bus, servo_id = parse_target(args.target)
    position = parse_position(args.position)
    with SimControl(args.socket) as sim:
        present = sim.request("move", id=servo_id, bus=bus, **position)["present_position"]
    print(f"{_name(bus, servo_id)} present_position {present}")
    return 0


def _inject(args) -> int:
    from driver.simcontrol import SimControl

    bus, servo_id = parse_target(args.target, allow_all=True)
    with SimControl(args.socket) as sim:
        sim.inject(args.fault, servo_id, bus=bus, **_parse_params(args.params))
    return 0


def _clear(args) -> int:
    from driver.simcontrol import SimControl

    bus, servo_id = parse_target(args.target, allow_all=True)
    with SimControl(args.socket) as sim:
        sim.clear(servo_id, bus=bus)
    return 0


def parse_slot(text: str) -> tuple[str | None, int | None]:
    """``[BUS:]@N`` (or ``[BUS:]all``) → (bus or None, slot N or None for all)."""
    bus, _, place = text.rpartition(":")
    if place == "all":
        return bus or None, None
    if not re.fullmatch(r"@[1-9]\d*", place):
        raise ValueError(f"{text!r}: expected [BUS:]@N (the Nth servo, as `sim state` lists "
                         "them) or all, e.g. @2 or body:@2")
    return bus or None, int(place[1:])


def _plug(args) -> int:
    from driver.simcontrol import SimControl

    bus, slot = parse_slot(args.target)
    with SimControl(args.socket) as sim:
        (sim.plug if args.plugged else sim.unplug)(slot, bus=bus)
    return 0


def _peek(args) -> int:
    from driver.simcontrol import SimControl

    bus, servo_id = parse_target(args.target)
    with SimControl(args.socket) as sim:
        print(sim.peek(servo_id, args.field, bus=bus))
    return 0


def _poke(args) -> int:
    from driver.simcontrol import SimControl

    bus, servo_id = parse_target(args.target)
    with SimControl(args.socket) as sim:
        sim.poke(servo_id, args.field, args.value, bus=bus)
    return 0


_COLUMNS = (("id", "id"), ("model", "model"), ("baud", "baudrate"), ("torque", "torque_enable"),
            ("mode", "operating_mode"), ("present", "present_position"),
            ("goal", "goal_position"), ("load", None), ("temp", "present_temperature"),
            ("moving", "moving"), ("error", "hardware_error"), ("faults", None))


def _state(args) -> int:
    from driver.simcontrol import SimControl

    with SimControl(args.socket) as sim:
        state = sim.state()
    if args.json:
        print(json.dumps(state, indent=2))
        return 0
    for name, bus in state["buses"].items():
        print(f"bus {name}: {bus['protocol']} at {bus['baudrate']} bps on {bus['port']}")
        rows = [[head for head, _ in _COLUMNS]]
        for s in bus["servos"]:
            faults = [f for f in ("unplugged", "absent", "corrupt_reply", "blocked")
                      if s.get(f)]
            if s.get("delay_reply_s"):
                faults.append(f"delay_reply {s['delay_reply_s']:g} s")
            load = s.get("present_load", s.get("present_current", ""))
            rows.append([str(s.get(key, "")) if key else "" for _, key in _COLUMNS])
            rows[-1][7] = str(load)
            rows[-1][-1] = ",".join(faults) or "-"
            rows[-1][10] = f"0x{s['hardware_error']:02x}" if s["hardware_error"] else "-"
        widths = [max(len(r[k]) for r in rows) for k in range(len(_COLUMNS))]
        for r in rows:
            print("  " + "  ".join(cell.rjust(w) for cell, w in zip(r, widths, strict=True)))
    return 0

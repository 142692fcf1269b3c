"""``spatialkey teach``: pose the figure by hand and capture key poses at cursor positions."""

from __future__ import annotations

import contextlib
import signal
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from driver import osc_out, signals
from driver.hosts.run import add_arguments as zenoh_arguments
from driver.stage import add_view_arguments

if TYPE_CHECKING:
    from driver.profile import Profile


def register(sub) -> None:
    p = sub.add_parser(
        "teach", help="capture key poses by posing the figure by hand",
        description="Torque goes off on the joints being taught; pose them by hand, move the "
                    "cursor, and capture (Enter, or the input's set_key button). Every change "
                    "is saved at once. The commands are shown at the start (with --input "
                    "keyboard, single keys: u undo, m move, r rename, l list, q quit, "
                    "e e-stop).")
    p.add_argument("profile", metavar="PROFILE", help="rig profile (TOML)")
    p.add_argument("keys", metavar="KEYS", help="keyframe file (JSON), created if missing")
    p.add_argument("--joints", metavar="J1,J2", help="teach only these joints, and the [root] "
                   "servos if 'root' is named (default: all joints of the key set and the root; "
                   "a new set covers these joints)")
    p.add_argument("--input", metavar="SPEC", help="cursor input (as for perform)")
    p.add_argument("--sim", action="store_true",
                   help="run against the simulator, no hardware; with --input keyboard the keys "
                        "[ ] choose a servo and , . < > move it by hand")
    p.add_argument("--control", metavar="SOCKET",
                   help="with --sim: the simulator's control socket path (default: a temporary "
                        "one; `spatialkey sim move SOCKET ...` poses it from another terminal)")
    add_view_arguments(p)
    osc_out.add_arguments(p)
    zenoh_arguments(p)
    p.set_defaults(func=_run)


def _run(args) -> int:
    from driver.cli.perform import phases
    from driver.profile import load_profile
    from driver.teach import ROOT, TeachSession, run_teach, taught_keys

    profile = load_profile(args.profile)
    joints = [j.strip() for j in args.joints.split(",")] if args.joints else None
    for joint in joints or ():
        if not (joint == ROOT and profile.root is not None):
            profile.joint(joint)  # a clear error naming the profile for an unknown joint
    if args.control and not args.sim:
        raise ValueError("--control is for --sim (the simulator's control socket)")
    taught_keys(profile, args.keys, joints)  # the key file read and checked before anything
    if args.control:
        from spatialkey.files import check_writable

        check_writable(args.control, "listen on")  # the simulator's socket goes there
    # The loop's imports (numba and the rest: most of a second of CPU) after the files are
    # checked, so a wrong path or a bad file costs little.
    from driver.errors import BusError
    from driver.hosts.run import hosts_for, loop_sleep
    from driver.hosts.teach import teach_publisher
    from driver.live import torque_text
    from driver.session import connected_rig, layer_name, open_input
    from driver.stage import teach_view

    # The input first: a missing device fails before a bus or simulator is started.
    with contextlib.ExitStack() as stack:
        hosts = hosts_for(stack, args, profile.name)  # before the input: --input zenoh
        source = stack.enter_context(open_input(args.input, profile,
                                                layers=[layer_name(args.keys, [])]))
        if hosts is not None:
            source = hosts.wrap([source])[0]  # the Zenoh e-stops: the input's estop
        control = args.control
        if args.sim and control is None and (source.kind == "keyboard"
                                              or getattr(args, "view", None) is not None):
            # The posing keys and the stage's servo sliders move the simulated servos by
            # hand, through the simulator's control channel; other inputs have none.
            control = str(Path(stack.enter_context(
                tempfile.TemporaryDirectory(prefix="spatialkey-"))) / "sim.sock")
        profile, bus = stack.enter_context(connected_rig(profile, sim=args.sim, control=control,
                                                         say=phases("teach")))
        session = TeachSession(profile, bus, args.keys, joints)
        poser = None
        if control is not None:
            from driver.bringup.posing import Poser
            from driver.simcontrol import SimControl

            print(f"simulator control socket: {control}", flush=True)
            poser = Poser(stack.enter_context(SimControl(control)), profile,
                          taught_servos(profile, session))
        source = teach_view(session, source, args, sim_control=control)
        source = feedback = osc_out.teach_feedback(args, session, source)
        source = published = teach_publisher(hosts, session, source)
        if hosts is not None:
            stack.callback(published.close)
        event, stop = "fault", None
        try:
            session.begin()  # inside: a stop while it switches torque still ends by the policy
            event = run_teach(session, source, poser=poser, sleep=loop_sleep(hosts))
        except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM, SIGHUP (driver.signals)
            event, stop = "interrupt", getattr(exc, "signum", signal.SIGINT)
        except OSError as exc:
            # A closed terminal sends SIGHUP and fails the writes to it: a print can meet
            # the dead terminal just before the signal's handler runs. The stop is the
            # signal's (a bus error stays a fault).
            if isinstance(exc, BusError) or signals.received() is None:
                raise
            event, stop = "interrupt", signals.received()
        finally:
            with signals.holding():  # a second signal cannot cut the policy short
                action, unreached = session.end(event)
                said = f" ({signals.describe(stop)})" if stop else ""
                unreached = f"; {unreached}" if unreached else ""
                signals.printed(f"teach: {event}{said}; {torque_text(action)}{unreached}")
                signals.printed(session.listing())
                if isinstance(feedback, osc_out.TeachFeedback):
                    feedback.finish(event)
                if hosts is not None:
                    published.finish(event, f"{torque_text(action)}{unreached}")
    stop = stop or signals.received()
    return signals.exit_status(stop) if stop else 0


def taught_servos(profile: Profile, session) -> list[str]:
    """The servos a hand moves in teach: those of the taught joints, then the root's."""
    names = [s for j in session.taught for s in profile.joint(j).servos]
    return names + [s for s in session.limp if s not in names and s not in session.taught]

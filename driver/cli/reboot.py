"""``spatialkey reboot PROFILE [SERVO ...] [--sim]``: clear latched hardware errors.

A servo that latched an overload, overheating or input-voltage error cuts its
torque and refuses to turn it back on until it is rebooted. This reads every
servo's hardware error status and REBOOTs the ones that report one (or the
servos and joints named), waits for each to answer again, and reads it back to
show the error is gone. Torque is off after a reboot; `perform` and `teach`
turn it on again. Protocol 1.0, Feetech STS and SCS servos have no REBOOT instruction
(Feetech's RESET would wipe the calibration): for those it says so and asks for a power
cycle. Exit
status 1 when any servo is left with an error (or silent).
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from driver.profile import Profile


def register(sub) -> None:
    p = sub.add_parser(
        "reboot", help="reboot servos to clear a latched hardware error (overload, heat, voltage)",
        description="Reboot every servo that reports a latched hardware error, or the servos "
                    "and joints named, and check the error is gone. Only Dynamixel Protocol 2.0 "
                    "(X series) has a REBOOT instruction: Protocol 1.0 (AX, MX), Feetech STS and "
                    "Feetech SCS servos are named with their error, to be power-cycled.")
    p.add_argument("profile", metavar="PROFILE", help="rig profile (TOML)")
    p.add_argument("servos", metavar="SERVO", nargs="*",
                   help="servo or joint names (default: every servo with a hardware error)")
    p.add_argument("--sim", action="store_true", help="run against the simulator, no hardware")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from driver.errors import BusError
    from driver.profile import load_profile
    from driver.protocols import get_protocol
    from driver.session import connected_rig

    profile = load_profile(args.profile)
    named = _servo_names(profile, args.servos)
    with connected_rig(profile, sim=args.sim) as (profile, rig):
        feedback, silent = _read(rig, named or None)
        failed = list(silent)
        for name in silent:
            _say(profile, name, "does not answer; check its power and cable", error=True)
        targets = named or [n for n, fb in feedback.items() if fb.hardware_error]
        targets = [n for n in targets if n in feedback]
        if not targets and not failed:
            print("no servo reports a hardware error; nothing to reboot")
            return 0
        rebooted = []
        for name in targets:
            bits = feedback[name].hardware_error
            protocol = get_protocol(profile.bus(profile.servo(name).bus).protocol)
            if not protocol.reboot:
                if bits:
                    failed.append(name)
                    _say(profile, name, f"{_faults(rig, name, bits)}; {protocol.label} "
                         "servos have no REBOOT instruction: remove the cause, then power-cycle "
                         "the servo", error=True)
                else:
                    _say(profile, name, f"no hardware error ({protocol.label} servos "
                         "cannot be rebooted over the bus)")
                continue
            try:
                rig.reboot(name)
            except BusError as exc:
                failed.append(name)
                print(f"spatialkey reboot: {exc}", file=sys.stderr)
                continue
            rebooted.append(name)
        after, silent = _read(rig, rebooted) if rebooted else ({}, [])
        for name in rebooted:
            if name in silent:
                failed.append(name)
                _say(profile, name, "silent after the reboot; check its power", error=True)
            elif after[name].hardware_error:
                failed.append(name)
                _say(profile, name, f"still {_faults(rig, name, after[name].hardware_error)}; "
                     "remove the cause (load, heat, supply voltage) and try again", error=True)
            else:
                _say(profile, name, "rebooted, no hardware error (torque is off)")
    return 1 if failed else 0


def _servo_names(profile: Profile, names: list[str]) -> list[str]:
    """Servo names for servo or joint names, in profile order; unknown ones are errors."""
    from driver.errors import ProfileError

    joints = {j.name: j.servos for j in profile.joints}
    servos = [s.name for s in profile.servos]
    wanted: set[str] = set()
    for name in names:
        if name not in joints and name not in servos:
            raise ProfileError(f"no servo or joint named {name!r}; servos: {', '.join(servos)}; "
                               f"joints: {', '.join(joints)}", path=str(profile.path))
        wanted.update(joints.get(name, (name,)))
    return [s.name for s in profile.servos if s.name in wanted]


def _read(rig, names):
    """({servo: Feedback} of those that answered, [servos among `names` that did not])."""
    from driver.bus import FeedbackFault, FeedbackTimeout

    asked = names or [s.name for s in rig.profile.servos]
    try:
        feedback = rig.read_feedback(names)
    except (FeedbackFault, FeedbackTimeout) as exc:  # faults are the point here: read on
        feedback = exc.by_name
    return feedback, [n for n in asked if n not in feedback]


def _say(profile: Profile, name: str, message: str, error: bool = False) -> None:
    servo = profile.servo(name)
    print(f"bus {servo.bus!r} servo {servo.id} ({name}): {message}",
          file=sys.stderr if error else sys.stdout)


def _faults(rig, name: str, bits: int) -> str:
    table = rig.buses[rig.profile.servo(name).bus].table
    return f"hardware error {', '.join(table.fault_names(bits)) or hex(bits)}"

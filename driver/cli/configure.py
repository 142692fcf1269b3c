"""``spatialkey configure PROFILE [--sim] [--yes]``: make the servos' own settings match
the profile.

`perform`, `teach`, `play` and `demo` refuse to start when a servo holds settings
that make goals mean something other than the profile thinks (see
`driver.bus.servoconfig` and docs/safety.md), and name this command as the fix.
It reads every servo's settings, shows per servo each register it would change
(old → new, and why), asks before writing (``--yes`` skips the question; with no
terminal to ask on it writes nothing), then, servo by servo with torque off,
writes them (EEPROM behind its guard: Dynamixel's Torque Enable, Feetech's Lock,
which is set back to 1 after), reads everything back and reports. Besides what
the start refuses, it sets the position limits to exactly the profile's range,
so the servo enforces it too, and Return Delay Time to 0. RAM settings it writes
(Dynamixel's Status Return Level, Bus Watchdog, Profile Velocity; Feetech's Torque
Limit, Goal Speed) last until the servo's next power cycle, where they return to
their power-on values, which are the ones the profile needs.

Every servo it writes to ends with torque off, however it ends (an exception
or Ctrl-C included; a Feetech Lock opened is closed again); the others are not
touched. Exit status 0 when every
servo reads back as the profile needs, 1 otherwise.
"""

from __future__ import annotations

import contextlib
import sys


def register(sub) -> None:
    p = sub.add_parser(
        "configure", help="write the servos' own settings (mode, limits, offset ...) to match "
                          "the profile",
        description="Read every servo's settings, show each register that differs from what "
                    "the profile needs (old -> new), ask, then write them with torque off and "
                    "read them back.")
    p.add_argument("profile", metavar="PROFILE", help="rig profile (TOML)")
    p.add_argument("--sim", action="store_true", help="run against the simulator, no hardware")
    p.add_argument("--yes", action="store_true", help="write without asking")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from driver.bus import RigBus
    from driver.profile import load_profile
    from driver.simlaunch import simulated_ports

    profile = load_profile(args.profile)
    with contextlib.ExitStack() as stack:
        if args.sim:
            profile = stack.enter_context(simulated_ports(profile))
        rig = stack.enter_context(RigBus(profile, check_settings=False))
        plan = _plan(rig)
        todo = [item for item in plan if item.changes]
        for item in todo:
            _show(item)
        matching = len(plan) - len(todo)
        if not todo:
            print(f"all {len(plan)} servos already hold what the profile needs; nothing to write")
            return 0
        if matching:
            print(f"({matching} other servo{'s' if matching > 1 else ''} already match"
                  f"{'es' if matching == 1 else ''} the profile)")
        if not _confirm(args.yes, len(todo)):
            print("nothing written")
            return 1
        touched: dict[tuple[str, int], list] = {}
        try:
            while todo:
                for item in todo:
                    touched.setdefault((item.bus.name, item.servo_id), []).append(item)
                    item.bus.write_settings(item.servo_id, {r: new for r, (_, new) in
                                                            item.changes.items()},
                                            replies=item.replies)
                # A servo that answered no READ does now: what else it needs, written too.
                todo = [i for i in _plan(rig, [t for t in todo if not t.readable]) if i.changes]
                for item in todo:
                    _show(item)
        finally:
            _torque_off(rig, [items[0] for items in touched.values()])
        return _read_back(rig, list(touched.values()))


class _Item:
    """One servo's part of the plan."""

    def __init__(self, bus, servo_id, settings, findings):
        from driver.bus.servoconfig import changes
        from driver.protocols import get_protocol

        self.bus, self.servo_id, self.findings = bus, servo_id, findings
        self.changes = changes(findings)
        level, needed = get_protocol(bus.protocol).status_level
        self.readable = settings is not None
        self.replies = self.readable and settings[level] >= needed
        self.torque_on = settings is None or bool(settings["torque_enable"])
        self.name = f"bus {bus.name!r} servo {servo_id} ({bus.servo_name(servo_id)})"


def _plan(rig, only: list[_Item] | None = None) -> list[_Item]:
    """Every servo's plan (or only those of `only`)."""
    plan = []
    for bus in rig.buses.values():
        ids = None if only is None else [i.servo_id for i in only if i.bus is bus]
        if ids == []:
            continue
        settings = bus.read_settings(ids)
        for servo_id, findings in bus.review_settings(settings).items():
            plan.append(_Item(bus, servo_id, settings[servo_id], findings))
    return plan


def _show(item: _Item) -> None:
    print(f"{item.name}:")
    if item.torque_on:
        print("  torque is (or may be) on: it goes off first, the servo goes limp")
    if not item.readable:
        print("  its other settings can be read once it answers; what they need is written too")
    for f in item.findings:
        if f.value == f.target:
            continue
        old = "?" if f.value is None else f.value
        why = f"  ({f.why})" if f.why else ""
        print(f"  {f.label} ({f.address}): {old} -> {f.target}{why}")


def _confirm(yes: bool, count: int) -> bool:
    if yes:
        return True
    if not sys.stdin.isatty():
        raise ValueError("nothing written: there is no terminal to ask on; run it again with "
                         "--yes to write these changes")
    try:
        answer = input(f"write these settings into {count} servo{'s' if count > 1 else ''}, "
                       "torque off? [y/N] ")
    except EOFError:
        return False
    return answer.strip().lower() in ("y", "yes")


def _torque_off(rig, todo: list[_Item]) -> None:
    """Best effort, every servo it wrote to: they end with torque off whatever happened."""
    from driver.errors import BusError

    with contextlib.suppress(BusError):
        rig.set_torque([i.bus.servo_name(i.servo_id) for i in todo], False)


def _read_back(rig, touched: list[list[_Item]]) -> int:
    """Read every servo written to again: each register as written, nothing refused."""
    from driver.bus.servoconfig import REFUSE

    failed = 0
    for bus in {items[0].bus for items in touched}:
        mine = [items for items in touched if items[0].bus is bus]
        settings = bus.read_settings([items[0].servo_id for items in mine])
        reviews = bus.review_settings(settings)
        for items in mine:
            first = items[0]
            values = settings[first.servo_id]
            written = {r: new for item in items for r, (_, new) in item.changes.items()}
            wrong = [f"{r} reads {None if values is None else values[r]}, not {new}"
                     for r, new in written.items() if values is None or values[r] != new]
            left = [f for f in reviews[first.servo_id] if f.severity == REFUSE]
            if wrong or left:
                failed += 1
                detail = "; ".join(wrong + [str(f) for f in left])
                print(f"{first.name}: not as the profile needs after writing: {detail}",
                      file=sys.stderr)
            else:
                print(f"{first.name}: {len(written)} register{'s' if len(written) != 1 else ''}"
                      " written and read back; torque off")
    return 1 if failed else 0

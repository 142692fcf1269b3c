"""Teach mode: pose the figure by hand, capture key poses at cursor positions.

Owns `TeachSession` (the edits: capture, replace, delete nearest, move,
rename, undo; each saved atomically the moment it is made, so a crash loses
nothing) and `run_teach`, the interactive loop that polls the input for the
cursor and its buttons and reads line commands from the terminal.

Capture is the live loop run backwards: present ticks (one sync read) →
servo angles → joint rotations (`TickMath.pose_from_ticks`) → a keyframe at the
current cursor; the root translation comes from the `[root]` servos the same
way. The joints being taught (and the root's servos, unless ``--joints``
leaves out ``root``) have torque off so a hand can move them; the other
servos keep torque and hold. A capture is refused, with what to do, when a
taught servo is still moving (two reads `SETTLE_S` apart), when the pose is one
the servos cannot reach inside their limits (the live loop would stop at the
limit, so the key would never be shown), and when the cursor is outside the
profile's `[cursor]` box (no input could reach the key). An edit the disk refuses
(full, read-only) is refused too: the file and the session keep what they had.

Every ending applies the profile's torque policy to every servo that answers and
names those that do not (`TeachSession.end`).
"""

from __future__ import annotations

import math
import os
import select
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from driver.errors import BusError, RigError
from spatialkey import Keyframe, KeyframeError, KeyframeSet

if TYPE_CHECKING:
    from driver.profile import Profile

CURSOR_EVERY_S = 0.25
#: A key's cursor is stored to this many decimals (the display shows 3).
CURSOR_DECIMALS = 6
#: In cursor units: half the shown resolution, so where the cursor comes to rest is shown.
CURSOR_MOVED = 0.0005
#: A capture reads the servos twice this far apart; a taught servo that moved more than
#: STILL_DEG between them is still being moved (a hand holding a pose still jitters far less).
SETTLE_S = 0.05
STILL_DEG = 1.0
#: How far past a limit a captured servo may read (a tick or two of the encoder, a horn
#: resting on its stop) before the pose counts as unreachable.
LIMIT_SLACK_DEG = 0.5
ROOT = "root"  # the name `--joints` takes for the [root] servos

HELP = """commands (then Enter); a bound input button does the same:
  Enter | a [NAME]   capture the pose as a key at the cursor (set_key button;
                     at an existing key's place, press it again to replace that key)
  r                  replace the key at the cursor's position with the pose
  d                  delete the key nearest the cursor (delete_key button)
  m NAME             move key NAME to the cursor
  n OLD NEW          rename a key
  u                  undo the last change
  l                  list the keys
  w                  where: the cursor and the key nearest it
  q                  quit (torque stays as the profile's on_exit says)"""

KEYBOARD_HELP = """keys (the terminal steers the cursor: arrows x/y, PgUp/PgDn z; with Shift a fine
step, with Ctrl or Alt a coarse one):
  space | Enter      capture the pose as a key at the cursor (again at an existing
                     key's place: replace that key)
  Delete | Backspace delete the key nearest the cursor
  m                  move the key nearest the cursor to the cursor
  r                  rename the key nearest the cursor (type the name, then Enter)
  u                  undo the last change
  l                  list the keys
  w                  where: the cursor and the key nearest it
  q                  quit (torque as the profile's on_exit says)
  e                  e-stop (torque as the profile's on_fault says)"""


class CaptureRefused(RigError, ValueError):
    """A capture or edit not made (a key the figure cannot show, or one the disk refused);
    says what to do."""


class NotSaved(CaptureRefused):
    """An edit the disk refused (full, read-only, no permission): nothing changed, neither
    the key file nor the session's keys; the same edit can be made again."""


class DuplicatePosition(CaptureRefused):
    """A capture at an existing key's position. `existing` names that key."""

    def __init__(self, existing: str, cursor):
        self.existing = existing
        super().__init__(f"key {existing!r} is already at this cursor position "
                         f"{np.round(cursor, 3).tolist()}; press r to replace it with this "
                         "pose, or move the cursor")


def taught_keys(profile: Profile, keys_path: str | Path, joints: Sequence[str] | None = None
                ) -> tuple[KeyframeSet, tuple[str, ...], bool]:
    """(the key set, the joints taught, whether the `[root]` servos are) for teaching the
    file `keys_path` on `profile`: its keys (a new set if there is no file), checked to fit
    the profile and `joints`, and the file checked writable. `teach` calls it before a
    simulator starts or a bus opens, so a wrong file costs nothing."""
    from spatialkey.files import check_writable

    path = Path(keys_path)
    named = None if joints is None else tuple(joints)
    teach_root = profile.root is not None and (named is None or ROOT in named)
    picked = None if named is None else tuple(j for j in named if j != ROOT)
    keys = (KeyframeSet.load(path) if path.exists()
            else KeyframeSet(tuple(picked or (j.name for j in profile.joints))))
    check_writable(path, "save keys to")  # every edit is saved at once
    known = {j.name for j in profile.joints}
    unknown = [j for j in keys.joints if j not in known]
    if unknown:
        raise KeyframeError(f"{path}: joint(s) {', '.join(unknown)} are not in profile "
                            f"{profile.path}; its joints are {', '.join(sorted(known))}")
    taught = keys.joints if picked is None else picked
    outside = [j for j in taught if j not in keys.joints]
    if outside:
        raise KeyframeError(f"{path}: cannot teach joint(s) {', '.join(outside)}: the "
                            f"key set covers {', '.join(keys.joints)}")
    return keys, tuple(taught), teach_root


class TeachSession:
    """A keyframe file being taught on a connected `RigBus`. Every edit saves at once.

    `joints`: the joints to teach (default: all of the key set's); ``"root"`` among
    them teaches the profile's `[root]` servos too (taught by default)."""

    def __init__(self, profile: Profile, bus, keys_path: str | Path, joints: Sequence[str] | None = None,
                 *, sleep: Callable[[float], None] = time.sleep):
        self.profile, self.bus, self.path, self._sleep = profile, bus, Path(keys_path), sleep
        from driver.tickmath import TickMath  # here: `taught_keys` needs none of the loop's

        self.keys, self.taught, self.teach_root = taught_keys(profile, self.path, joints)
        self.rig = TickMath(profile, [])
        root_servos = profile.root.servos if self.teach_root else ()
        # Servo and joint names as `RigBus.set_torque` takes them: what the hand moves.
        self.limp = tuple(self.taught) + tuple(root_servos)
        self._checked = [self.rig.index[s] for j in self.taught
                         for s in profile.joint(j).servos] + [self.rig.index[s]
                                                              for s in root_servos]
        # Without a [cursor] box the live loop fits its box around the keys: any place goes.
        box = profile.cursor_box
        self.box = None if box is None else (np.asarray(box[0]), np.asarray(box[1]))
        # (the keys before an edit, what the edit was), for undo
        self.history: list[tuple[KeyframeSet, str]] = []
        #: Told of every edit once saved: (its kind: capture, replace, delete, move, rename,
        #: undo; the key's name, None for an undo; what it was, as undo names it).
        self.on_edit: list[Callable[[str, str | None, str], None]] = []
        self._watched: tuple[float, dict[str, int]] | None = None  # (when, the last read)

    def watched_positions(self, now_s: float, max_age_s: float) -> dict[str, int]:
        """Present positions for what watches the session (the stage, ``--osc-out``,
        ``--zenoh``): the last such read if under `max_age_s` old at `now_s`, else a new
        one, so watchers whose frames fall together share a read. Raises as
        `read_positions` does (a ServoTimeoutError a busy host caused)."""
        last = self._watched
        if last is not None and 0.0 <= now_s - last[0] < max_age_s:
            return last[1]
        present = self.bus.read_positions()
        self._watched = (now_s, present)
        return present

    def begin(self) -> None:
        """Torque off on the taught joints (back-drivable); the others hold where they are
        (goal := present first, so turning their torque on cannot make them jump). Goals go
        to the held servos only: with Drive Mode bit 3 (Torque On by Goal Update) a goal
        written to a limp servo would turn its torque back on under the hand."""
        self.bus.set_torque(self.limp, False)
        held = [j.name for j in self.profile.joints if j.name not in self.taught]
        if self.profile.root is not None and not self.teach_root:
            held += self.profile.root.servos
        if held:
            self.bus.write_goals(self.bus.read_positions(held))
            self.bus.set_torque(held, True)

    def end(self, event: str) -> tuple[str, str]:
        """Apply the profile's torque policy for `event` (``exit``, ``estop``, ``interrupt``,
        ``fault``) to every servo that answers: ``hold`` stiffens the taught joints where
        the hand left them, and every other servo too (a `begin` stopped part way may have
        left some of them limp), each with goal := present first, so a servo whose position
        cannot be read gets no torque on. Returns (the action, what it could not do: the
        servos, by bus and id, that did not answer or refused; "" when none)."""
        action = self.profile.safety.action_for(event)
        failed: dict[str, BaseException] = {}
        targets = None  # every servo
        if action == "hold":
            try:
                present = self.bus.read_positions()
            except BusError as exc:  # a silent servo, a vanished port: hold the others
                present = getattr(exc, "by_name", {})
                failed = {s.name: exc for s in self.profile.servos if s.name not in present}
            targets = []
            for bus in self.profile.buses:  # a bus whose goals fail keeps its torque as is
                goals = {s.name: present[s.name] for s in self.profile.servos_on(bus.name)
                         if s.name in present}
                try:
                    if goals:
                        self.bus.write_goals(goals)
                    targets += goals
                except BusError as exc:
                    failed |= dict.fromkeys(goals, exc)
        if targets != []:
            try:
                self.bus.set_torque(targets, action == "hold")
            except BusError as exc:
                failed |= getattr(exc, "failures", None) or dict.fromkeys(
                    targets or self.rig.servo_names, exc)
        from driver.live import unreached

        # Teach cannot tell which servos were on before it (a perform may have held them).
        return action, unreached(self.profile, failed, action, self.rig.servo_names)

    def _present_ticks(self) -> np.ndarray:
        present = self.bus.read_positions()
        return np.array([present[n] for n in self.rig.servo_names], dtype=float)

    def still_ticks(self) -> np.ndarray:
        """Present ticks (N,) of a figure held still: two reads `SETTLE_S` apart agree on
        every taught servo to `STILL_DEG`, else `CaptureRefused` names the one moving."""
        first = self._present_ticks()
        self._sleep(SETTLE_S)
        ticks = self._present_ticks()
        moved = np.abs(self.rig.ticks_to_angles(ticks) - self.rig.ticks_to_angles(first))
        worst = max(self._checked, key=lambda i: moved[i], default=None)
        if worst is not None and moved[worst] > STILL_DEG:
            raise CaptureRefused(f"servo {self.rig.servo_names[worst]!r} is still moving "
                                 f"({moved[worst]:.1f}° in {SETTLE_S * 1e3:.0f} ms); hold the "
                                 "pose still, then capture again")
        return ticks

    def present_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(rotations (J, 3, 3) in the set's joint order, root (3,)) the figure shows now,
        checked reachable: the servo angles the live loop would solve for it are inside
        the servos' limits."""
        ticks = self.still_ticks()
        rotations, root = self.rig.pose_from_ticks(ticks, self.keys.joints)
        present_deg = self.rig.ticks_to_angles(ticks)
        # The angles themselves go into the key too (its angles_deg hint): the rotation
        # alone does not say which of a 3-axis chain's two branches the figure was on.
        self.captured_deg = {
            name: [round(float(present_deg[self.rig.index[s]]), 4)
                   for s in self.profile.joint(name).servos]
            for name in self.keys.joints}
        # The root's servos and angle-space joints: as read.
        taught = [j for j, name in enumerate(self.keys.joints) if name in self.taught]
        solved = self.rig.angles_for_pose(rotations[taught], [self.keys.joints[j] for j in taught],
                                          present_deg)
        for i in self._checked:
            low, high = self.rig.min_deg[i], self.rig.max_deg[i]
            if not low - LIMIT_SLACK_DEG <= solved[i] <= high + LIMIT_SLACK_DEG:
                name = self.rig.servo_names[i]
                raise CaptureRefused(
                    f"servo {name!r} is at {solved[i]:.1f}°, outside its limits {low:g}..{high:g}° "
                    f"({self.profile.path}, servos.{name}): the figure could not show this pose. "
                    "Move it inside, or widen min_deg/max_deg in the profile")
        return rotations, root

    def _inside_box(self, cursor) -> np.ndarray:
        # A key goes where the performer put it, without float dust (0.30000000000000004).
        cursor = np.round(np.asarray(cursor, dtype=float), CURSOR_DECIMALS)
        if self.box is None:
            return cursor
        low, high = self.box
        if cursor.shape != (3,) or not np.all((low <= cursor) & (cursor <= high)):
            raise CaptureRefused(f"cursor {np.round(cursor, 3).tolist()} is outside the cursor "
                                 f"box {low.tolist()}..{high.tolist()} of {self.profile.path} "
                                 "([cursor] box_min/box_max): no input could reach a key there")
        return cursor

    def _commit(self, keys: KeyframeSet, what: str, edit: str, name: str) -> KeyframeSet:
        self._save(keys, what)
        self.history.append((self.keys, what))
        self.keys = keys
        self._told(edit, name, what)
        return keys

    def _told(self, edit: str, name: str | None, what: str) -> None:
        for tell in self.on_edit:
            tell(edit, name, what)

    def _save(self, keys: KeyframeSet, what: str) -> None:
        """Save `keys` atomically; a disk that refuses (full, read-only, no permission) is
        `NotSaved`: the file keeps what it had, and so does the session."""
        try:
            keys.save(self.path)
        except OSError as exc:
            # The atomic writer's own messages name the file; the OS's (a full disk) do not.
            reason = f"{self.path}: {exc.strerror}" if exc.strerror else str(exc)
            raise NotSaved(f"{what} was not saved: {reason}. Nothing was lost: {self.path} "
                           "is as it was and the session goes on; free some space or make "
                           "the folder writable, then do it again") from None

    def same_place(self, cursor) -> str | None:
        """The key already at `cursor`'s position (too close for the RBF), if any."""
        key = self.keys.key_at(cursor)
        return None if key is None else key.name

    def capture(self, cursor, name: str | None = None, replace: bool = False) -> str:
        """Add the present pose as a key at `cursor`; with `replace`, overwrite the key there.
        Raises `DuplicatePosition` (without changing anything) if one is there already, and
        `CaptureRefused` for a pose still moving or out of reach, or a cursor off the box."""
        cursor = self._inside_box(cursor)
        existing = self.same_place(cursor)
        if existing is not None and not replace:
            raise DuplicatePosition(existing, cursor)
        rotations, root = self.present_pose()
        if existing is None:
            name = name or self._fresh_name()
            self._commit(self.keys.add(name, cursor, rotations, root=root,
                                       angles_deg=self.captured_deg),
                         f"the capture of {name} at {_place(cursor)}", "capture", name)
            return name
        # Replace in place: the key keeps its slot in the file and its extra fields.
        old = self.keys.get(existing)
        new = Keyframe(name or existing, cursor, root, rotations, old.extra, self.captured_deg,
                       old.as_read)  # what the new pose leaves as it was is written as read
        self._commit(KeyframeSet(self.keys.joints, tuple(new if k is old else k
                                                         for k in self.keys.keys),
                                 self.keys.extra), f"the new pose of {existing}", "replace",
                     new.name)
        return new.name

    def delete_nearest(self, cursor) -> str:
        name = self.keys.nearest(cursor).name
        self._commit(self.keys.remove(name), f"the deletion of {name}", "delete", name)
        return name

    def move(self, name: str, cursor) -> None:
        cursor = self._inside_box(cursor)
        self._commit(self.keys.move(name, cursor), f"the move of {name} to {_place(cursor)}",
                     "move", name)

    def rename(self, old: str, new: str) -> None:
        self._commit(self.keys.rename(old, new), f"the rename of {old} to {new}", "rename", new)

    def undo(self) -> str | None:
        """Back to before the last change (saved too); what was undone (``the capture of
        key3 at (...)``), or None if there is nothing to undo."""
        if not self.history:
            return None
        previous, what = self.history[-1]
        self._save(previous, f"the undo of {what}")
        self.history.pop()
        self.keys = previous
        self._told("undo", None, what)
        return what

    def _fresh_name(self) -> str:
        taken = set(self.keys.names)
        return next(f"key{i}" for i in range(1, len(taken) + 2) if f"key{i}" not in taken)

    def where(self, cursor) -> str:
        """The cursor, and the key nearest it."""
        text = "cursor (" + ", ".join(f"{v:+.3f}" for v in cursor) + ")"
        if not self.keys.keys:
            return text
        key = self.keys.nearest(cursor)
        return f"{text}  nearest key {key.name!r}, {np.linalg.norm(key.cursor - cursor):.3f} away"

    def listing(self) -> str:
        if not self.keys.keys:
            return f"{self.path}: no keys yet"
        rows = [f"  {k.name:<12} at ({', '.join(f'{v:+.3f}' for v in k.cursor)})"
                for k in self.keys.keys]
        return f"{self.path}: {len(rows)} key(s)\n" + "\n".join(rows)

    def command(self, line: str, cursor) -> str:
        """Apply one line command at `cursor`; the message to show."""
        words = line.split()
        verb, args = (words[0], words[1:]) if words else ("a", [])
        try:
            if verb == "a":
                name = self.capture(cursor, args[0] if args else None)
                return f"captured {name} at {_place(self.keys.get(name).cursor)}"
            if verb == "r":
                return f"replaced {self.capture(cursor, replace=True)}"
            if verb == "d":
                return f"deleted {self.delete_nearest(cursor)}"
            if verb == "m" and len(args) == 1:
                self.move(args[0], cursor)
                return f"moved {args[0]} to {_place(self.keys.get(args[0]).cursor)}"
            if verb == "n" and len(args) == 2:
                self.rename(*args)
                return f"renamed {args[0]} to {args[1]}"
            if verb == "u":
                what = self.undo()
                return f"undone: {what}" if what else "nothing to undo"
            if verb == "l":
                return self.listing()
        except (KeyframeError, CaptureRefused) as exc:
            return f"not done: {exc}"
        return f"unknown command {line.strip()!r}\n{HELP}"


def _place(cursor) -> str:
    return "(" + ", ".join(f"{v:+.3f}" for v in cursor) + ")"


def read_name(fd: int, out, prompt: str) -> str:
    """A line typed on the terminal `fd` while the keyboard cursor pauses: canonical mode
    with echo for that line, so the terminal's own editing (Backspace, Ctrl-U) works."""
    import termios

    saved = termios.tcgetattr(fd)
    mode = termios.tcgetattr(fd)
    mode[3] |= termios.ICANON | termios.ECHO
    print(prompt, end="", file=out, flush=True)
    termios.tcsetattr(fd, termios.TCSANOW, mode)
    try:
        data = b""
        while not data.endswith(b"\n"):
            chunk = os.read(fd, 1024)
            if not chunk:
                break
            data += chunk
    finally:
        termios.tcsetattr(fd, termios.TCSANOW, saved)
    return data.decode(errors="replace").strip()


class _Actions:
    """What an input's actions do in teach, one message each. A capture refused at an
    existing key's place arms a replace: the same capture again there replaces that key."""

    def __init__(self, session: TeachSession, keyboard: bool, rename_name: Callable[[str], str],
                 poser=None):
        self.session, self.keyboard, self.rename_name = session, keyboard, rename_name
        self.poser = poser  # --sim: keys that move a simulated servo by hand
        self.armed: str | None = None

    def __call__(self, action: str, cursor) -> str | None:
        if action.startswith("pose_"):
            return None if self.poser is None else self.poser.handle_action(action)
        session, armed, self.armed = self.session, self.armed, None
        if action == "set_key":
            if armed is not None and session.same_place(cursor) == armed:
                return session.command("r", cursor)
            try:
                name = session.capture(cursor)
                return f"captured {name} at {_place(session.keys.get(name).cursor)}"
            except DuplicatePosition as exc:
                self.armed = exc.existing
                return (f"not done: key {exc.existing!r} is already here; capture again to "
                        "replace it with this pose, or move the cursor")
            except (CaptureRefused, KeyframeError) as exc:
                return f"not done: {exc}"
        if action == "delete_key":
            return session.command("d", cursor)
        if action == "undo":
            return session.command("u", cursor)
        if action == "list_keys":
            return session.listing()
        if action == "where":
            return session.where(cursor)
        if action == "record" and not self.keyboard:
            return None  # a button's record: nothing is recorded in teach
        if action in ("move_key", "record"):
            if not session.keys.keys:
                return "not done: no keys yet"
            nearest = session.keys.nearest(cursor).name
            if action == "move_key":
                return session.command(f"m {nearest}", cursor)
            # The keyboard's r key: rename the nearest key, its name typed on a prompt line.
            new = self.rename_name(f"rename {nearest!r} to (Enter alone keeps it): ")
            if not new:
                return "not renamed"
            try:
                session.rename(nearest, new)
            except (KeyframeError, CaptureRefused) as exc:
                return f"not done: {exc}"
            return f"renamed {nearest} to {new}"
        return None


def run_teach(session: TeachSession, source, *, stdin=None, out=None,
              clock: Callable[[], float] = time.monotonic, poll_hz: float = 50.0,
              poser=None, sleep: Callable[[float], None] = time.sleep) -> str:
    """Poll the cursor at `poll_hz`; act on input buttons and on line commands until ``q``
    (or the input's estop); returns the event that ended it (``exit`` or ``estop``). With the
    keyboard input the terminal is the input's, so there are no line commands: its keys
    (`KEYBOARD_HELP`) do every edit, and a rename reads its name on a prompt line from
    `stdin`, the same terminal. `poser` (--sim, keyboard input): a `posing.Poser` whose keys
    move the simulated servos by hand. `sleep` waits between polls when there are no line
    commands (``--zenoh``: one an e-stop cuts short)."""
    stdin = sys.stdin if stdin is None else stdin
    out = sys.stdout if out is None else out
    keyboard = source.kind == "keyboard"
    lines = None if keyboard else stdin  # the keyboard source owns the tty
    act = _Actions(session, keyboard, lambda prompt: read_name(stdin.fileno(), out, prompt),
                   poser if keyboard else None)
    print(KEYBOARD_HELP if keyboard else HELP, file=out, flush=True)
    if poser is not None and keyboard:
        print(f"  {poser.help}", file=out, flush=True)
    period_s = 1.0 / poll_hz
    shown, shown_s = None, -math.inf
    last, last_s = None, -math.inf  # where the cursor last moved, and when
    while True:
        now_s = clock()
        state = source.poll(now_s)
        # Where the cursor is, so a key can be placed: a line once it has come to rest
        # somewhere new (`CURSOR_EVERY_S` still), not while it moves: a scripted path, a 3D
        # mouse or held arrows would scroll every line away (the commands typed, the edits'
        # messages). `w` asks for it at any time.
        moved = shown is None or np.linalg.norm(state.cursor - shown) > CURSOR_MOVED
        resting = last is not None and np.linalg.norm(state.cursor - last) <= CURSOR_MOVED
        if not resting:
            last, last_s = state.cursor.copy(), now_s
        moved = shown is None or (moved and resting and now_s - last_s >= CURSOR_EVERY_S)
        if now_s - shown_s >= CURSOR_EVERY_S and moved:
            print(session.where(state.cursor), file=out, flush=True)
            shown, shown_s = state.cursor.copy(), now_s
        for action in state.actions:
            if action == "estop":
                return "estop"
            if action == "quit":
                return "exit"
            message = act(action, state.cursor)
            if message is not None:
                print(message, file=out, flush=True)
        if lines is not None and select.select([lines], [], [], period_s)[0]:
            line = lines.readline()
            if not line or line.strip() == "q":
                return "exit"
            if line.strip() == "w":
                print(session.where(state.cursor), file=out, flush=True)
                continue
            print(session.command(line, state.cursor), file=out, flush=True)
        elif lines is None:
            sleep(period_s)

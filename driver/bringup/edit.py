"""`ProfileEdit`: change a few keys of a rig profile and nothing else.

`tomlkit` parses the file into a document that keeps every comment, blank line,
key order and number format; only the values set here are re-rendered. The new
text is checked with `load_profile` before the file is replaced (temp file +
rename, `spatialkey.files.atomic_write_text`), so a failed edit leaves the old file
and a written one always loads. `diff()` is what the commands show first.
"""

from __future__ import annotations

import difflib
import os
import tempfile
from pathlib import Path

import tomlkit
from tomlkit.exceptions import TOMLKitError

from driver.errors import ProfileError
from spatialkey.files import atomic_write_text

#: A comment saying a value is not measured yet (`spatialkey profile new` writes them).
PLACEHOLDER = "# placeholder"
# Servo keys a profile may leave out, and what leaving them out means.
OPTIONAL_DEFAULTS = {"homing_offset": 0, "drive_reverse": False}


class ProfileEdit:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self.before = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ProfileError("no such profile file; check the path (`spatialkey profile new "
                               "PORT OUT.toml` writes one from a scan)", path=str(path)) from None
        try:
            self.doc = tomlkit.parse(self.before)
        except TOMLKitError as exc:
            raise ProfileError(f"not valid TOML: {exc}; fix the syntax there",
                               path=str(path)) from None
        self.changed: dict[str, dict[str, object]] = {}

    def servo_table(self, name: str):
        servos = self.doc.get("servos")
        if servos is None or name not in servos:
            known = ", ".join(servos or ())
            raise ProfileError(f"no servo named {name!r}; the profile has: {known}",
                               path=str(self.path))
        return servos[name]

    def set_servo(self, name: str, **values) -> None:
        """Set keys of ``[servos.NAME]``, measured values all: a key the table lacks is
        added right after the table's last key (not after the blank lines and comments
        that lead into the next table), unless it is an optional key set to its default
        (`OPTIONAL_DEFAULTS`); a value set loses a ``# placeholder`` comment it had."""
        table = self.servo_table(name)
        for key, value in values.items():
            if isinstance(value, float):
                value = round(value, 1)
            if key not in table and OPTIONAL_DEFAULTS.get(key, ...) == value:
                continue
            old = table.get(key)
            old = old.unwrap() if hasattr(old, "unwrap") else old
            if key in table and old == value and type(old) is type(value):
                if _drop_placeholder(table.item(key)):  # measured where the guess was
                    self.changed.setdefault(name, {})[key] = value
                continue
            if key in table:
                table[key] = value
                _drop_placeholder(table.item(key))
            else:
                _add_after_last_key(table, key, value)
            self.changed.setdefault(name, {})[key] = value

    @property
    def after(self) -> str:
        return tomlkit.dumps(self.doc)

    def diff(self) -> str:
        return "".join(difflib.unified_diff(
            self.before.splitlines(keepends=True), self.after.splitlines(keepends=True),
            fromfile=f"{self.path} (before)", tofile=f"{self.path} (after)"))

    def check(self) -> None:
        """`load_profile` on the new text: a ProfileError naming this file if it fails."""
        from driver.profile import load_profile

        folder = self.path.parent
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{self.path.name}.", suffix=".check.toml")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(self.after)
            load_profile(tmp)
        except ProfileError as exc:
            message = str(exc).replace(tmp, str(self.path))
            raise ProfileError(f"{message} (in the edited text; the file was left as it was)"
                               ) from None
        finally:
            os.unlink(tmp)

    def write(self) -> None:
        self.check()
        atomic_write_text(self.path, self.after)


def _drop_placeholder(item) -> bool:
    """A measured value is no placeholder: its ``# placeholder: ...`` comment goes.
    True if there was one."""
    trivia = getattr(item, "trivia", None)
    if trivia is None or not trivia.comment.startswith(PLACEHOLDER):
        return False
    trivia.comment_ws = trivia.comment = ""
    return True


def _add_after_last_key(table, key: str, value) -> None:
    """`key` = `value` in `table` just after its last key. tomlkit's own ``table[key] =``
    appends to the table's body, which holds the blank lines and comments before the next
    table header (a ``# Geometry`` block above ``[joints...]``), so the key would land
    below them."""
    body = table.value.body
    last = max((i for i, (k, _) in enumerate(body) if k is not None), default=-1)
    if last + 1 >= len(body):  # nothing after the last key: appending is right
        table[key] = value
    else:
        table.value._insert_at(last + 1, key, value)  # the one call tomlkit keeps private

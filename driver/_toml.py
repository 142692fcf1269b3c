"""Reading one table of a loaded TOML file with errors that name the file and the
dotted key path: the unknown-key check (with a "did you mean" hint) and typed
getters shared by every TOML table the driver reads (`driver.profile`, and the
`[input]` table's parser may use it too); and `read_toml`, the file read with the errors
every TOML file the driver reads shares (the profile, the show, lipsync settings).

Hand-written because no schema library gives errors in terms of our keys and
says what to do; it is a few dozen lines, and one copy keeps the messages uniform.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from pathlib import Path
from typing import Any

from driver.errors import ProfileError

REQUIRED = object()
TYPE_NAMES = {int: "an integer", float: "a finite number", str: "a string",
              list[str]: "a list of strings", list[float]: "a list of finite numbers",
              "vec3": "a list of 3 finite numbers [x, y, z]", dict: "a table"}


class Table:
    """One TOML table (`data`) at dotted key `prefix` of file `where`. With `allowed`,
    any other key is an error naming the closest allowed one."""

    def __init__(self, where: str | None, prefix: str, data: Any,
                 allowed: tuple[str, ...] | None = None):
        self.where, self.prefix, self.data = where, prefix, data
        if allowed is None:
            return
        for key in data:
            if key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f"did you mean {close[0]!r}?" if close else \
                    f"known keys here: {', '.join(allowed)}"
                self.fail(key, f"unknown key {key!r}; {hint}")

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def fail(self, name: str, message: str):
        raise ProfileError(message, path=self.where, key=self.key(name))

    def get(self, name: str, kind, default=REQUIRED):
        """`data[name]` as `kind` (a key of TYPE_NAMES); `default` when absent, if given."""
        if name not in self.data:
            if default is REQUIRED:
                self.fail(name, f"missing required key {name!r}; add it")
            return default
        value = self.data[name]
        converted = convert(value, kind)
        if converted is None:
            self.fail(name, f"expected {TYPE_NAMES[kind]}, got {value!r}")
        return converted

    def sub(self, name: str, allowed: tuple[str, ...] | None, default=REQUIRED) -> Table:
        """The sub-table `[prefix.name]`, its keys checked against `allowed`."""
        return Table(self.where, self.key(name), self.get(name, dict, default), allowed)

    def entries(self, name: str, allowed: tuple[str, ...]) -> list[tuple[str, Table]]:
        """The `[name.ENTRY]` tables, at least one, each checked against `allowed`."""
        group = self.get(name, dict)
        if not group:
            self.fail(name, f"no entries; add at least one [{name}.NAME] table")
        out = []
        for entry, value in group.items():
            if convert(value, dict) is None:
                self.fail(f"{name}.{entry}", f"expected a table [{name}.{entry}], got {value!r}")
            out.append((entry, Table(self.where, self.key(f"{name}.{entry}"), value, allowed)))
        return out


def convert(value: Any, kind) -> Any:
    """`value` as `kind`, or None if it is not one (a bool is never a number here)."""
    if isinstance(value, bool):
        return None
    if kind is float:  # nan and inf would slip past every range check
        return float(value) if isinstance(value, int | float) and math.isfinite(value) else None
    if kind in (int, str, dict):
        return value if isinstance(value, kind) else None
    if kind == "vec3":
        items = convert(value, list[float])
        return tuple(items) if items is not None and len(items) == 3 else None
    if not isinstance(value, list):
        return None
    item_kind = kind.__args__[0]
    items = [convert(v, item_kind) for v in value]
    return None if any(i is None for i in items) else items


def too_deep(where: str | None, text: str) -> ProfileError:
    """The error for a TOML text whose arrays or inline tables nest so deep that the parser
    ran out of stack (tomllib and tomlkit raise RecursionError), naming the line where the
    nesting is deepest (brackets in strings and comments are not counted, roughly)."""
    depth, deepest, line = 0, 0, 1
    for n, raw in enumerate(text.splitlines(), start=1):
        bare = re.sub(r"\"(?:[^\"\\]|\\.)*\"|'[^']*'", "", raw).split("#", 1)[0]
        for ch in bare:
            if ch in "[{":
                depth += 1
                if depth > deepest:
                    deepest, line = depth, n
            elif ch in "]}":
                depth = max(0, depth - 1)
    return ProfileError(f"arrays or inline tables nested too deep ({deepest} levels, at line "
                        f"{line}); a rig profile needs two or three", path=where)


def read_toml(path: str | Path, what: str, error: type[ProfileError] = ProfileError,
              json_hint: str | None = None) -> dict:
    """The TOML file at `path` (a `what` file: "profile", "show", ...) as a dict; each way
    it cannot be read is an `error` naming the file and what to do. `json_hint` is the
    message for a file that is JSON, not TOML (a keyframe file given in its place)."""
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8")
        return tomllib.loads(text)
    except RecursionError:
        raise too_deep(where, text) from None
    except FileNotFoundError:
        raise error(f"no such {what} file; check the path", path=where) from None
    except UnicodeDecodeError as exc:
        raise error(f"not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset "
                    f"{exc.start}); save the file as UTF-8", path=where) from None
    except OSError as exc:
        raise error(f"cannot read the {what} ({exc.strerror or exc}); give the path of a "
                    "TOML file you may read", path=where) from None
    except tomllib.TOMLDecodeError as exc:
        if json_hint is not None and (path.suffix.lower() == ".json" or path.read_text(
                errors="replace").lstrip()[:1] == "{"):
            raise error(json_hint, path=where) from None
        raise error(f"not valid TOML: {exc}; fix the syntax there", path=where) from None

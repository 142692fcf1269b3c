"""The seams the type checker (`make lint`: mypy, configured in pyproject.toml) relies on
being annotated."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent




def test_every_profile_parameter_is_typed():
    # The loaded `driver.profile.Profile`, which most of `driver` takes.
    untyped: dict[str, int] = {}
    for path in sorted((ROOT / "driver").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                args = node.args
                for arg in (*args.posonlyargs, *args.args, *args.kwonlyargs):
                    if arg.arg == "profile" and arg.annotation is None:
                        where = str(path.relative_to(ROOT))
                        untyped[where] = untyped.get(where, 0) + 1
    assert untyped == {}

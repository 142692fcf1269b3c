"""The Keyframe API page (docs/keyframe-api.md): its Python example runs and its JSON
example loads."""

import re
from pathlib import Path

import numpy as np

from spatialkey import KeyframeSet

PAGE = Path(__file__).resolve().parents[2] / "docs" / "keyframe-api.md"


def section() -> str:
    return PAGE.read_text()


def test_python_example_runs(tmp_path, monkeypatch):
    code = re.search(r"```python\n(.*?)```", section(), re.S).group(1)
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(code, str(PAGE), "exec"), scope)
    assert scope["keys"].nearest([0.1, -0.5, 0.8]).name == "yes"
    assert "sulk" not in scope["keys"].names
    assert KeyframeSet.load(tmp_path / "my_keys.json").names == scope["keys"].names
    np.testing.assert_allclose(scope["rotations"], scope["keys"].pose_at([0.3, 0.2, 0.1]).rotations,
                               atol=1e-12)
    assert abs(scope["weights"].sum() - 1) < 1e-12


def test_json_example_loads(tmp_path):
    doc = re.search(r"```json\n(.*?)```", section(), re.S).group(1)
    (tmp_path / "k.json").write_text(doc)
    ks = KeyframeSet.load(tmp_path / "k.json")
    assert ks.joints == ("neck", "jaw") and ks.names == ("rest",)

"""The show file: what `load_show` reads, and every refusal naming the file, cue and key."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from driver.errors import ProfileError
from driver.show import ShowError, load_show

ROOT = Path(__file__).resolve().parents[3]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"

SHOW = """\
name = "window"
ramp_s = 2.5

[[figure]]
profile = "figure.toml"
keys = ["keys.json"]

[idle]
takes = ["idle.jsonl"]

[[cue]]
name = "hello"
takes = ["a.jsonl"]
sound = "hello.wav"

[[cue]]
name = "wave"
takes = ["b.jsonl"]
wait = 1.5
loop = 3
start = "01:00:10:00"

[[cue]]
name = "bye"
takes = ["a.jsonl"]
loop = true
"""


def folder(tmp_path: Path, text: str = SHOW) -> Path:
    shutil.copy(FIGURE, tmp_path / "figure.toml")
    shutil.copy(KEYS, tmp_path / "keys.json")
    for name in ("idle.jsonl", "a.jsonl", "b.jsonl", "hello.wav"):
        (tmp_path / name).write_text("")  # only their being there is load_show's to check
    path = tmp_path / "show.toml"
    path.write_text(text)
    return path


def test_a_show_file_loads_into_frozen_records(tmp_path):
    show = load_show(folder(tmp_path))
    assert show.name == "window" and show.ramp_s == 2.5 and show.rate_hz == 100.0
    (figure,) = show.figures
    assert figure.name == "dxl_figure"  # the profile's name
    assert figure.keys_paths == ((tmp_path / "keys.json").resolve(),)
    assert show.idle.of("dxl_figure") == ((tmp_path / "idle.jsonl").resolve(),)
    hello, wave, bye = show.cues
    assert (hello.number, hello.name, hello.wait_s, hello.loops) == (1, "hello", None, 1)
    assert hello.sound == (tmp_path / "hello.wav").resolve()
    assert (wave.wait_s, wave.loops, wave.start_tc) == (1.5, 3, "01:00:10:00")
    assert bye.loops == 0 and bye.takes.of("dxl_figure")[0].name == "a.jsonl"
    with pytest.raises(AttributeError):
        hello.name = "other"  # frozen


def test_defaults(tmp_path):
    text = "[[figure]]\nprofile = 'figure.toml'\nkeys = ['keys.json']\n[[cue]]\ntakes = ['a.jsonl']\n"
    show = load_show(folder(tmp_path, text))
    assert show.name == "show" and show.ramp_s == 3.0 and show.idle is None
    assert show.cues[0].name == "cue 1" and show.cues[0].wait_s is None


@pytest.mark.parametrize(("edit", "cue", "key", "said"), [
    (("wait = 1.5", "wiat = 1.5"), 'cue 2 \'wave\'', "wiat", "did you mean 'wait'?"),
    (("wait = 1.5", "wait = \"later\""), "cue 2 'wave'", "wait", "\"go\" or a number"),
    (("wait = 1.5", "wait = -1"), "cue 2 'wave'", "wait", "at least 0"),
    (("loop = 3", "loop = 0"), "cue 2 'wave'", "loop", "a count of plays"),
    (("start = \"01:00:10:00\"", "start = \"1:00\""), "cue 2 'wave'", "start", "HH:MM:SS:FF"),
    (('name = "bye"', 'name = "hello"'), "cue 3 'hello'", "name", "cue 1 has this name"),
    (('takes = ["b.jsonl"]', ""), "cue 2 'wave'", "takes", "missing takes"),
    (('takes = ["b.jsonl"]', "takes = []"), "cue 2 'wave'", "takes", "no takes"),
    (("takes = [\"b.jsonl\"]", "takes_by_figure = { arm = [\"b.jsonl\"] }"), "cue 2 'wave'",
     "takes_by_figure.arm", "no figure named 'arm'"),
    (("ramp_s = 2.5", "ramp_s = 0"), None, "ramp_s", "above 0"),
    (("keys = [\"keys.json\"]", "keys = []"), None, "figure[1].keys", "no keys files"),
])
def test_errors_name_the_file_the_cue_and_the_key(tmp_path, edit, cue, key, said):
    path = folder(tmp_path, SHOW.replace(*edit, 1) if edit[0] != 'name = "bye"'
                  else SHOW.replace(*edit))
    with pytest.raises(ShowError) as caught:
        load_show(path)
    text = str(caught.value)
    assert text.startswith(str(path)) and f"key {key!r}" in text and said in text
    assert caught.value.cue == cue and caught.value.key == key
    assert isinstance(caught.value, ProfileError | ValueError)
    if cue:
        assert cue in text


@pytest.mark.parametrize(("gone", "key", "cue", "what"), [
    ("b.jsonl", "takes", "cue 2 'wave'", "no such take"),
    ("hello.wav", "sound", "cue 1 'hello'", "no such sound file"),
    ("idle.jsonl", "idle.takes", None, "no such take"),
    ("figure.toml", "figure[1].profile", None, "no such profile"),
    ("keys.json", "figure[1].keys", None, "no such keys file"),
])
def test_a_missing_file_is_named_with_its_path(tmp_path, gone, key, cue, what):
    path = folder(tmp_path)
    (tmp_path / gone).unlink()
    with pytest.raises(ShowError, match=re.escape(f"{what}: {tmp_path.resolve() / gone}")) as caught:
        load_show(path)
    assert caught.value.key == key and caught.value.cue == cue
    assert "relative to the show file's folder" in str(caught.value)


def test_a_broken_profile_is_refused_naming_the_figure(tmp_path):
    path = folder(tmp_path)
    (tmp_path / "figure.toml").write_text("name = 'x'\n[buses]\n")
    with pytest.raises(ShowError, match=r"figure\[1\].profile.*the profile does not load"):
        load_show(path)


def test_bad_toml_and_no_file(tmp_path):
    with pytest.raises(ShowError, match="no such show file"):
        load_show(tmp_path / "nope.toml")
    with pytest.raises(ShowError, match="not valid TOML"):
        load_show(folder(tmp_path, "[[cue]\n"))
    with pytest.raises(ShowError, match="no figure"):
        load_show(folder(tmp_path, "[[cue]]\ntakes = ['a.jsonl']\n"))
    text = "[[figure]]\nprofile = 'figure.toml'\nkeys = ['keys.json']\n"
    with pytest.raises(ShowError, match="no cues"):
        load_show(folder(tmp_path, text))


def test_several_figures_need_takes_by_figure(tmp_path):
    two = SHOW.replace('[[figure]]\nprofile = "figure.toml"',
                       '[[figure]]\nname = "head"\nprofile = "figure.toml"', 1).replace(
        '[idle]', '[[figure]]\nname = "arm"\nprofile = "figure.toml"\nkeys = ["keys.json"]\n\n'
                  '[idle]', 1)
    with pytest.raises(ShowError, match=r"2 figures.*takes_by_figure") as caught:
        load_show(folder(tmp_path, two))
    assert caught.value.key == "idle.takes"
    by = two.replace('[idle]\ntakes = ["idle.jsonl"]', '[idle]\ntakes_by_figure = { head = '
                     '["idle.jsonl"] }').replace('takes = ["a.jsonl"]', 'takes_by_figure = { '
                     'head = ["a.jsonl"], arm = ["b.jsonl"] }').replace(
        'takes = ["b.jsonl"]', 'takes_by_figure = { arm = ["b.jsonl"] }')
    show = load_show(folder(tmp_path, by))
    assert [f.name for f in show.figures] == ["head", "arm"]
    assert show.cues[1].takes.of("head") == () and show.cues[0].takes.of("arm")[0].name == "b.jsonl"


def test_a_live_layer_names_a_layer_of_a_figure(tmp_path):
    text = SHOW.replace('takes = ["b.jsonl"]', 'live = { layer = "keys", input = "midi" }')
    show = load_show(folder(tmp_path, text))
    assert show.cues[1].live.layer == "keys" and show.cues[1].live.input == "midi"
    assert show.cues[1].takes.paths == ()
    bad = SHOW.replace('takes = ["b.jsonl"]', 'live = { layer = "jaw", input = "midi" }')
    with pytest.raises(ShowError, match="no layer named 'jaw'") as caught:
        load_show(folder(tmp_path, bad))
    assert caught.value.key == "live.layer"


def test_a_live_input_file_is_found_beside_the_show_file(tmp_path):
    (tmp_path / "up.csv").write_text("t,x,y,z\n0,0,0.8,0\n")
    text = SHOW.replace('takes = ["b.jsonl"]', 'live = { layer = "keys", input = "script:up.csv" }')
    show = load_show(folder(tmp_path, text))
    assert show.cues[1].live.input == f"script:{(tmp_path / 'up.csv').resolve()}"
    for spec, said in (("script:gone.csv", "no such input file: "), ("nothing", "unknown input")):
        bad = SHOW.replace('takes = ["b.jsonl"]', f'live = {{ layer = "keys", input = "{spec}" }}')
        with pytest.raises(ShowError, match=said) as caught:
            load_show(folder(tmp_path, bad))
        assert caught.value.key == "live.input" and caught.value.cue == "cue 2 'wave'"

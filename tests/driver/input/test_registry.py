"""The input sources' registry (`driver.input.sources`, indexed by `driver.input.kinds`):
one module per kind, found by name, consulted by `open_source`, the [input] table and the
commands' help."""

import importlib
import pkgutil

import pytest

from driver.cli import build_parser
from driver.errors import InputError, ProfileError
from driver.input import kinds as registry
from driver.input import open_source, sources
from driver.input.config import InputConfig, parse_input_config
from driver.input.devices import FakeClock
from spatialkey.performance import PerformanceWriter, RecordedLayer, new_header
from tests.imported import loaded_after


def test_every_module_of_the_package_is_a_kind_with_its_spec_and_opener():
    modules = [m.name for m in pkgutil.iter_modules(sources.__path__) if m.name[0] != "_"]
    kinds = registry.kinds()
    assert sorted(kinds) == sorted(m.replace("_", "-") for m in modules)  # midi_file: midi-file
    assert list(kinds)[:6] == ["spacemouse", "joystick", "keyboard", "figure8", "script",
                               "recording"]
    for name, kind in kinds.items():
        module = importlib.import_module(f"driver.input.sources.{name.replace('-', '_')}")
        assert kind.spec == module.SPEC and kind.spec.startswith(name)  # read as written
        assert kind.live == getattr(module, "LIVE", True)
        assert callable(module.make)
    assert [k.arg for k in kinds.values()][:6] == ["optional", "optional", "none", "none",
                                                   "required", "required"]


def test_the_registry_is_read_without_loading_numpy():
    assert loaded_after("from driver.input import kinds; kinds.kinds()", ("numpy",)) == []


def _recording(path):
    header = new_header(profile="rig", rate_hz=None, servos=["b:1"],
                        layers=[RecordedLayer("a", "a.json", "0" * 64, ("j",), "figure8"),
                                RecordedLayer("b", "b.json", "0" * 64, ("k",), "figure8")])
    with PerformanceWriter(path, header) as w:
        for i in range(5):
            w.write_tick(i * 0.1, [[0.1 * i, 0, 0], [0, 0, -0.1 * i]], [0, 0], {"b:1": i})
    return path


def test_open_source_opens_a_recording_layer_as_any_other_kind(tmp_path):
    take = _recording(tmp_path / "take.jsonl")
    clock = FakeClock(10.0)
    with open_source(f"recording:{take}#1", InputConfig(), clock) as source:
        assert source.kind == "recording" and "layer 'b'" in source.description
        source.poll(clock())
        assert source.poll(clock.tick(0.2)).cursor.tolist() == pytest.approx([0, 0, -0.2])


def test_devices_watch_opens_live_kinds_only(tmp_path):
    take = _recording(tmp_path / "take.jsonl")
    with pytest.raises(InputError, match=r"^recording: replays a take, it is no live input; "
                                         r"use spacemouse.*script:FILE") as err:
        open_source(f"recording:{take}", InputConfig(), FakeClock(0.0), live_only=True)
    assert "recording:FILE" not in str(err.value)  # only the live kinds are offered
    assert "midi-file" not in str(err.value)


@pytest.mark.parametrize("spec", ["script", "keyboard:left", "figure8:fast", "mouse"])
def test_a_spec_without_the_argument_its_kind_takes_is_refused(spec):
    with pytest.raises(InputError, match=f"unknown input '{spec}'; use spacemouse"):
        open_source(spec, InputConfig(), FakeClock(0.0))


def test_the_input_table_takes_any_registered_spec():
    for spec in ("joystick:046d:c626", "figure8", "recording:take.jsonl#1"):
        assert parse_input_config({"source": spec}, "rig.toml").source == spec
    with pytest.raises(ProfileError, match=r"unknown source 'script'; use one of .*script:FILE"):
        parse_input_config({"source": "script"}, "rig.toml")


def test_the_commands_help_lists_every_registered_spec():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    helps = {name: " ".join(a.help for a in sub.choices[name]._actions
                            if a.dest in ("input", "watch"))
             for name in ("perform", "devices")}
    for kind in registry.kinds().values():
        assert kind.spec in helps["perform"]
        assert (kind.spec in helps["devices"]) == kind.live

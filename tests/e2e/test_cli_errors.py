"""The product's commands refuse bad input before touching a bus, naming what to fix."""

import json
import re

import pytest

from driver.cli import main
from spatialkey.performance import RecordedLayer, new_header
from tests.e2e.conftest import FIGURE, ROOT

SO101 = ROOT / "hw_profiles" / "so101_follower.toml"
FIGURE_KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"


@pytest.mark.parametrize(("argv", "message"), [
    (["perform", str(SO101), str(FIGURE_KEYS), "--input", "figure8"],
     f"{FIGURE_KEYS}: names joint 'neck', which profile 'so101_follower' \\(.*\\) does not "
     "have"),
    (["perform", str(FIGURE), str(FIGURE_KEYS), "--rate", "fast"],
     "--rate 'fast': give a positive number of Hz, or max"),
    (["perform", str(FIGURE), str(FIGURE_KEYS), str(FIGURE_KEYS), "--input", "figure8",
      "--input", "figure8", "--input", "figure8"],
     "2 KEYS file.s. take one --input each, or one for all; got 3"),
    (["perform", str(FIGURE), str(FIGURE_KEYS), str(FIGURE_KEYS), "--input", "figure8"],
     f"{FIGURE_KEYS}: joint 'neck' is covered twice: this file is given as keyframe sets 0 "
     "and 1"),
])
def test_perform_refuses(capsys, argv, message):
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("spatialkey perform: error: ")
    assert re.search(message, err), err


@pytest.mark.parametrize(("extra", "message"), [
    (["--record", str(FIGURE_KEYS), "--force"], "that is one of this run's inputs"),
    (["--record", "EXISTING"], "exists; record to a new file, or give --force to replace it"),
    (["--duration", "-1"], "--duration -1.0: give a positive number"),
    (["--feedback-every", "0"], "--feedback-every 0: give a positive number"),
    # Values under which a safety check would mean nothing (the figure's stall_timeout_ms
    # is 250, tracking_timeout_ms 500, feedback_every 10, 9 servos):
    (["--rate", "3"], "--rate 3: a tick every 333 ms is over half the profile's "
                      "stall_timeout_ms 250, so the stall check would stop the run at its "
                      "first late tick; give a rate of at least 8 Hz"),
    (["--feedback-every", "80"], "--feedback-every 80 at --rate 100: each servo is read every "
                                 "800 ms, longer than the profile's tracking_timeout_ms 500"),
    (["--feedback-group", "1"], "the profile's feedback_every 10 at --rate 100 with "
                                "--feedback-group 1 (9 reads in turn): each servo is read "
                                "every 900 ms"),
])
def test_perform_refuses_options_that_lose_a_file_or_make_no_sense(tmp_path, capsys, extra,
                                                                    message):
    existing = tmp_path / "take.jsonl"
    existing.write_text("keep me\n")
    before = FIGURE_KEYS.read_bytes()
    argv = ["perform", str(FIGURE), str(FIGURE_KEYS), "--input", "figure8", "--sim",
            *[str(existing) if a == "EXISTING" else a for a in extra]]
    assert main(argv) == 1
    assert message in capsys.readouterr().err
    assert existing.read_text() == "keep me\n" and FIGURE_KEYS.read_bytes() == before


def test_perform_refuses_to_replace_any_take_of_an_earlier_run(tmp_path, capsys):
    # Take 2 of an earlier run is there (take 1 was moved away): take 2 of this run would
    # have replaced it, so the run is refused before anything opens, as for take 1.
    first, second, tenth = (tmp_path / f"take-{n}.jsonl" for n in (1, 2, 10))
    second.write_text("keep me\n")
    tenth.write_text("keep me too\n")
    argv = ["perform", str(FIGURE), str(FIGURE_KEYS), "--input", "figure8", "--sim",
            "--status", "off", "--takes", str(tmp_path / "take.jsonl")]
    assert main(argv) == 1
    captured = capsys.readouterr()
    assert (f"{second} exists; record to a new file, or give --force to replace it"
            in captured.err)
    assert "starting the simulator" not in captured.out + captured.err
    assert second.read_text() == "keep me\n" and tenth.read_text() == "keep me too\n"
    assert not first.exists()
    # An earlier take played as this run's input is never replaced, --force or not.
    assert main([*argv[:4], f"recording:{tenth}", *argv[5:], "--force"]) == 1
    assert f"{tenth}: that is one of this run's inputs" in capsys.readouterr().err
    assert tenth.read_text() == "keep me too\n"


def test_play_names_the_bad_line_of_a_recording(tmp_path, capsys):
    bad = tmp_path / "take.jsonl"
    bad.write_text('{"format": "spatialkey.performance/1"}\n')
    assert main(["play", str(FIGURE), str(FIGURE_KEYS), str(bad), "--no-drive"]) == 1
    assert f"{bad}, line 1: the header has no 'profile'" in capsys.readouterr().err
    bad.write_text('{"t": 0.0}\n')  # a line of ticks, no header
    assert main(["play", str(FIGURE), str(FIGURE_KEYS), str(bad), "--no-drive"]) == 1
    err = capsys.readouterr().err
    assert f"{bad}, line 1: no header: the first line has no \"format\"" in err
    assert "None" not in err


@pytest.mark.parametrize(("t", "said"), [(float("inf"), "inf"), (1e9, "1000000000.0"),
                                          (float("nan"), "nan")])
def test_play_refuses_a_recording_time_no_run_records_before_anything_opens(tmp_path, capsys,
                                                                           t, said):
    # The last tick at t = Infinity or 1e9 would make play never end; NaN would start the
    # take and fail in the middle of it. All are refused before the simulator starts.
    from driver.profile import load_profile
    from spatialkey.performance import (
        PerformanceWriter,
        RecordedLayer,
        file_sha256,
        new_header,
        servo_key,
    )

    profile = load_profile(FIGURE)
    servos = [servo_key(s.bus, s.id) for s in profile.servos]
    layer = RecordedLayer("figure", str(FIGURE_KEYS), file_sha256(FIGURE_KEYS),
                          tuple(j.name for j in profile.joints), "figure8")
    take = tmp_path / "take.jsonl"
    with PerformanceWriter(take, new_header(profile=profile.name, rate_hz=100.0, servos=servos,
                                            layers=[layer])) as w:
        for i, tick_t in enumerate((0.0, 0.01, t)):
            w.write_tick(tick_t, [[0.01 * i, 0, 0]], [0], dict.fromkeys(servos, 2048))
    assert main(["play", str(FIGURE), str(FIGURE_KEYS), str(take), "--sim",
                 "--status", "plain"]) == 1
    captured = capsys.readouterr()
    assert (f"{take}, line 4: the tick's 't' is {said} s: a recording's times are seconds "
            "since its start, from 0 to 86400 (a day); correct that line (was the recording "
            "edited?), or cut the file just before it") in captured.err
    assert "starting the simulator" not in captured.out + captured.err


def test_play_refuses_to_overwrite_an_export_and_a_no_drive_that_does_nothing(tmp_path, capsys):
    from tests.e2e.conftest import figure_profile, keyset

    profile = figure_profile(tmp_path)
    keys = tmp_path / "keys.json"
    keyset(profile).save(keys)
    take = tmp_path / "take.jsonl"
    assert main(["perform", str(profile.path), str(keys), "--sim", "--input", "figure8",
                 "--duration", "0.2", "--record", str(take), "--status", "off"]) == 0
    capsys.readouterr()
    base = ["play", str(profile.path), str(keys), str(take), "--no-drive"]
    assert main(base) == 1
    assert "--no-drive without --export does nothing" in capsys.readouterr().err
    existing = tmp_path / "tracks.csv"
    existing.write_text("keep me\n")
    assert main([*base, "--export", str(existing)]) == 1
    assert (f"{existing} exists; export to a new file, or give --force to replace it"
            in capsys.readouterr().err)
    assert existing.read_text() == "keep me\n"
    assert main([*base, "--export", str(existing), "--force"]) == 0
    assert existing.read_text().startswith("t_s,")


def test_an_empty_key_set_is_named_by_its_file(tmp_path, capsys):
    empty = tmp_path / "empty.json"
    empty.write_text('{"format": "spatialkey.keyframes/1", "joints": ["neck"], "keyframes": []}')
    assert main(["perform", str(FIGURE), str(empty), "--input", "figure8"]) == 1
    assert f"error: {empty}: the keyframe set has no keys" in capsys.readouterr().err


def test_profile_and_keys_in_the_wrong_order_get_a_hint(capsys):
    assert main(["perform", str(FIGURE_KEYS), str(FIGURE), "--input", "figure8"]) == 1
    err = capsys.readouterr().err
    assert f"{FIGURE_KEYS}: this is JSON, not a rig profile (TOML)" in err
    assert "Give the profile first, then the keys" in err and "Invalid statement" not in err


def test_a_bad_baud_rate_is_reported_under_the_bus(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(FIGURE.read_text().replace("baudrate = 1000000", "baudrate = 12345", 1))
    assert "baudrate = 12345" in bad.read_text()
    assert main(["profile", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "key 'buses.body.baudrate': XL430-W250 (servo 'neck_pan') does not support" in err


def test_devices_watch_advice_names_its_own_option(capsys):
    assert main(["devices", "--watch", "keyboard"]) == 1  # pytest's stdin is no terminal
    err = capsys.readouterr().err
    assert "--watch figure8" in err and "--input" not in err
    assert main(["devices", "--watch", "mouse"]) == 1
    assert "recording:" not in capsys.readouterr().err  # devices watches live inputs only


def test_the_unknown_input_list_includes_recordings(capsys):
    assert main(["perform", str(FIGURE), str(FIGURE_KEYS), "--input", "mouse"]) == 1
    err = capsys.readouterr().err
    assert "script:FILE, recording:FILE[#LAYER]" in err and "osc[:[HOST:]PORT]" in err


def test_import_seed_of_a_missing_file_says_what_to_give(tmp_path, capsys):
    missing = tmp_path / "SpatialKeyFrame.txt"
    assert main(["import-seed", str(missing), str(tmp_path / "o.json"), "--joint", "neck"]) == 1
    err = capsys.readouterr().err
    assert f"{missing}: no such file; give the seed project's SpatialKeyFrame.txt" in err
    assert "Errno" not in err


def test_the_shipped_seed_sample_imports(tmp_path, capsys):
    sample = ROOT / "spatialkey" / "examples" / "SpatialKeyFrame.txt"
    out = tmp_path / "seed.json"
    assert main(["import-seed", str(sample), str(out), "--joint", "head"]) == 0
    assert f"{out}: " in capsys.readouterr().out and out.exists()


def _deep(depth: int = 5000) -> str:
    return "[" * depth + "]" * depth


def _garbage(tmp_path, what: str) -> tuple[list[str], str]:
    """A command line given `what` garbage, and the error it must print."""
    if what == "keys nested":
        keys = tmp_path / "keys.json"
        keys.write_text(FIGURE_KEYS.read_text().rstrip()[:-1] + f', "junk": {_deep()}}}\n')
        return ["keys", str(keys)], f"{keys}: is not valid JSON \\(line \\d+, column \\d+: arrays " \
                                    "or objects nested more than 64 deep\\)"
    if what == "keys nested short":  # parses, but walking it ran out of stack
        keys = tmp_path / "keys.json"
        doc = FIGURE_KEYS.read_text().replace('"angles_deg": {', '"angles_deg": {"zz": '
                                              + _deep(300) + ", ", 1)
        keys.write_text(doc)
        return ["keys", str(keys)], f"{keys}: is not valid JSON .*nested more than 64 deep"
    if what == "recording line":
        take = tmp_path / "take.jsonl"
        header = json.dumps(new_header(profile="dxl_figure", rate_hz=100.0, servos=[],
                                       layers=[RecordedLayer("figure", "k.json", "0" * 64,
                                                             ("neck",), "figure8")]).to_json())
        take.write_text(f'{header}\n{{"t": 0.0, "cursor": {_deep()}}}\n')
        return ["play", str(FIGURE), str(FIGURE_KEYS), str(take), "--no-drive"], \
            f"{take}, line 2: not valid JSON \\(arrays or objects nested more than 64 deep"
    if what in ("profile array", "profile table"):
        rig = tmp_path / "rig.toml"
        value = _deep() if what == "profile array" else "{a = " * 5000 + "1" + "}" * 5000
        rig.write_text(FIGURE.read_text() + f"\n[figure]\nurdf = {value}\n")
        return ["profile", str(rig)], f"{rig}: arrays or inline tables nested too deep " \
                                      "\\(5000 levels, at line \\d+\\)"
    if what == "script nested":
        script = tmp_path / "s.jsonl"
        script.write_text(f'{{"t": 0, "x": {_deep()}}}\n')
        return ["perform", str(FIGURE), str(FIGURE_KEYS), "--input", f"script:{script}"], \
            f"{script} line 1: not valid JSON \\(arrays or objects nested more than 64 deep"
    script = tmp_path / "s.csv"
    script.write_text("t,x,y,z\n")
    return ["perform", str(FIGURE), str(FIGURE_KEYS), "--input", f"script:{script}"], \
        f"{script}: the cursor script has a header but no samples; add lines of t, x, y, z"


@pytest.mark.parametrize("what", ["keys nested", "keys nested short", "recording line",
                                  "profile array", "profile table", "script nested",
                                  "script header only"])
def test_garbage_input_is_a_clear_error_not_a_traceback(tmp_path, capsys, what):
    argv, message = _garbage(tmp_path, what)
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"spatialkey {argv[0]}: error: ") and "Traceback" not in err
    assert re.search(message, err), err


@pytest.mark.parametrize("port", ["99999", "-1", "http"])
def test_a_view_port_out_of_range_is_refused_as_the_command_line_is_read(capsys, port):
    # Refused by the parser: before the profile is read or a bus or simulator starts (the
    # stage used to raise in its server's thread and hang a minute with the bus open).
    for command in (["perform", str(FIGURE), str(FIGURE_KEYS)], ["view", str(FIGURE)]):
        with pytest.raises(SystemExit) as info:
            main([*command, "--sim", f"--view={port}"])
        assert info.value.code == 2
        assert (f"argument --view: {port!r} is no TCP port; give 1 to 65535 (or 0: any free "
                "port)") in capsys.readouterr().err


def test_keys_too_close_for_the_cursor_box_are_refused_at_load_and_named_by_keys(tmp_path,
                                                                                 capsys):
    # Keys spread over 2e-7: the figure's [cursor] box (-1..1) goes beyond their reach
    # (1e6 layout sizes). The run used to start, switch torque on and stop at the first tick.
    doc = json.loads(FIGURE_KEYS.read_text())
    for key in doc["keyframes"]:
        key["cursor"] = [c * 1e-7 for c in key["cursor"]]
    tiny = tmp_path / "tiny.json"
    tiny.write_text(json.dumps(doc))
    reason = (r"cursor box corner \[-1.0, -1.0, -1.0\] is more than 1e\+06 times the layout's "
              r"size \(2.32e-07\) from the keys")
    assert main(["perform", str(FIGURE), str(tiny), "--input", "figure8", "--sim"]) == 1
    out = capsys.readouterr()
    assert re.search(f"spatialkey perform: error: {tiny}: {reason}: the cursor box "
                     r"\[-1.0, -1.0, -1.0\]..\[1.0, 1.0, 1.0\]", out.err), out.err
    assert "connecting" not in out.out + out.err  # refused before the bus opened
    assert main(["keys", str(tiny)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"reach -- too small: the -1..1 box's corner \[-1.0, -1.0, -1.0\] is more "
                     r"than 1e\+06 times the layout's size \(2.32e-07\) from the keys; a run "
                     "whose cursor goes there stops", out), out
    assert main(["keys", str(FIGURE_KEYS)]) == 0
    assert "reach" not in capsys.readouterr().out


SO101_KEYS = ROOT / "spatialkey" / "examples" / "so101_keys.json"


@pytest.mark.parametrize("what", ["perform record", "perform takes", "teach keys elsewhere",
                                  "teach another profile's keys", "play export", "demo out"])
def test_every_file_is_checked_before_a_simulator_starts(tmp_path, capsys, what):
    nodir = tmp_path / "nodir"
    perform = ["perform", str(FIGURE), str(FIGURE_KEYS), "--input", "figure8", "--sim",
               "--status", "plain"]
    teach = ["teach", str(FIGURE), "KEYS", "--input", "figure8", "--sim"]
    if what == "perform record":
        argv, said = [*perform, "--record", str(nodir / "x.jsonl")], \
            f"cannot record {nodir / 'x.jsonl'}: the folder {nodir} does not exist"
    elif what == "perform takes":
        argv, said = [*perform, "--takes", str(nodir / "t")], \
            f"cannot record {nodir / 't-1.jsonl'}: the folder {nodir} does not exist"
    elif what == "teach keys elsewhere":
        argv = [str(nodir / "k.json") if a == "KEYS" else a for a in teach]
        said = f"cannot save keys to {nodir / 'k.json'}: the folder {nodir} does not exist"
    elif what == "teach another profile's keys":
        argv = [str(SO101_KEYS) if a == "KEYS" else a for a in teach]
        said = f"{SO101_KEYS}: joint(s) shoulder_pan, ... are not in profile {FIGURE}"
    elif what == "play export":
        take = tmp_path / "take.jsonl"
        assert main([*perform[:-2], "--status", "off", "--duration", "0.2", "--record",
                     str(take)]) == 0
        capsys.readouterr()
        argv = ["play", str(FIGURE), str(FIGURE_KEYS), str(take), "--sim", "--status", "plain",
                "--export", str(nodir / "t.csv"), "--and-play"]
        said = f"cannot export {nodir / 't.csv'}: the folder {nodir} does not exist"
    else:  # the demo's folder holds a folder where one of its files goes
        (tmp_path / "out" / "servo-tracks.csv").mkdir(parents=True)
        argv = ["demo", "--out", str(tmp_path / "out")]
        said = (f"cannot write the demo's {tmp_path / 'out' / 'servo-tracks.csv'}: that is a "
                "folder")
    assert main(argv) == 1
    captured = capsys.readouterr()
    assert re.search(".*".join(map(re.escape, said.split("..."))), captured.err), captured.err
    # Refused before a simulator started or a bus opened (the phases say each as it begins).
    for phase in ("starting the simulator", "connecting to", "perform: figure8"):
        assert phase not in captured.out + captured.err
    assert not nodir.exists()

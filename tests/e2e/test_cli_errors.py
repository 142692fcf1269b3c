"""The product's commands refuse bad input before touching a bus, naming what to fix."""

import re

import pytest

from driver.cli import main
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
    assert "script:FILE or recording:FILE[#LAYER]" in capsys.readouterr().err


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

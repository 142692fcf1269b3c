"""`spatialkey perform` end to end on both shipped rigs, through the command itself."""

import numpy as np
import pytest

from driver.cli import main
from spatialkey.performance import read_performance
from tests.e2e.conftest import ROOT


@pytest.mark.parametrize(("profile", "keys"), [
    ("dxl_figure.toml", "figure_keys.json"),  # Dynamixel 2.0 through dynamixel_sdk
    ("so101_follower.toml", "so101_keys.json"),  # Feetech STS through scservo_sdk
])
def test_perform_records_a_run_on_the_simulator(tmp_path, capsys, profile, keys):
    record = tmp_path / "take.jsonl"
    code = main(["perform", str(ROOT / "hw_profiles" / profile),
                 str(ROOT / "spatialkey" / "examples" / keys), "--sim", "--input", "figure8",
                 "--duration", "0.5", "--rate", "max", "--record", str(record),
                 "--status", "plain"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "exit: ran its 0.5 s; torque" in out
    perf = read_performance(record)
    assert perf.stop["stop"] == "exit" and len(perf.ticks) > 20
    assert perf.header.rate_hz is None and perf.header.layers[0].input == "figure8"
    assert any(tk.present for tk in perf.ticks)
    # The goals move with the cursor: the figure was actually performed.
    goals = perf.goal_ticks()
    assert (goals.max(axis=0) - goals.min(axis=0)).max() > 10


def test_teach_command_captures_at_the_input_cursor(tmp_path):
    from spatialkey import KeyframeSet
    from tests.cli_run import run_cli
    from tests.e2e.conftest import hold_script

    keys = tmp_path / "taught.json"
    out = run_cli("teach", ROOT / "hw_profiles" / "dxl_figure.toml", keys, "--sim", "--joints",
                  "neck,jaw", "--input", f"script:{hold_script(tmp_path, [0.25, -0.5, 0.75])}",
                  input="a first\nl\nq\n")
    assert out.returncode == 0, out.stderr
    assert "captured first at (+0.250, -0.500, +0.750)" in out.stdout
    assert "teach: exit; torque off" in out.stdout
    taught = KeyframeSet.load(keys)
    assert taught.joints == ("neck", "jaw") and taught.names == ("first",)
    assert taught.get("first").cursor.tolist() == [0.25, -0.5, 0.75]


def test_play_command_drives_a_recording_through_the_keys(tmp_path, capsys):
    profile = str(ROOT / "hw_profiles" / "dxl_figure.toml")
    keys = str(ROOT / "spatialkey" / "examples" / "figure_keys.json")
    take = tmp_path / "take.jsonl"
    assert main(["perform", profile, keys, "--sim", "--input", "figure8", "--duration", "0.4",
                 "--record", str(take), "--status", "off"]) == 0
    capsys.readouterr()
    assert main(["play", profile, keys, str(take), "--sim", "--speed", "2",
                 "--status", "plain"]) == 0
    out = capsys.readouterr().out
    # Twice as fast: the 0.4 s take plays in about 0.2 s, at the recording's 100 Hz.
    played = float(out.split("exit: ran its ")[1].split(" s")[0])
    assert abs(played - read_performance(take).times_s[-1] / 2) < 0.02
    assert "(target 100 Hz)" in out


def test_the_record_button_makes_takes(tmp_path, capsys):
    # The script holds button 3 (bound to `record` by default) down from 0.2, 0.6 and 1.0 s,
    # 0.2 s each: long enough for a loaded machine's poll to see every press.
    script = tmp_path / "presses.csv"
    script.write_text("t,x,y,z,buttons\n0,0,0,0,0\n0.2,0.2,0,0,4\n0.4,0.4,0,0,0\n"
                      "0.6,0.6,0,0,4\n0.8,0.6,0,0,0\n1.0,0.2,0.2,0,4\n1.2,0,0.4,0,0\n"
                      "1.5,0,0.5,0,0\n")
    code = main(["perform", str(ROOT / "hw_profiles" / "dxl_figure.toml"),
                 str(ROOT / "spatialkey" / "examples" / "figure_keys.json"), "--sim",
                 "--input", f"script:{script}", "--takes", str(tmp_path / "take.jsonl"),
                 "--record", str(tmp_path / "all.jsonl"), "--status", "off"])
    assert code == 0, capsys.readouterr().err
    whole = read_performance(tmp_path / "all.jsonl")
    first, second = (read_performance(tmp_path / f"take-{n}.jsonl") for n in (1, 2))
    assert not (tmp_path / "take-3.jsonl").exists()
    assert first.stop["stop"] == "take" and second.stop["stop"] == "exit"
    # Each take's clock starts at its press: take 1 ran from 0.2 s to the press at 0.6 s.
    assert first.ticks[0].t == 0.0 and 0.3 < first.stop["t"] < 0.5
    assert 0.3 < second.stop["t"] < 0.6
    # A take holds exactly the ticks of the whole recording in its span.
    start = next(i for i, tk in enumerate(whole.ticks) if tk.t >= 0.2
                 and tk.goals == first.ticks[0].goals)
    np.testing.assert_array_equal(first.goal_ticks(),
                                  whole.goal_ticks()[start:start + len(first.ticks)])

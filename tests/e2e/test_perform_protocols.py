"""`spatialkey perform --sim` on figures built from Protocol 1.0 (AX / MX) and Feetech SCS
servos, and on one figure whose buses speak three protocols at once."""

from __future__ import annotations

import re

import pytest

from driver.cli import main
from driver.protocols import MODELS
from spatialkey.performance import read_performance
from tests.e2e.conftest import FIGURE, ROOT

BUSES = {
    "dynamixel2": '[buses.body]\nprotocol = "dynamixel2"\nport = "/dev/ttyUSB0"\n'
                  'baudrate = 1000000\nfeedback_every = 10\n',
    "dynamixel1": '[buses.head]\nprotocol = "dynamixel1"\nport = "/dev/ttyUSB1"\n'
                  'baudrate = 1000000\nfeedback_every = 10\n',
    "feetech-scs": '[buses.face]\nprotocol = "feetech-scs"\nport = "/dev/ttyUSB2"\n'
                   'baudrate = 1000000\nfeedback_every = 10\n',
}
BUS_NAME = {"dynamixel2": "body", "dynamixel1": "head", "feetech-scs": "face"}
ALL_SERVOS = ("neck_pan", "neck_tilt", "jaw", "l_shoulder_pitch", "l_shoulder_roll", "l_elbow",
              "r_shoulder_pitch", "r_shoulder_roll", "r_elbow")
ZERO = {"AX-12A": 512, "AX-18A": 512, "SCS0009": 512, "SCS15": 512}


def _figure(tmp_path, servo_models: dict[str, str]):
    """The shipped figure with the servos named in `servo_models` on a bus of their model's
    protocol (zero in the middle of its range, speed within its no-load speed)."""
    text = re.sub(r"stall_timeout_ms = \d+", "stall_timeout_ms = 2000", FIGURE.read_text())
    protocols = {MODELS[m].protocol for m in servo_models.values()}
    if set(ALL_SERVOS) - set(servo_models):
        protocols.add("dynamixel2")
    head, rest = text.split("[buses.body]", 1)
    rest = rest.split("\n\n", 1)[1]  # the body bus's own lines
    sections = re.split(r"(?=^\[servos\.)", rest, flags=re.M)
    out = [head, *(BUSES[p] + "\n" for p in sorted(protocols))]
    for section in sections:
        name = re.match(r"\[servos\.(\w+)\]", section)
        model = servo_models.get(name.group(1)) if name else None
        if model is not None:
            info = MODELS[model]
            section = re.sub(r'bus = "body"', f'bus = "{BUS_NAME[info.protocol]}"', section)
            section = re.sub(r'model = "[^"]+"', f'model = "{model}"', section)
            section = re.sub(r"zero = \d+", f"zero = {ZERO.get(model, 2048)}", section)
            speed = float(re.search(r"max_speed_dps = ([\d.]+)", section).group(1))
            section = re.sub(r"max_speed_dps = [\d.]+",
                             f"max_speed_dps = {min(speed, info.no_load_speed_dps):g}", section)
        out.append(section)
    path = tmp_path / "figure.toml"
    path.write_text("".join(out))
    return path


@pytest.mark.parametrize("servo_models", [
    # Protocol 1.0 alone: AX on the neck and jaw (read in turn), MX for the arms.
    {"neck_pan": "AX-12A", "neck_tilt": "AX-18A", "jaw": "AX-12A",
     **{n: "MX-28" for n in ALL_SERVOS[3:6]}, **{n: "MX-64" for n in ALL_SERVOS[6:]}},
    # Feetech SCS alone: SCS0009 everywhere.
    dict.fromkeys(ALL_SERVOS, "SCS0009"),
    # One figure, three buses, three protocols: Dynamixel 2.0 arms, a 1.0 neck, an SCS jaw.
    {"neck_pan": "MX-28", "neck_tilt": "MX-106", "jaw": "SCS15"},
], ids=["dynamixel1", "feetech-scs", "mixed"])
def test_perform_runs_the_figure_on_the_simulated_buses(tmp_path, capsys, servo_models):
    profile = _figure(tmp_path, servo_models)
    record = tmp_path / "take.jsonl"
    code = main(["perform", str(profile), str(ROOT / "spatialkey" / "examples" / "figure_keys.json"),
                 "--sim", "--input", "figure8", "--duration", "0.5", "--rate", "max",
                 "--record", str(record), "--status", "plain"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "exit: ran its 0.5 s; torque" in out
    perf = read_performance(record)
    assert perf.stop["stop"] == "exit" and len(perf.ticks) > 10
    assert any(tk.present for tk in perf.ticks)
    goals = perf.goal_ticks()
    assert (goals.max(axis=0) - goals.min(axis=0)).max() > 10

"""The export's binary, its size, the targets' refusals and the shipped player sources."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from driver.cli import main
from driver.errors import ExportRefused
from driver.export import state_bytes
from driver.export.binary import (
    CueEntry,
    Policies,
    Registers,
    ServoEntry,
    ShowImage,
    TakeEntry,
    decode,
    decode_deltas,
    encode,
    encode_deltas,
)
from driver.export.render import registers
from driver.export.sketch import CORE, PLAYER_DIR
from driver.export.targets import TARGETS, refusals
from driver.profile import load_profile
from tests.e2e.conftest import FIGURE

ROOT = Path(__file__).resolve().parents[2]
REGS = Registers(2, False, 116, 4, 132, 4, 64, 64, 7, 0, 6, 0x3D)
POLICIES = Policies("torque_off", "torque_off", "hold", "hold", "hold")


def synthetic_take(seconds: float, n_servos: int = 9, rate_hz: float = 100.0,
                   seed: int = 1) -> np.ndarray:
    """(T, N) goal ticks: each servo sweeps smoothly (a sum of slow sines, ~45 deg), held
    still a third of the time, as a figure's take moves; every step within a 300 dps clamp."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds * rate_hz)) / rate_hz
    out = []
    for _ in range(n_servos):
        f = rng.uniform(0.1, 0.6, 3)
        a = rng.uniform(100, 250, 3)
        x = 2048 + sum(a[k] * np.sin(2 * np.pi * f[k] * t + rng.uniform(0, 6)) for k in range(3))
        hold = (np.sin(2 * np.pi * 0.05 * t + rng.uniform(0, 6)) > 0.5)
        for k in range(1, len(x)):  # held: the servo stays where it was
            if hold[k]:
                x[k] = x[k - 1]
        out.append(np.round(x))
    return np.stack(out, axis=1).astype(np.int64)


def image_of(*takes: np.ndarray, idle: int | None = None) -> ShowImage:
    n = takes[0].shape[1]
    servos = tuple(ServoEntry(i + 1, 0, 4095, 545, 22) for i in range(n))
    cues = tuple(CueEntry(f"c{k}", k, 1, True, 0) for k in range(len(takes)))
    return ShowImage(10_000, 1_000_000, 250_000, REGS, POLICIES, servos,
                     tuple(TakeEntry(f"t{k}", t) for k, t in enumerate(takes)), cues, idle)


def test_deltas_round_trip_every_code():
    rng = np.random.default_rng(0)
    changes = rng.choice([0, 0, 0, 1, -1, 7, -7, 8, -8, 300, -300, 1000], size=(400, 5))
    steps = np.clip(np.cumsum(changes, axis=0), -1000, 1000)  # every change fits 12 bits
    ticks = 2048 + np.cumsum(steps, axis=0)
    assert np.array_equal(decode_deltas(encode_deltas(ticks), ticks[0], len(ticks)), ticks)


def test_a_step_the_format_cannot_carry_is_refused():
    with pytest.raises(ValueError, match="changes by 2048 ticks in one tick"):
        encode_deltas(np.array([[0], [2048]]))


def test_the_binary_reads_back():
    a, b = synthetic_take(3.0), synthetic_take(2.0, seed=2)
    got = decode(encode(image_of(a, b, idle=1)))
    assert got["header"]["n"] == 9 and got["header"]["idle"] == 1
    assert got["header"]["period_us"] == 10_000 and got["header"]["goal_address"] == 116
    assert [c["take"] for c in got["cues"]] == [0, 1]
    assert np.array_equal(got["takes"][0], a) and np.array_equal(got["takes"][1], b)


def test_ten_minutes_of_nine_servos_at_100_hz_fit_an_esp32():
    take = synthetic_take(600.0)
    data = encode(image_of(take))
    per_servo_second = len(data) / (600 * 9)
    assert per_servo_second < 50  # under a nibble a tick: smooth steps and holds are small
    assert len(data) < 4 * 2**20
    esp32 = TARGETS["esp32"]
    assert refusals(esp32, data_bytes=len(data), n_servos=9, baudrate=1_000_000,
                    seconds=600) == []
    # The Mega's 32 KB hold a few seconds of it: refused, saying how much would fit.
    why = refusals(TARGETS["arduino"], data_bytes=len(data), n_servos=9, baudrate=1_000_000,
                   seconds=600)
    assert len(why) == 1 and "more than the 32,000 bytes" in why[0] and "minutes" in why[0]


def test_a_target_refuses_a_baud_rate_and_servo_count_it_cannot_drive():
    why = refusals(TARGETS["arduino"], data_bytes=100, n_servos=20, baudrate=3_000_000,
                   seconds=1)
    assert any("faster than the arduino's UART" in w for w in why)
    assert any("20 servos, more than the 16" in w for w in why)


def test_the_players_crc_table_is_protocol_2s():
    from sim.protocols.dynamixel2 import crc16

    text = (PLAYER_DIR / "sk_player.cpp").read_text()
    table = re.search(r"kCrcTable\[256\] PROGMEM = \{(.*?)\};", text, re.S).group(1)
    values = [int(v, 16) for v in re.findall(r"0x[0-9A-F]{4}", table)]
    # Entry i is the CRC of the one byte i (the register starts at 0).
    assert values == [crc16(bytes([i])) for i in range(256)]


def test_the_player_sources_ship_as_package_data():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs = data["tool"]["setuptools"]["package-data"]["driver.export"]
    shipped = {p for g in globs for p in PLAYER_DIR.parent.glob(g)}
    assert {PLAYER_DIR / n for n in CORE} <= shipped
    assert (PLAYER_DIR / "linux" / "arduino_shim.cpp") in shipped


def test_registers_come_from_each_protocols_table(tmp_path):
    profile = load_profile(FIGURE)
    r = registers(profile)
    assert (r.framing, r.goal_address, r.goal_bytes, r.feedback_bytes, r.feedback_error) == \
        (2, 116, 4, 7, 6)  # Torque Enable 64 .. Hardware Error Status 70
    text = FIGURE.read_text().replace('protocol = "dynamixel2"', 'protocol = "feetech-scs"')
    text = re.sub(r'model = "[^"]+"', 'model = "SCS0009"', text)
    text = re.sub(r"zero = \d+", "zero = 512", text)
    text = re.sub(r"max_speed_dps = [\d.]+", "max_speed_dps = 200", text)
    (tmp_path / "scs.toml").write_text(text)
    r = registers(load_profile(tmp_path / "scs.toml"))
    assert (r.framing, r.big_endian, r.goal_address, r.goal_bytes, r.feedback_error) == \
        (1, True, 42, 2, 0xFF)  # the status packet's error byte carries the bits


def test_a_profile_of_two_buses_is_refused(tmp_path):
    text = FIGURE.read_text().replace(
        "[servos.neck_pan]", '[buses.head]\nprotocol = "dynamixel2"\nport = "/dev/ttyUSB1"\n'
        'baudrate = 1000000\nfeedback_every = 10\n\n[servos.neck_pan]', 1)
    text = text.replace('bus = "body"\nid = 1', 'bus = "head"\nid = 1', 1)
    (tmp_path / "two.toml").write_text(text)
    with pytest.raises(ExportRefused, match=r"2 buses .* the player drives one bus"):
        registers(load_profile(tmp_path / "two.toml"))


def test_the_ram_estimate_covers_the_players_state():
    # The Linux build's sizeof(SkPlayer) for 9 servos (tests/e2e/test_export_player.py
    # checks it against the build); the estimate is what the export reports.
    assert 400 < state_bytes(9) < 600


def test_export_errors_name_what_to_do(tmp_path, capsys):
    out = tmp_path / "sketch"
    out.mkdir()
    (out / "show.bin").write_bytes(b"")
    assert main(["export", str(FIGURE), "a.json", "b.jsonl", "-o", str(out)]) != 0
    assert "already holds a sketch" in capsys.readouterr().err
    assert main(["export", str(FIGURE), "a.json", "b.jsonl", "-o", str(tmp_path / "new"),
                 "--loop", "-1"]) != 0
    assert "--loop -1" in capsys.readouterr().err


@pytest.mark.parametrize("target", sorted(TARGETS))
def test_the_board_file_names_the_bus_pins_and_baud_rate_a_builder_wires(target):
    from driver.export.sketch import board_file

    text = board_file(image_of(synthetic_take(0.1)), TARGETS[target])
    pins = {"esp32": "Serial2 (RX GPIO16, TX GPIO17)", "rp2040": "Serial1 (TX GP0, RX GP1)",
            "arduino": "Serial1 (TX1 pin 18, RX1 pin 19)"}[target]
    assert f"// The servo bus: {pins} to the adapter, at 1,000,000 bps" in text
    assert "docs/export.md" in text  # where the wiring is

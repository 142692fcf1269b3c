"""Bring-up of Dynamixel Protocol 1.0 (AX, MX) and Feetech SCS servos through the CLI,
against `spatialkey sim serve --protocol dynamixel1|feetech-scs` and the real SDKs over a
pty: scan, setup, profile new, calibrate, configure and reboot, and the whole path a
builder with a bag of factory-fresh AX-12As or SCS0009s takes, from `scan` to a
calibrated profile that `perform --sim` runs. The commands run in this process (`run_cli`,
`Scripted`); one factory line is `sim serve --factory` as a user starts it. The module's
other lines share one simulator process, each taken fresh by a test (`fresh_line`)."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys

import numpy as np
import pytest

from driver.bringup.scan import render, scan
from driver.bus import RigBus
from driver.kinematics import joint_rotation
from driver.profile import load_profile
from sim import SimulatedBus
from spatialkey import KeyframeSet
from spatialkey.performance import read_performance
from tests.cli_run import Scripted, run_cli
from tests.e2e.conftest import factory_bus, walk_pan_then_tilt
from tests.e2e.test_bringup import ENV


def _lines() -> dict[str, SimulatedBus]:
    """Every line this module's tests take (`fresh_line`), by name; not started."""
    return {
        "ax+mx out of the box": factory_bus("dynamixel1", "1:AX-12A", "1:MX-28"),
        "1.0 wheel": SimulatedBus("dynamixel1", {3: "AX-18A", 200: "MX-64"}, name="dxl"),
        "scs pwm": SimulatedBus("feetech-scs", {1: "SCS0009", 252: "SCS15"}, name="scs"),
        **{f"factory {model}": factory_bus(protocol, f"1:{model}", name=model)
           for protocol, model in (("dynamixel1", "AX-12A"), ("dynamixel1", "MX-28"),
                                   ("feetech-scs", "SCS0009"))},
        **{f"bag of {model}": factory_bus(protocol, *[f"1:{model}"] * len(ids), name=model)
           for protocol, (model, ids, _) in PATHS.items()},
        **{f"id 3 {protocol}": SimulatedBus(protocol, {3: model}, name=protocol)
           for protocol, model in FRAMED_ALIKE.items()},
        "ping only": SimulatedBus("dynamixel1", {1: "AX-12A", 5: "MX-28"}),
        "1.0 pair": SimulatedBus("dynamixel1", {11: "AX-12A", 12: "AX-12A"}),
    }


@contextlib.contextmanager
def served_factory_line(protocol: str, *servos: str):
    """`spatialkey sim serve --factory --protocol PROTOCOL` with these servos (ID:MODEL), a
    child process as a user starts it: (its port, its stderr once it has stopped)."""
    args = [sys.executable, "-m", "driver.cli", "sim", "serve", "--factory", "--protocol",
            protocol] + [a for s in servos for a in ("--servo", s)]
    child = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=ENV)
    said: list[str] = []
    try:
        _, port = child.stdout.readline().split()
        yield port, said
    finally:
        child.terminate()
        _, err = child.communicate(timeout=10)
        said.append(err)


def scan_json(port, *args) -> list[dict]:
    run = run_cli("scan", port, "--json", *args)
    assert run.returncode in (0, 1), run.stderr
    return json.loads(run.stdout)


def test_scan_finds_factory_ax_and_mx_at_their_own_rates_by_pinging_each_id(fresh_line):
    # Out of the box an AX-12A is id 1 at 1 Mbps, an MX-28 id 1 at 57 600 (the e-manual's
    # Baud Rate defaults 1 and 34): a 1.0 scan must look at both, id by id (in Protocol 1.0
    # every servo answers a broadcast PING at once: no per-id reply slots as in 2.0).
    # One sweep of every 1.0 rate, its report both as `scan` prints it and as `scan --json`
    # gives it (the CLI's own JSON is scan_json's, in the tests below). Each rate is swept
    # id by id over the low ids only: every id at 9600 baud alone takes ~4 s of wire time,
    # and the sweep of every id (to 253) is the tests' below, at one rate.
    report = scan([fresh_line("ax+mx out of the box").port], ["dynamixel1"], ids=range(8))
    text = render(report)
    by_rate = {(s["baud"], s["id"]): s for s in (f.as_json() for f in report.found)}
    assert set(by_rate) == {(1_000_000, 1), (57_600, 1)}
    ax, mx = by_rate[1_000_000, 1], by_rate[57_600, 1]
    assert (ax["protocol"], ax["model"], ax["model_number"], ax["firmware"]) == (
        "dynamixel1", "AX-12A", 12, "24")
    # 10 bit positions over 300 deg on the AX, 12 bit on the MX; both in joint mode.
    assert (ax["min_limit_ticks"], ax["max_limit_ticks"], ax["present_position"]) == (0, 1023, 512)
    assert (mx["model"], mx["min_limit_ticks"], mx["max_limit_ticks"]) == ("MX-28", 0, 4095)
    assert ax["operating_mode_name"] == mx["operating_mode_name"] == "joint"
    assert ax["operating_mode"] is None and ax["homing_offset"] is None
    assert "1000000 baud  id   1  AX-12A" in text
    assert "57600 baud  id   1  MX-28" in text
    assert "skipped dynamixel1 at 250000 baud (its vendor SDK cannot drive that rate)" in text
    assert "skipped dynamixel1 at 2250000 baud (its vendor SDK cannot drive that rate)" in (
        text)  # the MX's Baud Rate 250: dynamixel_sdk has no 2.25M
    assert "scanned 8 protocol/baud combinations" in text  # 9600 .. 3M, 4 skipped
    assert {baud for _, _, baud in report.tried} == {
        1_000_000, 57_600, 115_200, 3_000_000, 2_500_000, 500_000, 19_200, 9600}


def test_scan_names_wheel_mode_and_a_latched_error_on_1_0_and_scs(fresh_line):
    dxl, scs = fresh_line("1.0 wheel"), fresh_line("scs pwm")
    scs.poke(252, "id", 253)  # the highest SCS id (SimulatedBus starts ids at 0..252)
    dxl.poke(3, "ccw_angle_limit", 0)  # CW and CCW both 0: wheel mode
    dxl.poke(200, "cw_angle_limit", 4095)  # both 4095: the MX's multi-turn mode
    dxl.inject("hardware_error", 3, kind="overheating")
    scs.poke(253, "min_angle_limit", 0)
    scs.poke(253, "max_angle_limit", 0)  # both 0: the SCS's PWM mode
    scs.poke(1, "baud_rate", 6)  # 57 600 (SCSCL_57600)
    got1 = {s["id"]: s for s in scan_json(dxl.port, "--protocol", "dynamixel1",
                                          "--baud", 1_000_000)}
    got2 = {(s["id"], s["baud"]): s for s in scan_json(
        scs.port, "--protocol", "feetech-scs", "--baud", 1_000_000, "--baud", 57_600)}
    assert (got1[3]["model"], got1[3]["operating_mode_name"]) == ("AX-18A", "wheel")
    assert got1[3]["errors"] == ["overheating"]  # from its status packets' error byte
    assert (got1[200]["model"], got1[200]["operating_mode_name"]) == ("MX-64", "multi-turn")
    assert set(got2) == {(1, 57_600), (253, 1_000_000)}
    scs15 = got2[253, 1_000_000]
    assert (scs15["protocol"], scs15["model"], scs15["model_number"]) == (
        "feetech-scs", "SCS15", 1285)
    assert scs15["operating_mode_name"] == "PWM"
    assert got2[1, 57_600]["firmware"] == "1.6"  # major.minor, as on the STS


@pytest.mark.parametrize("protocol, model, new_baud, code", [
    ("dynamixel1", "AX-12A", 500_000, 3),  # 2 000 000 / (3 + 1)
    ("dynamixel1", "MX-28", 115_200, 16),  # out of the box at 57 600
    # The MX's own codes past the formula (e-manual MX-28, Baud Rate (4), "For BPS over
    # 250 values": 251 is 2.5M, 252 3M); dynamixel_sdk drives both.
    ("dynamixel1", "MX-28", 3_000_000, 252),
    ("feetech-scs", "SCS0009", 500_000, 1),  # SCSCL_500000
])
def test_setup_renumbers_a_factory_servo_and_sets_its_baud(fresh_line, protocol, model,
                                                           new_baud, code):
    line = fresh_line(f"factory {model}")
    factory = line.baudrate
    if protocol == "feetech-scs":
        line.poke(1, "lock", 1)  # EEPROM locked, as a servo left by Feetech's tools
    # Searched at its factory rate only, to keep the test short (the order of a full
    # search, factory rates first, is test_scan_plan's; a full 1.0 sweep is above).
    run = run_cli("setup", line.port, "--id", 6, "--baud", new_baud, "--protocol", protocol,
                  "--from-baud", factory)
    assert run.returncode == 0, run.stderr
    assert f"{model} ({protocol}): id 1 -> 6, {factory} -> {new_baud} baud" in run.stdout
    # The registers, read from the servo itself, and what a scan now finds.
    assert (line.peek(6, "id"), line.peek(6, "baud_rate")) == (6, code)
    if protocol == "feetech-scs":
        assert line.peek(6, "lock") == 1  # locked again after the writes
    after = scan_json(line.port, "--protocol", protocol, "--baud", new_baud)
    assert [(s["id"], s["baud"], s["model"]) for s in after] == [(6, new_baud, model)]


def test_setup_refuses_a_rate_the_sdk_cannot_drive_before_writing_anything(fresh_line):
    line = fresh_line("factory AX-12A")
    run = run_cli("setup", line.port, "--id", 2, "--baud", 250_000, "--protocol", "dynamixel1",
                  "--from-baud", 1_000_000)
    assert run.returncode == 1
    assert "cannot drive 250000 baud" in run.stderr and "nothing was written" in run.stderr
    assert "500000, 1000000" in run.stderr  # rates an AX takes that the SDK drives
    assert (line.peek(1, "id"), line.peek(1, "baud_rate")) == (1, 1)


def test_setup_refuses_the_mx_2_25m_and_an_ax_at_the_mx_rates(fresh_line):
    # The MX takes 2.25M (Baud Rate 250, its e-manual page) but dynamixel_sdk has no such
    # rate (pyserial could set it, as BOTHER, but the SDK's PortHandler refuses it), so the
    # servo could not be reached there; an AX has none of the MX's codes past the formula.
    runs = {}
    for model, new_baud in (("MX-28", 2_250_000), ("AX-12A", 3_000_000)):
        factory = fresh_line(f"factory {model}")
        runs[model] = run_cli("setup", factory.port, "--id", 2, "--baud", new_baud, "--protocol",
                              "dynamixel1", "--from-baud", factory.baudrate)
        (servo,) = factory.state()
        assert (servo["id"], servo["baudrate"]) == (1, factory.baudrate)  # as it came
    mx, ax = runs["MX-28"], runs["AX-12A"]
    assert mx.returncode == 1
    assert "cannot drive 2250000 baud" in mx.stderr and "nothing was written" in mx.stderr
    assert "2500000, 3000000" in mx.stderr  # the MX's rates the SDK does drive
    assert ax.returncode == 1 and "AX-12A cannot run at 3000000 baud" in ax.stderr


def test_setup_refuses_a_1_0_servo_whose_eeprom_is_locked(fresh_line):
    # Lock (47) = 1 on a 1.0 servo refuses EEPROM writes until a power cycle (the e-manual).
    line = fresh_line("factory AX-12A")
    line.poke(1, "lock", 1)
    run = run_cli("setup", line.port, "--id", 2, "--protocol", "dynamixel1", "--from-baud",
                  1_000_000)
    assert run.returncode == 1
    assert "EEPROM locked (Lock, register 47, is 1 until its power is cycled)" in run.stderr
    assert line.peek(1, "id") == 1


def test_setup_refuses_two_factory_scs_servos_sharing_id_1():
    # The line as a user serves it, a child process (the other tests' lines are the same
    # simulator, one process started from here): it says the two share an id.
    with served_factory_line("feetech-scs", "1:SCS0009", "1:SCS0009") as (port, said):
        run = run_cli("setup", port, "--id", 2, "--protocol", "feetech-scs", "--from-baud",
                      1_000_000)
    assert run.returncode == 1
    assert "garbled replies" in run.stderr and "Nothing was written" in run.stderr
    assert "bus 'bus': 2 servos share id 1; all of them answer" in said[0]


def _keys(profile, path) -> None:
    """Keys for the skeleton's joints (one servo about z each): a few angles apart."""
    joints = [j.name for j in profile.joints]
    kset = KeyframeSet(tuple(joints))
    for k, (name, cursor) in enumerate((("rest", [0.0, 0.0, 0.0]), ("left", [-0.8, 0.0, 0.0]),
                                        ("right", [0.8, 0.0, 0.0]), ("up", [0.0, 0.8, 0.0]))):
        angles = {j: (0.0 if k == 0 else 15.0 * (k - 2) + 5.0 * n) for n, j in enumerate(joints)}
        kset = kset.add(name, cursor, {j: joint_rotation("z", [angles[j]]) for j in joints})
    kset.save(path)


# What each protocol's whole path uses: two servos out of the bag, and the ids and the
# rate the builder gives them.
PATHS = {
    "dynamixel1": ("AX-12A", (2, 3), 500_000),
    "feetech-scs": ("SCS0009", (4, 5), 500_000),
}


LIMITS = {"dynamixel1": ("cw_angle_limit", "ccw_angle_limit"),
          "feetech-scs": ("min_angle_limit", "max_angle_limit")}
NO_REBOOT = {"dynamixel1": "Dynamixel Protocol 1.0", "feetech-scs": "Feetech SCS"}


@pytest.mark.parametrize("protocol", sorted(PATHS))
def test_a_bag_of_factory_servos_from_scan_to_a_calibrated_profile_that_performs(
        tmp_path, fresh_line, protocol):
    model, ids, baud = PATHS[protocol]
    out = tmp_path / "rig.toml"
    # A bag of factory-fresh servos (all id 1 at the factory rate) on one line.
    line = fresh_line(f"bag of {model}")
    # 1. Each servo out of the bag, connected alone (the others unplugged): found at the
    #    factory id and rate, then given its own id and the figure's rate.
    for slot, new_id in enumerate(ids, 1):
        line.unplug()
        line.plug(slot)
        # (The scans name the rate they look at, the factory one, to keep the test short:
        # ~1 s a rate. The search of every rate is test_scan_finds_factory_ax_and_mx_...)
        alone = scan_json(line.port, "--protocol", protocol, "--baud", 1_000_000)
        assert [(s["id"], s["baud"], s["model"]) for s in alone] == [(1, 1_000_000, model)]
        run = run_cli("setup", line.port, "--id", new_id, "--baud", baud, "--protocol",
                      protocol, "--from-baud", 1_000_000)
        assert run.returncode == 0, run.stderr
        after = scan_json(line.port, "--protocol", protocol, "--baud", baud)
        assert [(s["id"], s["baud"]) for s in after] == [(new_id, baud)]
    # 2. Daisy-chained: the same servos, at the ids and rate setup gave them.
    line.plug()
    found = scan_json(line.port, "--protocol", protocol, "--baud", baud)
    assert [(s["id"], s["baud"]) for s in found] == [(i, baud) for i in ids]
    # 3. profile new: a skeleton of this protocol that loads and passes the connect check.
    run = run_cli("profile", "new", line.port, out, "--protocol", protocol, "--baud", baud)
    assert run.returncode == 0, run.stderr
    skeleton = load_profile(out)
    assert (skeleton.buses[0].protocol, skeleton.buses[0].baudrate) == (protocol, baud)
    assert [(s.id, s.model, s.zero_ticks) for s in skeleton.servos] == [
        (i, model, 512) for i in ids]  # the middle of 0..1023
    with RigBus(skeleton, timeout_slack_ms=250) as bus:
        assert set(bus.read_positions()) == {f"servo_{i}" for i in ids}
    # 4. calibrate, the hand moves scripted, the confirmations typed on stdin.
    first, second = (f"servo_{i}" for i in ids)
    with Scripted("calibrate", out, "--port", line.port, "--yes") as cal:
        cal.until("step 1")
        assert [line.peek(i, "torque_enable") for i in ids] == [0, 0]
        for a, b in [(200, 300), (850, 700), (512, 512)]:
            line.hand_move(ids[0], a)
            line.hand_move(ids[1], b)
            cal.send("s")
            cal.until("range")
        cal.send()
        cal.until("step 2")
        line.hand_move(ids[0], 520)
        line.hand_move(ids[1], 500)
        cal.send()
        cal.until(f"step 3: move `{first}`")
        line.hand_move(ids[0], 600)  # up in ticks is positive for the first ...
        cal.send()
        cal.until(f"step 3: move `{second}`")
        line.hand_move(ids[1], 420)  # ... and down for the second: mounted the other way
        cal.send()
        assert cal.finish() == 0, cal.seen
    profile = load_profile(out)
    # 5. configure: the servos' own limits become the calibrated range, Return Delay
    #    Time 0 (the AX leaves the factory at 250, 500 us); a second run has nothing to do.
    conf = run_cli("configure", out, "--yes")
    assert conf.returncode == 0, conf.stdout + conf.stderr
    low_reg, high_reg = LIMITS[protocol]
    for s in profile.servos:
        assert (line.peek(s.id, low_reg), line.peek(s.id, high_reg)) == s.tick_limits
        assert line.peek(s.id, "return_delay_time") == 0
    again = run_cli("configure", out, "--yes")
    assert again.returncode == 0 and "already hold what the profile needs" in again.stdout
    # 6. reboot: these servos have no REBOOT instruction; it says so, and what to do.
    line.inject("hardware_error", ids[0], kind="overload")
    reboot = run_cli("reboot", out)
    assert reboot.returncode == 1
    assert (f"servo {ids[0]} ({first}): hardware error overload; {NO_REBOOT[protocol]} "
            "servos have no REBOOT instruction: remove the cause, then power-cycle the "
            "servo") in reboot.stderr
    got = {s.name: (s.zero_ticks, s.direction, s.min_deg, s.max_deg) for s in profile.servos}
    # 1024 ticks over 300 deg (3.413 ticks/deg) on both models. First: seen 200..850 around
    # 520, -93.75..96.68 deg, 2 inside and rounded inwards; second, direction -1: seen
    # 300..700 around 500, -58.59..58.59 deg.
    assert got == {first: (520, 1, -91.7, 94.6), second: (500, -1, -56.5, 56.5)}
    # 7. The calibrated figure performs on the simulator.
    keys = tmp_path / "keys.json"
    _keys(profile, keys)
    record = tmp_path / "take.jsonl"
    run = run_cli("perform", out, keys, "--sim", "--input", "figure8", "--duration", "0.5",
                  "--rate", "max", "--record", record, "--status", "plain", "--priority",
                  "normal")
    assert run.returncode == 0, run.stdout + run.stderr
    goals = read_performance(record).goal_ticks()
    assert len(goals) > 10 and np.ptp(goals, axis=0).max() > 10  # the goals moved
    low, high = zip(*(s.tick_limits for s in profile.servos), strict=True)
    assert (goals >= np.array(low)).all() and (goals <= np.array(high)).all()


#: A servo of each protocol whose PING is the same bytes, for the test below.
FRAMED_ALIKE = {"feetech-sts": "STS3215", "feetech-scs": "SCS0009", "dynamixel1": "AX-12A"}


def test_protocols_framed_alike_each_list_only_their_own_servos(fresh_line):
    # A 1.0 PING and a Feetech PING are the same bytes, so an STS answers a 1.0 or SCS search
    # too; it reads there as no known model and is left to its own protocol's search.
    everything = ("--protocol", "dynamixel1", "--protocol", "feetech-sts", "--protocol",
                  "feetech-scs", "--baud", 1_000_000)
    lines = [fresh_line(f"id 3 {protocol}") for protocol in FRAMED_ALIKE]
    found = {line.protocol: [(s["protocol"], s["id"], s["model"])
                             for s in scan_json(line.port, *everything)]
             for line in lines}
    assert found == {"feetech-sts": [("feetech-sts", 3, "STS3215")],
                     "feetech-scs": [("feetech-scs", 3, "SCS0009")],
                     "dynamixel1": [("dynamixel1", 3, "AX-12A")]}


def test_scan_names_a_1_0_servo_that_answers_ping_only(fresh_line):
    # Status Return Level 0: a 1.0 servo answers PING and nothing else (the e-manual), so
    # scan can tell it is there but not what it is; it says so and what to do.
    line = fresh_line("ping only")
    line.poke(5, "status_return_level", 0)
    found = {s["id"]: s for s in scan_json(line.port, "--protocol", "dynamixel1",
                                           "--baud", 1_000_000)}
    assert set(found) == {1, 5} and found[1]["model"] == "AX-12A"
    assert found[5]["model"] == "unknown"
    assert "Status Return Level (register 16) is 0" in found[5]["note"]


def test_setup_walks_a_1_0_profile_one_servo_at_a_time(tmp_path, fresh_line):
    from tests.e2e.test_bringup import TWO_SERVOS

    path = tmp_path / "pair.toml"
    path.write_text(TWO_SERVOS.replace('"feetech-sts"', '"dynamixel1"').replace(
        '"STS3215"', '"AX-12A"').replace("zero = 2048", "zero = 512"))
    line = fresh_line("1.0 pair")
    with Scripted("setup", path, "--port", line.port, "--from-baud", 1_000_000) as run:
        run.until("connect only `pan`")
        line.inject("absent", 12)  # only pan is connected
        run.send()
        walk_pan_then_tilt(run, line)
    line.clear_faults()
    assert (line.peek(1, "model_number"), line.peek(2, "model_number")) == (12, 12)
    assert "all 2 servo(s) set up" in run.seen, run.seen

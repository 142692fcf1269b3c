import argparse
import json
from pathlib import Path

import pytest

from driver.bench import input as bench_input
from driver.cli import devices as cli
from driver.cli import main
from driver.input.devices import DeviceInfo, FakeBackend, FakeDevice, recognise
from tests.bench_headlines import assert_headlines
from tests.driver.input import descriptors as d

INPUT_PAGE = Path(__file__).parents[3] / "docs" / "input-devices.md"


def backend_with(*entries):
    devices = [FakeDevice(DeviceInfo(path=f"/dev/hidraw{i}".encode(), vendor_id=v, product_id=p,
                                     product=name), rdesc, lambda: 0.0)
               for i, (v, p, name, rdesc) in enumerate(entries)]
    return FakeBackend(devices)


def test_no_devices_says_so_prints_the_udev_rule_and_exits_0(capsys):
    assert cli._run(argparse.Namespace(json=False), backend=FakeBackend()) == 0
    out = capsys.readouterr().out
    assert out.startswith("No HID devices found.")
    assert cli.UDEV_RULE in out and cli.UDEV_RULES_FILE in out and "udevadm trigger" in out


def test_real_hidapi_enumeration_exits_0(capsys):
    assert main(["devices"]) == 0
    assert capsys.readouterr().out.strip()


def test_lists_what_was_recognised(capsys):
    backend = backend_with((0x046D, 0xC626, "SpaceNavigator", d.SPACENAVIGATOR),
                           (0x0810, 0x0001, "Twin USB Gamepad", d.GAMEPAD),
                           (0x11C0, 0x5606, "Raptor MACH 2", d.RAPTOR_MACH2),
                           (0x06A3, 0xFF0D, "Saitek pad", d.SAITEK_GAMEPAD),
                           (0x1234, 0x0001, "Broken", bytes.fromhex("05 01 c0")),
                           (0x046D, 0xC077, "USB Optical Mouse", bytes.fromhex(
                               "05 01 09 02 a1 01 09 30 75 08 95 01 81 06 c0")))
    cli._run(argparse.Namespace(json=False), backend=backend)
    out = capsys.readouterr().out
    assert ("046d:c626  /dev/hidraw0  SpaceNavigator\n    3D mouse: SpaceNavigator; 2 buttons, "
            "e-stop button1+button2 together (use --input spacemouse)") in out
    assert ("joystick/gamepad: axes x, y, z, rz; 12 buttons, e-stop button10 "
            "(use --input joystick:0810:0001)") in out
    assert ("joystick/gamepad: axes x, y, rx, z, rz, ry, slider; 29 buttons, e-stop button10 "
            "(use --input joystick:11c0:5606)") in out
    assert "joystick/gamepad: axes x, y; 12 buttons, e-stop button10" in out
    assert "refused: HID report descriptor, byte 2: End Collection" in out
    assert "046d:c077" in out and "not an input device spatialkey uses" in out
    # The broken device opened fine: its descriptor is no permission problem.
    assert "no permission changes that" in out and cli.UDEV_RULE not in out


def test_a_refused_descriptor_is_not_a_permission_problem(capsys):
    backend = backend_with((0x1234, 0x0001, "Broken", bytes.fromhex("05 01 c0")),
                           (0x046D, 0xC626, "SpaceNavigator", d.SPACENAVIGATOR))
    backend.devices[1].denied = True
    found = recognise(backend.devices[0].info, backend)
    assert found.problem and not found.denied
    denied = recognise(backend.devices[1].info, backend)
    assert "permission denied" in denied.problem and denied.denied
    cli._run(argparse.Namespace(json=True), backend=backend)
    entries = json.loads(capsys.readouterr().out)["devices"]
    assert [e["denied"] for e in entries] == [False, True]
    cli._run(argparse.Namespace(json=False), backend=backend)
    out = capsys.readouterr().out
    assert "1234:0001  /dev/hidraw0  Broken\n    refused: HID report descriptor" in out
    assert "3D mouse: SpaceNavigator, but unreadable: cannot open" in out
    assert cli.UDEV_RULE in out  # for the denied one


def test_joystick_search_tells_a_refused_descriptor_from_a_missing_permission():
    from driver.errors import InputError
    from driver.input import open_source

    backend = backend_with((0x1234, 0x0001, "Broken", bytes.fromhex("05 01 c0")))
    with pytest.raises(InputError) as refused:
        open_source("joystick", None, lambda: 0.0, backend=backend)
    assert "declare a report descriptor spatialkey refuses" in str(refused.value)
    assert "udev" not in str(refused.value)
    backend.devices[0].denied = True
    with pytest.raises(InputError, match="could not be opened: install the udev rule"):
        open_source("joystick", None, lambda: 0.0, backend=backend)


def test_devices_keep_a_device_whose_usage_range_was_cut_and_say_so(capsys):
    backend = backend_with((0x1234, 0x0002, "Wide pad", d.HUGE_USAGE_RANGE),
                           (0x1234, 0x0003, "Pen", d.WIDE_FIELDS),
                           (0x1234, 0x0004, "Touch", d.LONG_VENDOR_REPORT))
    cli._run(argparse.Namespace(json=False), backend=backend)
    out = capsys.readouterr().out
    assert ("joystick/gamepad: axes x; 12288 buttons, e-stop button10 "
            "(use --input joystick:1234:0002)\n    note: HID report descriptor, byte 37: usage "
            "range 0x90001..0x9ffff cut to 12288 usages") in out
    assert "joystick/gamepad: axes x; 8 buttons" in out
    assert "joystick/gamepad: axes x, y; 0 buttons, no e-stop button" in out
    assert "refused" not in out and "unreadable" not in out


def test_json_output(capsys):
    backend = backend_with((0x256F, 0xC62E, "SpaceMouse Wireless", d.SPACEMOUSE_WIRELESS))
    cli._run(argparse.Namespace(json=True), backend=backend)
    (entry,) = json.loads(capsys.readouterr().out)["devices"]
    assert entry["kind"] == "spacemouse" and entry["ids"] == "256f:c62e"
    assert entry["axes"] == ["x", "y", "z", "rx", "ry", "rz"]
    assert entry["estop"] == "button1+button2 together"


def test_unknown_3dconnexion_product_is_still_a_3d_mouse():
    backend = backend_with((0x256F, 0xC6FF, "", d.SPACEMOUSE_WIRELESS))
    found = recognise(backend.devices[0].info, backend)
    assert (found.kind, found.buttons) == ("spacemouse", 2)
    assert "unknown model" in found.model


def test_a_3d_mouse_without_permission_is_listed_with_the_fix(capsys):
    backend = backend_with((0x046D, 0xC626, "SpaceNavigator", d.SPACENAVIGATOR))
    backend.devices[0].denied = True
    cli._run(argparse.Namespace(json=False), backend=backend)
    out = capsys.readouterr().out
    assert "3D mouse: SpaceNavigator, but unreadable: cannot open HID device 046d:c626 " \
           "(permission denied)" in out
    assert cli.UDEV_RULE in out


def test_the_input_devices_page_carries_the_same_udev_rule():
    assert cli.UDEV_RULE in INPUT_PAGE.read_text()


def test_bench_section_runs_and_reports_its_ratio():
    out = bench_input.run(quick=True)
    assert_headlines(bench_input, out)  # what `spatialkey bench` prints first
    assert out["ratio"] == max(out["spacemouse_report_to_cursor_us"],
                               out["descriptor_report_to_cursor_us"]) / out["tick_budget_us"]
    assert out["decode_ratio_vs_hidtools"] > 0 and out["worst_parse_ratio_vs_hidtools"] > 0


def test_watch_prints_the_mapped_cursor_and_actions(capsys):
    from driver.input.config import InputConfig
    from driver.input.devices import FakeClock

    clock = FakeClock()
    device = FakeDevice(DeviceInfo(b"/dev/hidraw0", 0x046D, 0xC626, "SpaceNavigator"),
                        d.SPACENAVIGATOR, clock)
    device.send(bytes([1, 0x5E, 0x01, 0, 0, 0, 0]), at_s=0.0)  # full +x
    device.send(bytes([3, 1, 0]), at_s=0.05)
    cfg = InputConfig(deadzone=0.0, expo=0.0)
    assert cli.watch("spacemouse", cfg, 0.095, 100.0, FakeBackend([device]), clock,
                     clock.tick) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == ("watching SpaceNavigator 046d:c626 (e-stop: button1+button2 together); "
                        "Ctrl-C stops")
    assert len(lines) == 11 and lines[-1].startswith("cursor +0.090 +0.000 +0.000")
    assert [line.endswith("set_key") for line in lines[1:]].count(True) == 1


def test_watch_with_a_profile(capsys):
    profile = Path(__file__).parents[3] / "hw_profiles" / "dxl_figure.toml"
    assert main(["devices", "--watch", "figure8", "--profile", str(profile),
                 "--seconds", "0.05", "--rate-hz", "100"]) == 0
    assert "watching built-in figure-eight" in capsys.readouterr().out


def test_the_bench_worst_descriptor_is_the_parsers_bound():
    from driver.errors import InputError
    from driver.input.hid import MAX_INPUT_VALUES, parse_descriptor

    desc = parse_descriptor(bench_input.WORST_DESCRIPTOR)
    assert sum(len(f.names) for r in desc.reports.values() for f in r.fields) \
        == MAX_INPUT_VALUES
    one_more = bench_input.WORST_DESCRIPTOR[:-1] + bytes.fromhex("85 0c 09 01 95 01 81 02 c0")
    with pytest.raises(InputError, match="more than 131072 values"):
        parse_descriptor(one_more)


def test_the_input_devices_page_has_a_row_for_every_input_kind():
    from driver.input import kinds

    rows = {line.split("|")[1].strip().strip("`").split("[")[0].split(":")[0]
            for line in INPUT_PAGE.read_text().splitlines() if line.startswith("| `")}
    missing = [name for name in kinds.kinds() if name not in rows]
    assert not missing, f"docs/input-devices.md has no row for --input {missing}"

import os
import pty
import struct

import numpy as np
import pytest

from driver.errors import InputError
from driver.input import decode_keys, open_source
from driver.input.config import InputConfig
from driver.input.devices import (
    DeviceInfo,
    FakeBackend,
    FakeClock,
    FakeDevice,
    spacemouse_decoder,
)
from driver.input.hid import parse_descriptor
from tests.driver.input import descriptors as d


def rig(vendor, product, descriptor, **config):
    clock = FakeClock(100.0)
    device = FakeDevice(DeviceInfo(path=b"/dev/hidraw7", vendor_id=vendor, product_id=product,
                                   product="test device"), descriptor, clock)
    return clock, device, FakeBackend([device]), InputConfig(**config)


def axes(rid, *values):
    return bytes([rid]) + struct.pack(f"<{len(values)}h", *values)


def test_spacenavigator_split_reports_drive_the_cursor_in_rate_mode():
    clock, dev, backend, cfg = rig(0x046D, 0xC626, d.SPACENAVIGATOR, deadzone=0.0, expo=0.0)
    with open_source("spacemouse", cfg, clock, backend=backend) as src:
        assert src.description.startswith("SpaceNavigator 046d:c626")
        dev.send(axes(1, 350, -175, 0))  # full right, half pushed away from the user
        dev.send(axes(2, 10, 20, 30))
        for _ in range(10):
            state = src.poll(clock.tick(0.01))
        # 1.0 unit/s at full deflection, 0.1 s; y inverted: -175/350 → +0.5 → 0.05
        assert state.cursor == pytest.approx([0.1, 0.05, 0.0])
        assert src.stats["reports"] == 2
        # between reports the last value keeps integrating (up to stale_after_s)
        assert src.poll(clock.tick(0.1)).cursor[0] == pytest.approx(0.2)
        dev.send(axes(1, 0, 0, 0))
        still = src.poll(clock.tick(0.1)).cursor
        assert src.poll(clock.tick(1.0)).cursor == pytest.approx(still)
    assert dev.open_handles == 0


def deflected_for(dev, start_s, seconds, x=350):
    """Reports every 8 ms, as a real 3D mouse sends them while deflected (even held still)."""
    for i in range(int(seconds / 0.008)):
        dev.send(axes(1, x, 0, 0), at_s=start_s + i * 0.008)


def test_a_3d_mouse_that_stops_reporting_while_deflected_stops_the_cursor():
    clock, dev, backend, cfg = rig(0x046D, 0xC626, d.SPACENAVIGATOR, deadzone=0.0, expo=0.0)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    deflected_for(dev, clock.now_s, 0.2)  # full +x, then the link stalls: no zero report
    path = [src.poll(clock.tick(0.01)).cursor[0] for _ in range(100)]
    # 1.0 unit/s at full deflection: 0.2 s of reports, then at most 0.25 s until stale
    assert path[-1] == pytest.approx(path[50]) and 0.4 <= path[-1] <= 0.46
    assert src.stats["stale"] == 1
    deflected_for(dev, clock.now_s, 0.05, x=-350)  # reports again: the cursor follows
    for _ in range(5):
        back = src.poll(clock.tick(0.01)).cursor[0]
    assert back == pytest.approx(path[-1] - 0.05)


def test_held_still_but_reporting_keeps_moving_and_sticks_never_go_stale():
    clock, dev, backend, cfg = rig(0x046D, 0xC626, d.SPACENAVIGATOR, deadzone=0.0, expo=0.0)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    deflected_for(dev, clock.now_s, 0.6, x=175)  # the same value every 8 ms
    for _ in range(50):
        state = src.poll(clock.tick(0.01))
    assert state.cursor[0] == pytest.approx(0.25) and src.stats["stale"] == 0
    # a stick holds its position without reporting: position mode keeps it
    clock, dev, backend, cfg = rig(0x0810, 0x0001, d.GAMEPAD, deadzone=0.0, expo=0.0)
    pad = open_source("joystick", cfg, clock, backend=backend)
    dev.send(bytes([255, 128, 128, 128, 0, 0x80]))
    held = [pad.poll(clock.tick(0.1)).cursor[0] for _ in range(20)]
    assert held == pytest.approx([1.0] * 20) and pad.stats["stale"] == 0


def test_stale_timeout_can_be_turned_off():
    clock, dev, backend, cfg = rig(0x046D, 0xC626, d.SPACENAVIGATOR, deadzone=0.0, expo=0.0,
                                   stale_after_s=0.0)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    dev.send(axes(1, 350, 0, 0))
    for _ in range(100):
        x = src.poll(clock.tick(0.01)).cursor[0]
    assert x == pytest.approx(1.0) and src.stats["stale"] == 0  # integrated to the box edge


def test_spacemouse_wireless_combined_report_and_buttons():
    clock, dev, backend, cfg = rig(0x256F, 0xC62E, d.SPACEMOUSE_WIRELESS, deadzone=0.0, expo=0.0)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    dev.send(axes(1, 0, 0, -350, 100, 100, 100))  # puck pulled up: cursor +z
    dev.send(bytes([3, 0b01, 0]))
    state = src.poll(clock.tick(0.05))
    assert state.cursor == pytest.approx([0, 0, 0.05])
    assert state.buttons == 1 and state.actions == ("set_key",)
    assert src.poll(clock.tick()).actions == ()  # held: no second action
    dev.send(bytes([3, 0, 0]))
    dev.send(bytes([3, 0b10, 0]))
    assert src.poll(clock.tick()).actions == ("record",)
    src.close()
    src.close()


def test_every_pending_report_is_drained_each_tick():
    clock, dev, backend, cfg = rig(0x046D, 0xC626, d.SPACENAVIGATOR)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    for x in range(50):
        dev.send(axes(1, x, 0, 0))
    src.poll(clock.tick())
    assert src.stats["reports"] == 50 and src.values["x"] == 49 and not dev.queue


def test_the_3d_mouse_decoder_is_the_descriptor_clamped_to_its_range():
    for rdesc, report in ((d.SPACENAVIGATOR, axes(1, -3, 4, 400)),
                          (d.SPACENAVIGATOR, axes(2, 7, -8, -9)),
                          (d.SPACEMOUSE_WIRELESS, axes(1, 1, 2, 3, -4, -500, -6)),
                          (d.SPACEMOUSE_WIRELESS, bytes([3, 2, 0]))):
        parsed = parse_descriptor(rdesc).decode(report)
        assert spacemouse_decoder(parse_descriptor(rdesc), "256f:c62e")(report) == {
            k: max(-350, min(350, v)) for k, v in parsed.items()}


def test_3d_mouse_padding_bits_are_not_buttons():
    # The SpaceNavigator's button report: 2 buttons, then 14 constant bits. The fixed
    # layout once read those as buttons 3..16.
    clock, dev, backend, cfg = rig(0x046D, 0xC626, d.SPACENAVIGATOR)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    dev.send(bytes([3, 0b1111_1101, 0xFF]))
    state = src.poll(clock.tick())
    assert state.buttons == 0b01 and state.actions == ("set_key",)
    assert {k for k in src.values if k.startswith("button")} == {"button1", "button2"}
    assert spacemouse_decoder(parse_descriptor(d.SPACENAVIGATOR), "046d:c626")(
        bytes([3, 0xFF, 0xFF])) == {"button1": 1, "button2": 1}


def test_3d_mouse_reports_without_axes_or_buttons_are_ignored_not_skipped():
    # Report 4 is an LED output; a 3D mouse whose descriptor declares a vendor input report
    # (battery, say) sends reports that carry neither axes nor buttons.
    rdesc = d.SPACEMOUSE_WIRELESS[:-1] + bytes.fromhex(
        "a1 02 85 17 06 00 ff 09 01 15 00 26 ff 00 75 08 95 01 81 02 c0 c0")
    clock, dev, backend, cfg = rig(0x256F, 0xC62E, rdesc)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    dev.send(bytes([0x17, 87]))
    dev.send(bytes([9, 0]))  # not declared at all: a bad report
    src.poll(clock.tick())
    assert (src.stats["ignored"], src.stats["skipped"], src.stats["reports"]) == (1, 1, 0)


def test_a_3d_mouse_whose_descriptor_lacks_axes_is_refused_and_closed():
    clock, dev, backend, cfg = rig(0x256F, 0xC62E, d.GAMEPAD)
    with pytest.raises(InputError, match=r"3D mouse 256f:c62e: .*declares no rx, ry axis"):
        open_source("spacemouse", cfg, clock, backend=backend)
    assert dev.open_handles == 0
    clock, dev, backend, cfg = rig(0x256F, 0xC62E, bytes.fromhex("05 01 c0"))
    with pytest.raises(InputError, match=r"HID device 256f:c62e \(test device\): HID report "
                                         r"descriptor, byte 2: End Collection"):
        open_source("spacemouse", cfg, clock, backend=backend)
    assert dev.open_handles == 0


def test_gamepad_through_its_descriptor_in_position_mode():
    clock, dev, backend, cfg = rig(0x0810, 0x0001, d.GAMEPAD, deadzone=0.0, expo=0.0)
    src = open_source("joystick", cfg, clock, backend=backend)
    assert src.kind == "joystick" and src.settings.mode == "position"
    # x full right, y 0 = stick pushed up (cursor +y), z unused, rz 255 (cursor -z); hat released
    dev.send(bytes([255, 0, 128, 255, 0b100, 0x80]))
    state = src.poll(clock.tick())
    assert state.cursor == pytest.approx([1.0, 1.0, -1.0])
    assert state.actions == ("record",)


def test_dualshock4_options_button_is_the_default_estop():
    clock, dev, backend, cfg = rig(0x054C, 0x05C4, d.DUALSHOCK4_USB)
    src = open_source("joystick", cfg, clock, backend=backend)
    assert src.estop == "button10"
    dev.send(bytes([1, 128, 128, 128, 128, 0x08, 1 << 5, 0, 0, 0]) + bytes(54))  # Options
    assert src.poll(clock.tick()).actions == ("estop",)


def test_two_button_3d_mouse_stops_on_both_buttons():
    clock, dev, backend, cfg = rig(0x046D, 0xC626, d.SPACENAVIGATOR)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    assert src.estop == "button1+button2 together"
    dev.send(bytes([3, 0b01, 0]))
    assert src.poll(clock.tick()).actions == ("set_key",)
    dev.send(bytes([3, 0b11, 0]))
    assert src.poll(clock.tick()).actions == ("estop",)


def test_joystick_with_report_ids_merges_reports():
    clock, dev, backend, cfg = rig(0x044F, 0xB10A, d.REPORT_IDS, deadzone=0.0, expo=0.0)
    src = open_source("joystick:044f:b10a", cfg, clock, backend=backend)
    dev.send(bytes([1, 127, 0]))
    dev.send(bytes([3, 0, 0, 0]))  # slider 0 → cursor z: -(-1) = +1
    state = src.poll(clock.tick())
    assert state.cursor == pytest.approx([1.0, 0.0, 1.0])


def test_reports_longer_than_a_usb_packet_are_read_whole():
    # A DualShock 4 over Bluetooth sends reports of 78 to 547 bytes; the fake cuts every
    # read to the handle's read size, as hidraw does, so a short read would be skipped.
    clock, dev, backend, cfg = rig(0x054C, 0x05C4, d.DUALSHOCK4_BLUETOOTH, deadzone=0.0,
                                   expo=0.0)
    src = open_source("joystick", cfg, clock, backend=backend)
    dev.send(bytes([0x12, 0xC0]) + bytes(140))
    dev.send(bytes([0x19, 0x01]) + bytes(545))  # the longest report this pad declares
    dev.send(bytes([1, 255, 128, 128, 0, 0x08, 0, 0, 0, 0]))
    state = src.poll(clock.tick())
    assert src.stats["skipped"] == 0 and src.stats["reports"] == 3, src.stats["last_error"]
    assert src.values["ff00:0022"] == 0xC0 and src.values["ff00:0030"] == 0x01
    assert state.cursor == pytest.approx([1.0, 0.0, 1.0], abs=0.01)  # x right, rz 0: stick up


def test_dualshock4_bluetooth_full_reports_carry_sticks_and_buttons():
    clock, dev, backend, cfg = rig(0x054C, 0x05C4, d.DUALSHOCK4_BLUETOOTH, deadzone=0.0,
                                   expo=0.0)
    src = open_source("joystick", cfg, clock, backend=backend)
    # report 0x11 as the pad sends it: 2 bytes, then report 1's payload, then sensors and CRC
    payload = bytes([255, 128, 128, 0, 0x08, 0, 0, 0, 0])
    dev.send(bytes([0x11, 0xC0, 0x00]) + payload + bytes(66))
    state = src.poll(clock.tick())
    assert state.cursor == pytest.approx([1.0, 0.0, 1.0], abs=0.01) and not state.actions
    dev.send(bytes([0x11, 0xC0, 0x00]) + payload[:5] + bytes([1 << 5]) + payload[6:] + bytes(66))
    assert src.poll(clock.tick()).actions == ("estop",)  # Options


def test_a_3d_mouse_report_longer_than_declared_is_read_to_the_declared_length():
    # Reads ask for the descriptor's longest input report (13 bytes here); hidraw cuts a
    # longer report (e.g. a receiver's) to that, and what the descriptor declares is read.
    clock, dev, backend, cfg = rig(0x256F, 0xC62E, d.SPACEMOUSE_WIRELESS)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    dev.send(bytes([3, 0b10]) + bytes(98))
    assert src.poll(clock.tick()).buttons == 0b10 and src.stats["reports"] == 1
    assert src._handle.read_size == 13


def test_bad_reports_are_skipped_and_counted_never_raised():
    clock, dev, backend, cfg = rig(0x044F, 0xB10A, d.REPORT_IDS)
    src = open_source("joystick", cfg, clock, backend=backend)
    dev.send(bytes([1, 1]))  # truncated
    dev.send(bytes([42, 0, 0]))  # unknown id
    dev.send(bytes([1, 5, 6]))
    src.poll(clock.tick())
    assert src.stats["skipped"] == 2 and src.stats["reports"] == 1
    assert "report id 42" in src.stats["last_error"]
    assert src.values["x"] == 5


def test_a_bad_input_table_closes_the_device_it_opened():
    from driver.errors import ProfileError
    from driver.input.config import parse_input_config

    clock, dev, backend, _ = rig(0x054C, 0x05C4, d.DUALSHOCK4_USB)
    cfg = parse_input_config({"buttons": {"button10": "record"}}, "rig.toml")
    with pytest.raises(ProfileError, match="default e-stop"):
        open_source("joystick", cfg, clock, backend=backend)
    assert dev.open_handles == 0


def test_unplugged_device_raises():
    clock, dev, backend, cfg = rig(0x046D, 0xC626, d.SPACENAVIGATOR)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    dev.unplugged = True
    with pytest.raises(InputError, match="046d:c626 stopped answering"):
        src.poll(clock.tick())


def test_no_device_found_says_what_to_do():
    clock, _, _, cfg = rig(0x046D, 0xC626, d.SPACENAVIGATOR)
    with pytest.raises(InputError, match=r"no 3Dconnexion 3D mouse found.*spatialkey devices"):
        open_source("spacemouse", cfg, clock, backend=FakeBackend())
    with pytest.raises(InputError, match="no HID joystick or gamepad found"):
        open_source("joystick", cfg, clock, backend=FakeBackend())
    with pytest.raises(InputError, match="no HID device matches '1234:5678'"):
        open_source("joystick:1234:5678", cfg, clock, backend=FakeBackend())
    with pytest.raises(InputError, match="unknown input 'mouse'"):
        open_source("mouse", cfg, clock)


# --- keyboard ------------------------------------------------------------------------------

def test_decode_keys_handles_sequences_split_across_reads():
    keys, rest = decode_keys(b"\x1b[A\x1b[5~ x\r\x1b[")
    assert keys == ["up", "pgup", "space", "x", "enter"] and rest == b"\x1b["
    keys, rest = decode_keys(rest + b"D\x1b[1;5Cq\x1b[1;9C")
    # Ctrl-right is a coarse step; an unknown modifier (9: Meta) is skipped whole.
    assert keys == ["left", "coarse-right", "q"] and rest == b""


def test_shift_and_ctrl_arrows_step_fine_and_coarse_on_a_grid():
    master, slave = pty.openpty()
    clock = FakeClock()
    from driver.input import KeyboardSource

    src = KeyboardSource(InputConfig().settings_for("keyboard"), clock, fd=slave)
    try:
        # The default box is -1..1: a plain step is 0.1, Shift 0.01, Ctrl (or Alt) 0.5.
        os.write(master, b"\x1b[C" * 3 + b"\x1b[1;2C" * 3 + b"\x1b[1;5A" + b"\x1b[1;3B"
                 + b"\x1b[5;2~")
        src.poll(clock.tick(0.01))
        assert src.target.tolist() == [0.33, 0.0, 0.01]  # on the grid: no float dust
        os.write(master, b"\x1b[1;2D" * 33)
        src.poll(clock.tick(0.01))
        assert src.target.tolist() == [0.0, 0.0, 0.01]
    finally:
        src.close()
        os.close(master)
        os.close(slave)


def test_keyboard_source_over_a_pty():
    master, slave = pty.openpty()
    clock = FakeClock()
    from driver.input import KeyboardSource

    cfg = InputConfig()
    src = KeyboardSource(cfg.settings_for("keyboard"), clock, fd=slave)
    try:
        os.write(master, b"\x1b[C\x1b[C\x1b[5~ ")  # right twice, PgUp, space
        state = src.poll(clock.tick(0.01))
        assert state.actions == ("set_key",)
        for _ in range(30):
            state = src.poll(clock.tick(0.01))
        # each press moves the target 5% of the 2-wide box; the cursor slews there
        assert state.cursor == pytest.approx([0.2, 0.0, 0.1])
        assert src.poll(clock.tick(0.01)).actions == ()
    finally:
        src.close()
        os.close(master)
        os.close(slave)


def test_keyboard_needs_a_terminal(tmp_path):
    from driver.input import KeyboardSource

    with open(tmp_path / "f", "w") as f, pytest.raises(InputError, match="needs a terminal"):
        KeyboardSource(InputConfig().settings_for("keyboard"), FakeClock(), fd=f.fileno())


# --- scripts and figure-eight --------------------------------------------------------------

def test_csv_script_is_interpolated_and_buttons_fire_once(tmp_path):
    path = tmp_path / "path.csv"
    path.write_text("# a test path\nt,x,y,z,buttons\n0,0,0,0,0\n1,1,0.5,0,1\n2,1,0.5,-2,0\n")
    clock = FakeClock()
    src = open_source(f"script:{path}", None, clock)
    assert src.duration_s == 2.0
    states = [src.poll(clock.now_s + 0.25 * i) for i in range(13)]
    assert states[2].cursor == pytest.approx([0.5, 0.25, 0])
    assert states[5].cursor == pytest.approx([1.0, 0.5, -0.5])
    assert states[12].cursor == pytest.approx([1.0, 0.5, -1.0])  # held, clamped to the box
    assert [s.actions for s in states].count(("set_key",)) == 1


def test_jsonl_script(tmp_path):
    path = tmp_path / "path.jsonl"
    path.write_text('{"t": 0, "x": 0, "y": 0, "z": 0}\n{"t": 2, "x": 0, "y": 0, "z": 1}\n')
    clock = FakeClock()
    src = open_source(f"script:{path}", None, clock)
    src.poll(clock.now_s)
    assert src.poll(clock.tick(1.0)).cursor == pytest.approx([0, 0, 0.5])


@pytest.mark.parametrize(("text", "match"), [
    ("", "has no samples"),
    ("t,x,y\n0,0,0\n", "line 1: the CSV header must name t, x, y, z.*missing z"),
    ("t,x,y,z\n0,0,0\n", "line 2: 3 values, the header has 4"),
    ("t,x,y,z\n0,0,0,zero\n", "line 2: t, x, y, z must be numbers"),
    ("t,x,y,z\n1,0,0,0\n1,0,0,0\n", "line 3: t = 1 does not increase"),
    ("t,x,y,z\n0,nan,0,0\n", "line 2: values must be finite"),
    ('{"t": 0, "x": 0, "y": 0, "z": 0}\n{"t": 1, "x": 0}\n', "line 2: missing 'y'"),
    ('{"t": 0, "x": 0, "y": 0, "z": 0}\n{"t": 1,\n', "line 2: not valid JSON"),
])
def test_script_errors_name_file_and_line(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        open_source(f"script:{path}", None, FakeClock())
    assert str(path) in str(info.value)


def test_missing_script_file(tmp_path):
    with pytest.raises(InputError, match="cannot read the cursor script"):
        open_source(f"script:{tmp_path / 'nope.csv'}", None, FakeClock())


def test_figure8_is_deterministic_smooth_and_inside_the_box():
    cfg = InputConfig().with_box(((0, 0, 0), (4, 2, 2)))
    clock = FakeClock()
    a, b = open_source("figure8", cfg, clock), open_source("figure8", cfg, clock)
    path = np.array([a.poll(clock.now_s + t).cursor for t in np.arange(0, 16, 0.01)])
    again = np.array([b.poll(clock.now_s + t).cursor for t in np.arange(0, 16, 0.01)])
    assert np.array_equal(path, again)
    assert (path >= [0, 0, 0]).all() and (path <= [4, 2, 2]).all()
    assert np.ptp(path, axis=0) == pytest.approx([3.2, 1.6, 0.8], rel=1e-3)
    # no jumps at 100 Hz: at most peak speed (amplitude × ω) × 10 ms
    assert np.abs(np.diff(path, axis=0)).max() <= 1.6 * 2 * np.pi / 8 * 0.01 * 1.001
    assert path[0] == pytest.approx(path[800], abs=1e-9)  # 8 s period


def test_script_time_starts_at_the_first_poll(tmp_path):
    path = tmp_path / "path.csv"
    path.write_text("t,x,y,z\n0,0,0,0\n1,1,0,0\n")
    clock = FakeClock()
    src = open_source(f"script:{path}", None, clock)
    clock.tick(5.0)  # setup after open, e.g. starting the simulator
    assert src.poll(clock.now_s).cursor == pytest.approx([0, 0, 0])
    assert src.poll(clock.tick(0.5)).cursor == pytest.approx([0.5, 0, 0])


def test_keyboard_close_restores_the_terminal():
    import termios

    from driver.input import KeyboardSource

    master, slave = pty.openpty()
    try:
        before = termios.tcgetattr(slave)
        src = KeyboardSource(InputConfig().settings_for("keyboard"), FakeClock(), fd=slave)
        assert termios.tcgetattr(slave)[3] & termios.ICANON == 0  # cbreak while open
        src.close()
        src.close()
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


def test_poll_after_close_is_a_clear_error():
    clock, _, backend, cfg = rig(0x046D, 0xC626, d.SPACENAVIGATOR)
    src = open_source("spacemouse", cfg, clock, backend=backend)
    src.close()
    with pytest.raises(InputError, match="SpaceNavigator 046d:c626: polled after close"):
        src.poll(clock.tick())


def test_the_e_stop_is_named_where_there_is_one_and_not_where_nothing_can_press_it(tmp_path):
    # The figure-eight presses no button, so it has no e-stop to offer (it showed the
    # default binding, button10); a script can press one; the keyboard's is its e key, and
    # its description (which an e-stop's summary names) lists no key for something else.
    with open_source("figure8", InputConfig()) as path:
        assert path.estop == ""
    script = tmp_path / "s.csv"
    script.write_text("t,x,y,z,buttons\n0,0,0,0,0\n1,0,0,0,0\n")
    with open_source(f"script:{script}", InputConfig()) as scripted:
        assert scripted.estop.startswith("button")
    from driver.input.sources.keyboard import KeyboardSource

    assert KeyboardSource.estop == "the e key"
    assert "set key" not in KeyboardSource.description

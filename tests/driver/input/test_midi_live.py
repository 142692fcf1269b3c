"""The live ``midi`` input: `spatialkey devices` listing the ports, picking one, ``--watch``
saying what each message did, and a real virtual port where the ALSA sequencer exists
(this machine and CI have none: that test skips, saying so)."""

import argparse
import json
import os
import time

import numpy as np
import pytest

from driver.cli import devices as cli
from driver.cli import main
from driver.errors import InputError
from driver.input import open_source
from driver.input.config import parse_input_config
from driver.input.devices import FakeBackend
from driver.input.sources.midi import ALSA_SEQ, midi_ports, pick_port
from tests.driver.input.test_midi import cc, source

PORTS = ["Midi Through:Midi Through Port-0 14:0", "nanoKONTROL2:nanoKONTROL2 MIDI 1 20:0"]


def test_devices_lists_the_midi_ports_beside_the_hid_devices(capsys):
    assert cli._run(argparse.Namespace(json=False), backend=FakeBackend(),
                    midi=(PORTS, "")) == 0
    out = capsys.readouterr().out
    assert out.startswith("No HID devices found.")
    assert "MIDI input ports:\n0  Midi Through" in out
    assert f"1  {PORTS[1]}  (use --input midi:1)" in out
    cli._run(argparse.Namespace(json=True), backend=FakeBackend(), midi=([], "no sequencer"))
    assert json.loads(capsys.readouterr().out)["midi"] == {"ports": [], "problem":
                                                           "no sequencer"}


def test_devices_says_why_there_are_no_midi_ports_here(capsys):
    names, _ = midi_ports()
    assert main(["devices"]) == 0
    out = capsys.readouterr().out
    if not os.path.exists(ALSA_SEQ):
        assert not names and f"MIDI: no ALSA sequencer ({ALSA_SEQ} is missing)" in out
    else:
        assert ("MIDI input ports:" in out) == bool(names)


def test_a_port_is_picked_by_number_or_name_and_midi_through_is_no_controller():
    assert pick_port(PORTS, "") == PORTS[1]
    assert pick_port(PORTS, "0") == PORTS[0]
    assert pick_port(PORTS, "nanokontrol") == PORTS[1]
    with pytest.raises(InputError, match=r"no MIDI input port matches 'launch'; the ports "
                                         r"are: 0: Midi Through.*1: nanoKONTROL2"):
        pick_port(PORTS, "launch")
    with pytest.raises(InputError, match="no MIDI controller found"):
        pick_port(PORTS[:1], "")


@pytest.mark.skipif(os.path.exists(ALSA_SEQ), reason="this machine has a MIDI sequencer")
def test_the_live_input_without_a_sequencer_is_a_clear_error(capsys):
    assert main(["devices", "--watch", "midi", "--seconds", "0.1"]) == 1
    err = capsys.readouterr().err
    assert "no MIDI input: no ALSA sequencer" in err and "Traceback" not in err
    assert "--watch midi-file" not in err  # no advice worded for --input alone


def test_watching_a_midi_input_shows_each_message_and_what_it_did():
    src, feed = source({"x": "cc:1:7", "note:10:36": "set_key", "note:10:37": "estop"})
    src.listening = True
    src.poll(0.0)
    feed(cc(1, 7, 127) + bytes([0x99, 36, 100, 0xF0, 1, 0xF7, 0xC3, 4]))
    src.poll(0.01)
    assert src.take_heard() == [
        "control_change channel=0 control=7 value=127 time=0  →  x = +1.000",
        "note_on channel=9 note=36 velocity=100 time=0  →  note:10:36 down (set_key)",
        "SysEx, 3 bytes  →  nothing: a SysEx message (ignored)",
        "program_change channel=3 program=4 time=0  →  nothing: a message no [input.midi] "
        "key names",
    ]
    assert src.take_heard() == []


@pytest.mark.skipif(not os.path.exists(ALSA_SEQ),
                    reason=f"no ALSA sequencer ({ALSA_SEQ}): a live MIDI port cannot be made "
                           "here; the midi-file tests cover the mapping")
def test_a_virtual_port_drives_the_cursor():
    import rtmidi

    out = rtmidi.MidiOut()
    out.open_virtual_port("spatialkey-test")
    try:
        config = parse_input_config({"midi": {"x": "cc:1:7", "speed_box_per_s": 1000}}, None)
        with open_source("midi:spatialkey-test", config) as src:
            out.send_message(list(cc(1, 7, 127)))
            deadline = time.monotonic() + 5.0
            while src.poll(time.monotonic()).cursor[0] < 1.0 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert np.isclose(src.poll(time.monotonic()).cursor[0], 1.0)
    finally:
        out.delete()

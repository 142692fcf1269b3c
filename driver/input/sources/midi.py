"""``midi[:PORT]``: a MIDI controller's faders, knobs, wheels and pads, mapped by the
profile's ``[input.midi]`` table (`driver.input.sources._midi`).

PORT is a port's number or (part of) its name, as `spatialkey devices` lists them;
default: the table's ``port``, else the first port that is not the system's "Midi
Through". Messages are read through python-rtmidi without waiting: each poll takes what
has arrived (at most `MAX_PER_POLL`; the rest waits for the next poll). A controller that
goes quiet, or is unplugged, leaves the cursor where it is.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

from driver.errors import InputError
from driver.input.config import InputConfig
from driver.input.sources._midi import MidiSource, midi_table

SPEC = "midi[:PORT]"
#: Messages taken in one poll, at most: a flood must not hold up the tick.
MAX_PER_POLL = 256
#: The ALSA sequencer device every Linux MIDI port is reached through.
ALSA_SEQ = "/dev/snd/seq"
_THROUGH = "midi through"


def make(arg: str, config: InputConfig, clock: Callable[[], float], backend) -> MidiSource:
    midi = midi_table(config)
    names, problem = midi_ports()
    if problem:
        raise InputError(f"no MIDI input: {problem}")
    port = pick_port(names, arg or midi.port)
    import rtmidi

    midi_in = rtmidi.MidiIn()
    try:
        midi_in.ignore_types(sysex=False)  # SysEx is counted (and ignored); clock is not kept
        midi_in.open_port(names.index(port))
    except rtmidi.RtMidiError as exc:
        midi_in.delete()
        raise InputError(f"MIDI port {port!r}: cannot open it ({exc})") from exc

    def take(now_s: float):
        for _ in range(MAX_PER_POLL):
            got = midi_in.get_message()
            if got is None:
                return
            yield got[0]

    source = _LiveMidi(config, midi, clock, take, "midi", f"MIDI port {port!r}")
    source.port = midi_in
    return source


class _LiveMidi(MidiSource):
    port = None

    def close(self) -> None:
        super().close()
        if self.port is not None:
            port, self.port = self.port, None
            port.close_port()
            port.delete()


def midi_ports() -> tuple[list[str], str]:
    """(the MIDI input ports' names, "") or ([], why there are none that can be read)."""
    try:
        import rtmidi
    except ImportError:
        return [], ("the midi input needs python-rtmidi; install it with `pip install "
                    "python-rtmidi` (or play a take through the midi-file:FILE.mid input)")
    if sys.platform.startswith("linux") and not os.path.exists(ALSA_SEQ):
        return [], (f"no ALSA sequencer ({ALSA_SEQ} is missing); load it with `sudo modprobe "
                    "snd-seq`, or play a take through the midi-file:FILE.mid input")
    try:
        midi_in = rtmidi.MidiIn()
    except rtmidi.RtMidiError as exc:
        return [], f"the MIDI system refused a client ({exc})"
    try:
        return list(midi_in.get_ports()), ""
    finally:
        midi_in.delete()


def pick_port(names: list[str], wanted: str) -> str:
    """The port `wanted` names (its number, or part of its name), else the first that is
    not "Midi Through"; InputError listing the ports if none fits."""
    listed = "; ".join(f"{i}: {n}" for i, n in enumerate(names)) or "none"
    if wanted:
        if wanted.isdigit() and int(wanted) < len(names):
            return names[int(wanted)]
        found = [n for n in names if wanted.lower() in n.lower()]
        if found:
            return found[0]
        raise InputError(f"no MIDI input port matches {wanted!r}; the ports are: {listed} "
                         "(`spatialkey devices` lists them)")
    real = [n for n in names if not n.lower().startswith(_THROUGH)]
    if not real:
        raise InputError(f"no MIDI controller found (ports: {listed}); plug one in and check "
                         "`spatialkey devices`, or play a take through the midi-file:FILE.mid input")
    return real[0]

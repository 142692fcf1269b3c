"""``midi-file:FILE.mid``: a standard MIDI file's controllers and notes on its own
timeline (its tempo map honoured, every track merged), mapped by the profile's
``[input.midi]`` table as the live ``midi`` input is; time 0 is the first poll. It ends
with the file's last event.

A file replays a take, so it is no live input (``devices --watch`` leaves it out).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from driver.errors import InputError
from driver.input.config import InputConfig
from driver.input.sources._midi import MidiSource, midi_table, need_mido

SPEC = "midi-file:FILE"
LIVE = False


def make(arg: str, config: InputConfig, clock: Callable[[], float], backend) -> MidiSource:
    times_s, chunks = load_midi_file(arg)
    start: list[float] = []
    index = 0

    def take(now_s: float) -> list[bytes]:
        nonlocal index
        if not start:
            start.append(now_s)
        t_s, first = now_s - start[0], index
        while index < len(times_s) and times_s[index] <= t_s:
            index += 1
        return chunks[first:index]

    source = MidiSource(config, midi_table(config), clock, take, "midi-file",
                        f"MIDI file {arg}", times_s[-1] if times_s else 0.0)
    # Played, not pressed: its notes still fire their actions, but no performer can reach
    # this e-stop, so none is shown.
    source.shows_estop = False
    return source


def load_midi_file(path: str | Path) -> tuple[list[float], list[bytes]]:
    """(event times in seconds, each event's bytes) of a MIDI file, meta events left out;
    errors name the file."""
    need_mido()
    import mido

    path = Path(path)
    try:
        midi = mido.MidiFile(path)
        times_s, chunks, t_s = [], [], 0.0
        for message in midi:  # merged tracks, times in seconds through the tempo map
            t_s += message.time
            if not message.is_meta:
                times_s.append(t_s)
                chunks.append(bytes(message.bytes()))
    except OSError as exc:
        raise InputError(f"{path}: cannot read the MIDI file "
                         f"({exc.strerror or exc})") from exc
    except (EOFError, ValueError, KeyError, IndexError, TypeError) as exc:
        raise InputError(f"{path}: not a standard MIDI file ({exc or type(exc).__name__}); "
                         "export the take from the DAW as a .mid (type 0 or 1)") from exc
    if not times_s:
        raise InputError(f"{path}: the MIDI file has no notes or controllers to play")
    return times_s, chunks

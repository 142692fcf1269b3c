"""Timecode: chase SMPTE LTC (audio, through libltc) or MIDI Time Code (mido).

`parse_spec` reads ``--timecode ltc[:DEVICE|FILE.wav]`` / ``mtc[:PORT|FILE.mid]``,
`open_source` opens it; its `poll(now_s)` gives a `Reading`: the timecode position in
seconds (None unless locked or freewheeling), the state ("searching", "locked",
"freewheel", "lost") and whether it jumped (a seek). The chase itself is
`driver.timecode.chase`; rates and labels (24, 25, 29.97 drop-frame, 30) are
`driver.timecode.rates`.
"""

from driver.timecode.chase import (
    DEFAULT_FREEWHEEL_FRAMES,
    FREEWHEEL,
    LOCKED,
    LOST,
    SEARCHING,
    Chase,
    Reading,
    Sample,
)
from driver.timecode.rates import RATES, Rate, Timecode, parse_timecode, to_seconds
from driver.timecode.spec import SPEC_HELP, TimecodeSpec, parse_spec

__all__ = ["DEFAULT_FREEWHEEL_FRAMES", "FREEWHEEL", "LOCKED", "LOST", "RATES", "SEARCHING",
           "SPEC_HELP", "Chase", "Rate", "Reading", "Sample", "Timecode", "TimecodeSpec",
           "open_source", "parse_spec", "parse_timecode", "to_seconds"]


def open_source(spec, chase=None):
    from driver.timecode.sources import open_source as _open

    return _open(spec, chase)

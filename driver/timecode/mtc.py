"""MIDI Time Code → chase samples, and MTC made from a timecode (for tests and files).

Quarter frames (``F1 0n``..``F1 7n``) carry a timecode in eight pieces over two frames:
frames, seconds, minutes, hours (low then high nibble), the rate in the last. The label
is the frame at which piece 0 was sent, so a complete run of pieces 0..7, in order, gives
one `Sample` every two frames: that label's position at piece 0's arrival, heard at
piece 7's. A run broken by a gap or sent backwards gives nothing. A full-frame SysEx
(``F0 7F dev 01 01 hh mm ss ff F7``) is a locate: the transport went there (and stopped).
"""

from __future__ import annotations

from driver.timecode.chase import Sample
from driver.timecode.rates import RATE_BY_MTC, Rate, Timecode, from_frames, to_frames

#: Pieces in a run: one every quarter frame, two frames in all.
PIECES = 8
FULL_FRAME_HEAD = (0x7F, 0x7F, 0x01, 0x01)  # universal real-time, any device, MTC full frame


class MtcReader:
    """mido messages (quarter_frame, sysex) with their arrival times → `Sample`s."""

    def __init__(self):
        self._values = [0] * PIECES
        self._next = 0  # the piece expected next; a run starts at 0
        self._piece0_s = 0.0
        self.samples = 0
        self.broken = 0  # runs cut short by a missing or out-of-order piece
        self.locates = 0
        self.ignored = 0  # other messages

    def feed(self, message, at_s: float) -> Sample | None:
        kind = message.type
        if kind == "quarter_frame":
            return self._piece(message.frame_type, message.frame_value, at_s)
        if kind == "sysex" and tuple(message.data[:4]) == FULL_FRAME_HEAD \
                and len(message.data) == 8:
            hh, mm, ss, ff = message.data[4:]
            rate = RATE_BY_MTC[(hh >> 5) & 3]
            tc = Timecode(hh & 0x1F, mm, ss, ff)
            if not _valid(tc, rate):
                self.ignored += 1
                return None
            self.locates += 1
            self._next = 0
            pos = to_frames(tc, rate) / rate.fps
            return Sample(pos, at_s, at_s, rate, every_frames=2, locate=True)
        self.ignored += 1
        return None

    def _piece(self, piece: int, value: int, at_s: float) -> Sample | None:
        if piece != self._next:
            if self._next:
                self.broken += 1
            self._next = 0
            if piece != 0:
                return None
        if piece == 0:
            self._piece0_s = at_s
        self._values[piece] = value & 0x0F
        self._next = piece + 1
        if piece < PIECES - 1:
            return None
        self._next = 0
        v = self._values
        rate = RATE_BY_MTC[(v[7] >> 1) & 3]
        tc = Timecode(v[6] | (v[7] & 1) << 4, v[4] | (v[5] & 3) << 4, v[2] | (v[3] & 3) << 4,
                      v[0] | (v[1] & 1) << 4)
        if not _valid(tc, rate):
            self.ignored += 1
            return None
        self.samples += 1
        return Sample(to_frames(tc, rate) / rate.fps, self._piece0_s, at_s, rate,
                      every_frames=2)


def _valid(tc: Timecode, rate: Rate) -> bool:
    return tc.hours < 24 and tc.mins < 60 and tc.secs < 60 and tc.frame < rate.base


def quarter_frames(start: Timecode, rate: Rate, frames: int) -> list[tuple[float, object]]:
    """MTC quarter frames for `frames` frames from `start` (a run every two frames), each
    with its time in seconds from the first: [(t_s, mido.Message)]."""
    import mido

    first = to_frames(start, rate)
    out = []
    for n in range(0, frames - frames % 2, 2):
        tc = from_frames(first + n, rate)
        values = (tc.frame & 0xF, tc.frame >> 4, tc.secs & 0xF, tc.secs >> 4, tc.mins & 0xF,
                  tc.mins >> 4, tc.hours & 0xF, (tc.hours >> 4) | rate.mtc_code << 1)
        for piece, value in enumerate(values):
            out.append(((n + piece / 4) / rate.fps,
                        mido.Message("quarter_frame", frame_type=piece, frame_value=value)))
    return out


def full_frame(tc: Timecode, rate: Rate):
    """The full-frame SysEx that locates to `tc` at `rate`."""
    import mido

    return mido.Message("sysex", data=(*FULL_FRAME_HEAD, tc.hours | rate.mtc_code << 5, tc.mins, tc.secs, tc.frame))

"""SMPTE frame rates and timecode arithmetic: `Rate` (24, 25, 29.97 drop-frame, 30),
`Timecode` (HH:MM:SS:FF, ``;`` before the frames for drop-frame) and the conversions
timecode ⇄ frame count ⇄ seconds.

A position in seconds is the real time since 00:00:00:00 at the rate's true speed: frame
count / fps, with fps 30000/1001 at 29.97. Drop-frame skips the labels :00 and :01 at the
start of every minute not divisible by ten, so its labels stay within 0.1 s a day of the
wall clock; the count (and so the seconds) never skips.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from driver.errors import InputError


@dataclass(frozen=True)
class Rate:
    """A timecode rate: ``name`` as written ("29.97df"), ``fps`` the true frames per
    second, ``base`` the labels per second (30 for 29.97), ``drop`` drop-frame."""

    name: str
    fps: float
    base: int
    drop: bool = False
    mtc_code: int = 0  # MIDI Time Code's rate bits (0: 24, 1: 25, 2: 29.97 df, 3: 30)

    @property
    def frame_s(self) -> float:
        return 1.0 / self.fps

    def frames_per_day(self) -> int:
        return to_frames(Timecode(23, 59, 59, self.base - 1), self) + 1


RATES = (Rate("24", 24.0, 24, mtc_code=0), Rate("25", 25.0, 25, mtc_code=1),
         Rate("29.97df", 30000 / 1001, 30, drop=True, mtc_code=2),
         Rate("30", 30.0, 30, mtc_code=3))
RATE_BY_MTC = {r.mtc_code: r for r in RATES}


def rate_named(name: str) -> Rate:
    """The rate written `name` ("24", "25", "29.97", "29.97df", "30"); InputError if none."""
    wanted = name.strip().lower().removesuffix("fps")
    for rate in RATES:
        if wanted in (rate.name, rate.name.removesuffix("df")):
            return rate
    raise InputError(f"no timecode rate {name!r}; choose from "
                     f"{', '.join(r.name for r in RATES)}")


@dataclass(frozen=True, order=True)
class Timecode:
    """A label, HH:MM:SS:FF; which frame it is depends on the rate (`to_frames`)."""

    hours: int
    mins: int
    secs: int
    frame: int

    def text(self, rate: Rate | None = None) -> str:
        sep = ";" if rate is not None and rate.drop else ":"
        return f"{self.hours:02d}:{self.mins:02d}:{self.secs:02d}{sep}{self.frame:02d}"


_TC = re.compile(r"^(\d{1,2}):(\d{2}):(\d{2})[:;.](\d{2})$")


def parse_timecode(text: str, rate: Rate | None = None) -> Timecode:
    """``HH:MM:SS:FF`` (or ``;FF``) as a `Timecode`; InputError saying what is wrong. With
    a `rate`, the frame must exist at it (a drop-frame label that is skipped is refused)."""
    m = _TC.match(text.strip()) if isinstance(text, str) else None
    if not m:
        raise InputError(f"timecode {text!r} is not HH:MM:SS:FF (e.g. \"01:00:10:00\")")
    tc = Timecode(*(int(g) for g in m.groups()))
    if tc.hours > 23 or tc.mins > 59 or tc.secs > 59:
        raise InputError(f"timecode {text!r}: hours run 0-23, minutes and seconds 0-59")
    if rate is not None:
        check_frame(tc, rate, text)
    return tc


def check_frame(tc: Timecode, rate: Rate, text: str = "") -> None:
    said = text or tc.text(rate)
    if tc.frame >= rate.base:
        raise InputError(f"timecode {said!r}: frame {tc.frame} does not exist at "
                         f"{rate.name} fps (frames run 0-{rate.base - 1})")
    if rate.drop and tc.secs == 0 and tc.frame < 2 and tc.mins % 10:
        raise InputError(f"timecode {said!r}: drop-frame skips frames 00 and 01 at the "
                         f"start of minute {tc.mins} (it goes from "
                         f"{tc.hours:02d}:{tc.mins - 1:02d}:59;29 to ...:{tc.mins:02d}:00;02)")


def to_frames(tc: Timecode, rate: Rate) -> int:
    """The frame count since 00:00:00:00 of the label `tc` at `rate`."""
    total_mins = tc.hours * 60 + tc.mins
    labels = (total_mins * 60 + tc.secs) * rate.base + tc.frame
    if rate.drop:  # two labels dropped each minute, except every tenth
        labels -= 2 * (total_mins - total_mins // 10)
    return labels


def from_frames(count: int, rate: Rate) -> Timecode:
    """The label of frame `count` (wrapping at 24 h) at `rate`."""
    count %= rate.frames_per_day()
    if rate.drop:
        per_10min = 10 * 60 * 30 - 9 * 2  # 17982 frames in ten minutes
        per_min = 60 * 30 - 2  # 1798 in a dropping minute
        tens, rest = divmod(count, per_10min)
        # the first minute of ten keeps its labels; the others drop two each
        extra = 0 if rest < 2 else 2 * ((rest - 2) // per_min)
        count += 18 * tens + extra
    frame = count % rate.base
    secs_total = count // rate.base
    return Timecode(secs_total // 3600, secs_total // 60 % 60, secs_total % 60, frame)


def to_seconds(tc: Timecode, rate: Rate) -> float:
    return to_frames(tc, rate) / rate.fps

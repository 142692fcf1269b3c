"""The chase: timecode samples as they arrive → the show's position on the loop's clock.

A `Sample` says which position was true when (``position_s`` at ``at_s``, monotonic) and
when it was heard (``heard_s``: the end of an LTC frame, the last of eight MTC quarter
frames). `Chase.feed` takes samples in order; `Chase.position(now_s)` gives a `Reading`:

- ``searching``: nothing valid yet; position None. The second sample that agrees with
  the first (its position less its time within `tolerance_frames`, half a frame, of the
  first's) locks: locked within two frames of the first valid one.
- ``locked``: position = now + the offset of the least-delayed of the last
  `window` samples that agree with the lock (a sample can arrive late, never early):
  within a frame of the source's own position, as long as it plays at speed 1.
- ``freewheel``: a sample is overdue; the position runs on at play speed, for up to
  `freewheel_frames` frames beyond the one due, then ``lost`` (position None until it
  locks again: the show holds).
- ``jumped`` (one reading): the position moved (a seek, a locate, a restart elsewhere):
  two agreeing samples away from the lock move it (one alone is a glitch and is dropped);
  a re-lock after ``lost`` jumps unless it goes on from where the timecode stopped.

A DAW's transport plays timecode at speed 1 or stops it; varispeed and reverse play are
not chased. Pure: no clock, no thread; a source feeds it (`driver.timecode.sources`).
"""

from __future__ import annotations

from dataclasses import dataclass

from driver.timecode.rates import Rate

SEARCHING, LOCKED, FREEWHEEL, LOST = "searching", "locked", "freewheel", "lost"
STATES = (SEARCHING, LOCKED, FREEWHEEL, LOST)
DEFAULT_FREEWHEEL_FRAMES = 10


@dataclass(frozen=True)
class Sample:
    """One decoded timecode (an LTC frame, a run of MTC quarter frames) and its times."""

    position_s: float  # the timecode position true at `at_s`
    at_s: float  # monotonic
    heard_s: float  # monotonic, >= at_s: when the sample was complete
    rate: Rate
    every_frames: int = 1  # one sample due every this many frames (LTC 1, MTC 2)
    locate: bool = False  # an MTC full frame: a locate, not a running stream


@dataclass(frozen=True)
class Reading:
    """The chase at one moment: None unless locked or freewheeling; `jumped` once."""

    position_s: float | None
    state: str
    jumped: bool = False
    rate: Rate | None = None


class Chase:
    """Samples in (`feed`, in order), readings out (`position`); see the module."""

    def __init__(self, freewheel_frames: int = DEFAULT_FREEWHEEL_FRAMES, window: int = 8,
                 tolerance_frames: float = 0.5):
        if freewheel_frames < 0:
            raise ValueError(f"freewheel_frames must be 0 or more, not {freewheel_frames}")
        self.freewheel_frames = freewheel_frames
        self.window = window
        self.tolerance_frames = tolerance_frames
        self._offsets: list[float] = []  # position - at, of the lock's recent samples
        self._offset_s = 0.0
        self._candidate: Sample | None = None
        self._last: Sample | None = None  # the newest sample that was believed
        self._lost_at: Sample | None = None  # the last believed sample before a loss
        self._jump = False
        self._locked = False
        self.rate: Rate | None = None
        self.locks = 0  # times it locked (a jump counts)
        self.jumps = 0
        self.glitches = 0  # lone samples away from the lock, dropped

    # -- input -------------------------------------------------------------------------
    def feed(self, sample: Sample) -> None:
        if sample.locate:
            self._lose(sample)
            self._jump = True  # whatever locks next starts from a locate
            self._candidate = None
            return
        if self._locked and self._overdue(sample.heard_s) > self._lost_after(sample):
            self._lose(self._last)
        tol = self.tolerance_frames * sample.rate.frame_s
        offset = sample.position_s - sample.at_s
        if self._locked:
            if abs(offset - self._offset_s) <= tol:
                if self._candidate is not None:  # it was a lone one: a glitch
                    self.glitches += 1
                    self._candidate = None
                self._believe(sample)
                return
            cand = self._candidate
            if cand is not None and self._agree(cand, sample, tol):
                self._lock(cand, sample, jumped=True)
            else:
                if cand is not None:
                    self.glitches += 1
                self._candidate = sample
            return
        cand = self._candidate
        if cand is not None and self._agree(cand, sample, tol):
            self._lock(cand, sample, jumped=self._jump or self._moved(sample, tol))
        else:
            self._candidate = sample

    @staticmethod
    def _agree(first: Sample, second: Sample, tol: float) -> bool:
        return (second.rate == first.rate and second.at_s > first.at_s
                and abs((second.position_s - second.at_s) - (first.position_s - first.at_s))
                <= tol)

    def _moved(self, sample: Sample, tol: float) -> bool:
        """After a loss: did the timecode come back somewhere other than where it
        stopped (or further on, as a resumed play)?"""
        before = self._lost_at
        if before is None:
            return False
        return not (before.position_s - tol <= sample.position_s
                    <= before.position_s + (sample.at_s - before.at_s) + tol)

    def _lock(self, first: Sample, second: Sample, jumped: bool) -> None:
        self._locked = True
        self._candidate = None
        self._offsets = [first.position_s - first.at_s]
        self._jump = self._jump or jumped
        self.jumps += jumped
        self.locks += 1
        self._lost_at = None
        self.rate = second.rate
        self._believe(second)

    def _believe(self, sample: Sample) -> None:
        offsets = self._offsets
        offsets.append(sample.position_s - sample.at_s)
        if len(offsets) > self.window:
            del offsets[0]
        self._offset_s = max(offsets)
        self._last = sample

    def _lose(self, last: Sample | None) -> None:
        if self._locked or (last is not None and last.locate):
            self._lost_at = last
        self._locked = False
        self._offsets = []

    # -- output ------------------------------------------------------------------------
    def _overdue(self, now_s: float) -> float:
        """How late the next sample is at `now_s` (negative: not due yet); locked only."""
        last = self._last
        assert last is not None
        return now_s - last.heard_s - last.every_frames * last.rate.frame_s

    def _lost_after(self, sample: Sample | None = None) -> float:
        last = sample or self._last
        assert last is not None
        return self.freewheel_frames * last.rate.frame_s

    def state(self, now_s: float) -> str:
        if not self._locked:
            return LOST if self._lost_at is not None else SEARCHING
        late = self._overdue(now_s)
        if late <= 0.5 * self._frame_s():
            return LOCKED
        return FREEWHEEL if late <= self._lost_after() else LOST

    def _frame_s(self) -> float:
        assert self._last is not None
        return self._last.rate.frame_s

    def position(self, now_s: float) -> Reading:
        """The position at `now_s` (monotonic, not before the newest sample's heard_s)."""
        state = self.state(now_s)
        if state in (SEARCHING, LOST):
            if state == LOST and self._locked:
                self._lose(self._last)
            return Reading(None, state, False, self.rate)
        jumped, self._jump = self._jump, False
        return Reading(now_s + self._offset_s, state, jumped, self.rate)

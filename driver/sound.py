"""A sound file played on its own sample clock: `open_sound(path) -> Sound`.

A `Sound` reads a WAV, FLAC or OGG file (soundfile) and plays it on the default
output device (sounddevice: an `OutputStream` whose callback fills `BLOCK_FRAMES`
frames at a time). Its clock is the sound's own: `position_s(now_s)` is the sound's
position, in seconds from its first sample, at the instant `now_s` of the monotonic
clock the loop keeps. On a device it is the frame the DAC is playing at that instant:
each callback anchors the clock (the frame it starts with, and when the DAC plays it,
from PortAudio's time info), and between callbacks the position runs on the monotonic
clock from the last anchor, so it stays on the device's sample clock however long the
sound runs. The position keeps running past the sound's end (silence), as a
transport does; `ended(now_s)` says when it is over.

With no PortAudio library (sounddevice's import raises OSError) or no output device,
the same clock runs from the file in real time on the monotonic clock, with no output
(`Sound.silent`; `Sound.output` says why, in one line for the command to print).

Cheap to ask: `position_s` is a few float operations and never waits (the loop asks
it every tick); `start` only sets where the stream starts (the stream is open and
running, silent, from `open_sound` on), so it can be called in a tick too.

`SoundPlays` starts a sound at a run's first tick and stops it at the stop (a
`driver.observers.LoopObserver`); `timed_by(source, sound)` makes a path source (a
recording being played) follow the sound's clock.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from driver.errors import InputError
from driver.observers import LoopObserver, Stop, Tick
from spatialkey.performance import RecordedSound, file_sha256

#: Frames the device callback fills each time: one block is the clock's anchor spacing
#: and the most a sample waits in the callback (512 at 48 kHz: 10.7 ms).
BLOCK_FRAMES = 512

__all__ = ["BLOCK_FRAMES", "Sound", "SoundInfo", "SoundPlays", "open_sound", "read_info",
           "timed_by"]


@dataclass(frozen=True)
class SoundInfo:
    """What a sound file is (read from its header and bytes; nothing decoded)."""

    path: str
    sha256: str
    frames: int
    sample_rate_hz: int
    channels: int
    format: str  # soundfile's: "WAV", "FLAC", "OGG", ...

    @property
    def length_s(self) -> float:
        return self.frames / self.sample_rate_hz

    def recorded(self) -> RecordedSound:
        """What a recording's header says of a take timed on this sound."""
        return RecordedSound(self.path, self.sha256, self.length_s, self.sample_rate_hz,
                             self.channels)


def read_info(path: str | os.PathLike) -> SoundInfo:
    """The file's `SoundInfo`; an `InputError` naming the file for one that is missing,
    unreadable or not a sound soundfile can read (WAV, FLAC, OGG)."""
    import soundfile

    name = os.fspath(path)
    if not os.path.isfile(name):
        raise InputError(f"{name}: no such sound file; check the path"
                         if not os.path.exists(name) else f"{name}: not a file; give a sound file")
    try:
        info = soundfile.info(name)
        sha = file_sha256(name)
    except FileNotFoundError:
        raise InputError(f"{name}: no such sound file; check the path") from None
    except (soundfile.LibsndfileError, RuntimeError, OSError) as exc:
        why = getattr(exc, "error_string", None) or getattr(exc, "strerror", None) or str(exc)
        raise InputError(f"{name}: cannot read it as a sound ({why}); give a WAV, FLAC or OGG "
                         "file") from None
    if info.frames <= 0 or info.samplerate <= 0:
        raise InputError(f"{name}: the sound has no samples ({info.frames} frames at "
                         f"{info.samplerate} Hz); give a sound with some")
    return SoundInfo(name, sha, int(info.frames), int(info.samplerate), int(info.channels),
                     str(info.format))


class Sound:
    """A sound file and its clock; `open_sound` makes one. Use as a context manager, or
    `close()` it (idempotent).

    - `cue(from_s)`: hold at `from_s` seconds into the sound, ready to start there (the
      position says `from_s` from now on).
    - `start(at_s=None, from_s=None)`: play from `from_s` (None: where it is cued, 0 at
      first). `at_s` (monotonic) is the instant the sound is at `from_s`: a past instant
      skips ahead so the sound is where that says; None: as soon as it can (on a device,
      the next block, the position held at `from_s` until its first sample is heard).
    - `stop()`: silence; the position holds where it was.
    - `position_s(now_s)`: the sound's position at monotonic instant `now_s` (0 before
      `start`); never decreasing for increasing `now_s`.
    """

    #: True when nothing is heard: the clock runs from the file on the monotonic clock.
    silent: bool = True
    #: What plays it, in words (the device, or why there is no output).
    output: str = ""
    #: Frames per device callback (None on the file clock: no blocks).
    block_frames: int | None = None
    #: The device's output latency in seconds (0 on the file clock).
    latency_s: float = 0.0

    def __init__(self, info: SoundInfo, clock: Callable[[], float]):
        self.info, self.clock = info, clock

    @property
    def path(self) -> str:
        return self.info.path

    @property
    def length_s(self) -> float:
        return self.info.length_s

    @property
    def sample_rate_hz(self) -> int:
        return self.info.sample_rate_hz

    @property
    def sha256(self) -> str:
        return self.info.sha256

    def cue(self, from_s: float = 0.0) -> None:
        raise NotImplementedError

    def start(self, at_s: float | None = None, from_s: float | None = None) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def position_s(self, now_s: float) -> float:
        raise NotImplementedError

    def ended(self, now_s: float) -> bool:
        """True once the sound's last sample has played."""
        return self.position_s(now_s) >= self.length_s

    def close(self) -> None:
        """Stop and release the device (idempotent)."""

    def __enter__(self) -> Sound:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_from(info: SoundInfo, from_s: float) -> float:
    if not 0.0 <= from_s < math.inf:
        raise ValueError(f"{info.path}: start from {from_s!r} s: give a position of 0 s or "
                         "more into the sound")
    return float(from_s)


class FileClockSound(Sound):
    """No output: the sound's clock runs from the file in real time on `clock`."""

    def __init__(self, info: SoundInfo, clock: Callable[[], float], why: str):
        super().__init__(info, clock)
        self.output = (f"no sound output ({why}): {info.path} runs on its own clock in real "
                       "time, silently")
        self._at_s: float | None = None  # the instant the sound was at _from_s
        self._from_s = 0.0
        self._held_s = 0.0  # the position while stopped

    def cue(self, from_s: float = 0.0) -> None:
        self._at_s, self._held_s = None, _check_from(self.info, from_s)

    def start(self, at_s: float | None = None, from_s: float | None = None) -> None:
        self._from_s = self._held_s if from_s is None else _check_from(self.info, from_s)
        self._at_s = self.clock() if at_s is None else float(at_s)

    def stop(self) -> None:
        if self._at_s is not None:
            self._held_s = self.position_s(self.clock())
            self._at_s = None

    def position_s(self, now_s: float) -> float:
        at_s = self._at_s
        if at_s is None:
            return self._held_s
        return self._from_s + max(0.0, now_s - at_s)


class _Anchor:
    """Where a device's clock was last anchored: at monotonic `dac_s` the DAC plays frame
    `frame` (float: the block's first frame, relative to the sound's first sample)."""

    __slots__ = ("dac_s", "frame")

    def __init__(self, dac_s: float, frame: float):
        self.dac_s, self.frame = dac_s, frame


class DeviceSound(Sound):
    """Plays on an output device through a callback; its clock is the device's frames.

    The stream runs from open to close; the callback writes silence until `start`, then
    the sound from the frame `start` asked for, decoded block by block from the open
    file. `_callback` is PortAudio's (called in its thread): it only reads the file,
    copies and sets the anchor (one attribute, swapped whole)."""

    silent = False

    def __init__(self, info: SoundInfo, clock: Callable[[], float], file, channels: int,
                 stream_factory: Callable[..., Any] | None, description: str):
        super().__init__(info, clock)
        self.block_frames = BLOCK_FRAMES
        self._file = file  # a soundfile.SoundFile, read only in the callback after start
        self._channels = channels
        self._rate = info.sample_rate_hz
        self._lock = threading.Lock()  # start/stop against the callback's read of the plan
        self._plan: tuple[float | None, int] | None = None  # (at_s, from frame) to begin
        self._next_frame: int | None = None  # the frame the next block starts with
        self._from_s = 0.0
        self._anchor: _Anchor | None = None
        self._held_s = 0.0
        self._floor_s = 0.0
        self._stream = None
        self.output = description
        if stream_factory is not None:
            self._stream = stream_factory(samplerate=self._rate, blocksize=BLOCK_FRAMES,
                                          channels=channels, dtype="float32",
                                          callback=self._callback)
            self.latency_s = float(getattr(self._stream, "latency", 0.0) or 0.0)
            self._stream.start()

    def cue(self, from_s: float = 0.0) -> None:
        from_s = _check_from(self.info, from_s)
        with self._lock:
            self._plan, self._next_frame, self._anchor = None, None, None
            self._held_s = self._floor_s = from_s

    def start(self, at_s: float | None = None, from_s: float | None = None) -> None:
        from_s = self._held_s if from_s is None else _check_from(self.info, from_s)
        with self._lock:
            self._plan = (None if at_s is None else float(at_s),
                          round(from_s * self._rate))
            self._next_frame, self._anchor = None, None
            self._from_s = self._held_s = self._floor_s = from_s

    def stop(self) -> None:
        with self._lock:
            if self._plan is not None:
                self._held_s = self.position_s(self.clock())
            self._plan, self._next_frame, self._anchor = None, None, None

    def position_s(self, now_s: float) -> float:
        anchor = self._anchor
        if anchor is None:
            return self._held_s  # not started, stopped, or started and nothing heard yet
        pos = max(self._from_s, anchor.frame / self._rate + (now_s - anchor.dac_s))
        if pos < self._floor_s:  # an anchor a hair behind the last extrapolation
            return self._floor_s
        self._floor_s = pos
        return pos

    def _callback(self, outdata, frames: int, time_info, status) -> None:
        """PortAudio's: fill `outdata` (frames × channels float32) and anchor the clock.
        When the block's first frame reaches the DAC, on the monotonic clock: now plus
        PortAudio's own (its clock's) DAC time less its current time, or the stream's
        latency where the host gives no times."""
        now_s = self.clock()
        current = getattr(time_info, "currentTime", 0.0)
        dac = getattr(time_info, "outputBufferDacTime", 0.0)
        self._block(outdata, frames, now_s + (dac - current if current and dac
                                              else self.latency_s))

    def _block(self, outdata, frames: int, dac_s: float) -> None:
        """One block whose first frame the DAC plays at monotonic `dac_s`."""
        with self._lock:
            plan = self._plan
            if plan is None:
                outdata.fill(0)
                return
            first = self._next_frame
            if first is None:  # the first block since start: where the schedule puts it
                at_s, from_frame = plan
                first = from_frame if at_s is None else \
                    from_frame + round((dac_s - at_s) * self._rate)
                self._plan = (dac_s if at_s is None else at_s, from_frame)
                self._seek(max(first, from_frame))
            self._next_frame = first + frames
            self._fill(outdata, frames, first, plan[1])
            self._anchor = _Anchor(dac_s, float(first))

    def _seek(self, frame: int) -> None:
        if frame < self.info.frames:
            self._file.seek(frame)

    def _fill(self, outdata, frames: int, first: int, from_frame: int) -> None:
        """The block of frames [first, first + frames): silence before `from_frame` and
        after the end, the file's frames between (already sought to)."""
        lead = min(frames, max(0, from_frame - first))
        outdata[:lead].fill(0)
        begin = max(first, from_frame)
        count = max(0, min(frames - lead, self.info.frames - begin))
        if count:
            got = self._file.read(count, dtype="float32", always_2d=True)
            n = len(got)
            outdata[lead:lead + n] = got[:, :self._channels]  # mono: to every channel
            lead += n
        outdata[lead:].fill(0)

    def close(self) -> None:
        stream, self._stream = self._stream, None
        if stream is not None:
            try:
                stream.stop()
            finally:
                stream.close()
        self.stop()
        self._file.close()


def _output_device(device):
    """(sounddevice module, the output device's info dict) or (None, why there is none)
    for the default output (`device` None): no PortAudio (an OSError at import), or a
    PortAudio that finds no output device. A `device` asked for by name or index that is
    not there is an `InputError` listing those there are."""
    try:
        import sounddevice
    except OSError as exc:  # sounddevice found no PortAudio library
        if device is not None:
            raise InputError(f"sound device {device!r}: no PortAudio library ({exc}); "
                             "install Debian's libportaudio2") from None
        return None, f"no PortAudio library: {exc}; install Debian's libportaudio2"
    try:
        found = sounddevice.query_devices(device, kind="output")
    except (sounddevice.PortAudioError, ValueError) as exc:
        if device is None:
            return None, "PortAudio finds no output device"
        there = [f"{i}: {d['name']}" for i, d in enumerate(sounddevice.query_devices())
                 if d["max_output_channels"] > 0]
        raise InputError(f"sound device {device!r}: not an output device here ({exc}); "
                         + (f"give one of {'; '.join(there)}" if there
                            else "PortAudio finds none")) from None
    if not found or int(found.get("max_output_channels", 0)) < 1:
        return None, f"{found.get('name', device)!r} has no output channels"
    return sounddevice, found


def open_sound(path: str | os.PathLike | SoundInfo, *, device=None,
               clock: Callable[[], float] = time.monotonic, output: bool = True) -> Sound:
    """The sound at `path` (or of a `SoundInfo` already read: not read and hashed again),
    ready to `start`: on `device` (a name or index; None: the
    default output), or, with no PortAudio, no default output device or
    ``output=False``, on the file clock (`Sound.silent`, `Sound.output` says why).
    `clock` is the monotonic clock `position_s` is asked on (the loop's). A file that is
    missing or not a sound, or a `device` that is not there: `InputError` naming it."""
    info = path if isinstance(path, SoundInfo) else read_info(path)
    if not output:
        return FileClockSound(info, clock, "asked for none")
    sd, found = _output_device(device)
    if sd is None:
        return FileClockSound(info, clock, found)
    import soundfile

    file = soundfile.SoundFile(info.path)
    # A mono sound on both speakers of a stereo device; a sound with more channels than
    # the device, its first ones.
    channels = min(max(info.channels, 2), int(found["max_output_channels"]))
    where = f"{found['name']!r}"
    try:
        factory = _stream_factory(sd, device)
        return DeviceSound(info, clock, file, channels, factory,
                           f"sound on {where}, {BLOCK_FRAMES}-frame blocks")
    except sd.PortAudioError as exc:
        file.close()
        return FileClockSound(info, clock, f"cannot open {where}: {exc}")


def _stream_factory(sd, device):
    def make(**kwargs):
        return sd.OutputStream(device=device, latency="low", **kwargs)
    return make


class SoundPlays(LoopObserver):
    """Cues `sound` at `from_s` as the run starts, starts it at the run's first tick (as
    soon as it can) and stops it at the stop: the first tick's time is `from_s`. Give it
    first among the observers, so the others see the sound started."""

    def __init__(self, sound: Sound, from_s: float = 0.0):
        self.sound, self.from_s, self.started = sound, from_s, False

    def on_start(self, run) -> None:
        self.sound.cue(self.from_s)  # the first tick's time is from_s

    def on_tick(self, tick: Tick) -> None:
        if not self.started:
            self.started = True
            self.sound.start()

    def on_stop(self, stop: Stop) -> None:
        self.sound.stop()


class _TimedBy:
    """An input source polled on a sound's clock: its time 0 is the sound's `from_s`."""

    def __init__(self, source, sound: Sound, from_s: float):
        self._source, self._sound, self._from_s = source, sound, from_s

    def __getattr__(self, name):
        return getattr(self._source, name)

    def poll(self, now_s: float):
        return self._source.poll(max(0.0, self._sound.position_s(now_s) - self._from_s))


def timed_by(source, sound: Sound, from_s: float = 0.0):
    """`source` (a path source: a recording, a script) polled on `sound`'s clock, its
    first poll at 0 and then the sound's position less `from_s`: played with `SoundPlays`
    from `from_s`, the path follows the sound however its device's clock runs."""
    return _TimedBy(source, sound, from_s)

"""``audio[:DEVICE|FILE]``: a voice's envelope as the cursor's x (0 shut .. 1 open; y and
z 0, kept in the box), for a jaw layer that speaks live.

The envelope is `driver.lipsync`'s, with the profile's ``[lipsync]`` settings: the same
code, block by block, as ``spatialkey lipsync`` runs on a file. ``audio`` is the default
sound input and ``audio:DEVICE`` one named (a PortAudio device index or part of its
name): a sounddevice `InputStream` in blocks of one hop (``hop_s``, 10 ms), each block's
envelope computed in the stream's callback, and the newest value is what a poll reads.
So a sound reaches the wire at most one block plus one tick after it reaches the
device's converter (20 ms at 100 Hz, and the device's own input latency, which
`description` gives), plus the microseconds of the block's DSP. ``audio:FILE`` (a path
ending in .wav, .flac, .ogg or .aiff) feeds a sound file in real time through the same
block path, a block when the last of its samples is due, from the first poll on; it
ends with the file.

A run stops (an `InputError`, the profile's fault policy) if the device's stream dies.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from driver.errors import InputError, ProfileError
from driver.input import mapping
from driver.input.base import InputSource, InputState
from driver.input.config import InputConfig
from driver.lipsync import SOUND_SUFFIXES, Envelope, profile_settings, read_sound

SPEC = "audio[:DEVICE|FILE]"

_NO_DEVICE_FIX = ("plug in a microphone (or name another: audio:DEVICE, an index or part "
                  "of a name from `python -m sounddevice`), or feed a sound file in real "
                  "time: audio:VOICE.wav")


def make(arg: str, config: InputConfig, clock: Callable[[], float], backend) -> AudioSource:
    if "audio" in config.tables:
        raise ProfileError("the audio input's settings are the profile's [lipsync] table "
                           "(the same as spatialkey lipsync's); move them there",
                           path=config.path, key="input.audio")
    settings = profile_settings(config.path)
    if Path(arg).suffix.lower() in SOUND_SUFFIXES:
        samples, rate_hz = read_sound(arg)
        envelope = Envelope(settings, rate_hz, what=arg)
        feed: _Feed = _FileFeed(samples, envelope, clock)
        description = f"sound file {arg} in real time ({rate_hz:g} Hz)"
        duration_s: float | None = len(samples) / rate_hz
    else:
        feed = _DeviceFeed(arg, settings)
        envelope = feed.envelope
        description = feed.description
        duration_s = None
    source = AudioSource(config.settings_for("script"), clock, feed, description, duration_s)
    source.block_s = envelope.hop_s
    return source


class _Feed:
    """What produces the envelope: `value` is the newest (a float: one store, no lock)."""

    value = 0.0
    error = ""  # set when the feed died: the next poll raises it

    def start(self, now_s: float) -> None: ...

    def close(self) -> None: ...


class AudioSource(InputSource):
    kind = "audio"
    block_s = 0.0  # the feed's block: one hop of the envelope
    started_s: float | None = None  # the first poll: a file's first sample is due then

    def __init__(self, settings: mapping.MapSettings, clock: Callable[[], float], feed: _Feed,
                 description: str, duration_s: float | None):
        super().__init__(settings, clock)
        self._feed, self.description, self.duration_s = feed, description, duration_s
        self._still = np.zeros(3)

    @property
    def estop(self) -> str:
        return ""  # a voice presses no button

    def poll(self, now_s: float) -> InputState:
        feed = self._feed
        if self.started_s is None:
            self.started_s = now_s
            feed.start(now_s)
        if feed.error:
            raise InputError(f"{self.description}: {feed.error}")
        self._still[0] = feed.value
        cursor = mapping.clamp(self._still, self.settings)
        self.state = mapping.MapState(cursor=cursor, home=self.state.home, buttons=0)
        return InputState(cursor, 0, ())

    def close(self) -> None:
        self._feed.close()


class _FileFeed(_Feed):
    """A sound file, one block (a hop) at a time, each when its last sample is due."""

    def __init__(self, samples: np.ndarray, envelope: Envelope, clock: Callable[[], float]):
        self._samples, self.envelope, self._clock = samples, envelope, clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, now_s: float) -> None:
        self._thread = threading.Thread(target=self._run, args=(now_s,), daemon=True,
                                        name="audio file feed")
        self._thread.start()

    def _run(self, t0_s: float) -> None:
        hop, hop_s, samples = self.envelope.hop, self.envelope.hop_s, self._samples
        for k in range(-(-len(samples) // hop)):
            due_s = t0_s + (k + 1) * hop_s
            wait_s = due_s - self._clock()
            if wait_s > 0 and self._stop.wait(wait_s):
                return
            if self._stop.is_set():
                return
            deliver(self, self.envelope.feed(samples[k * hop:(k + 1) * hop]))

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)


def deliver(feed: _Feed, values: np.ndarray) -> None:
    """The newest of a block's envelope values is the feed's value."""
    if len(values):
        feed.value = float(values[-1])


class _DeviceFeed(_Feed):
    """A sound input device through sounddevice, in blocks of one hop."""

    def __init__(self, arg: str, settings):
        try:
            import sounddevice as sd
        except OSError as exc:  # sounddevice loads PortAudio as it is imported
            raise InputError(f"audio{':' + arg if arg else ''}: no PortAudio library here "
                             f"({exc}); install it (Debian: libportaudio2), or feed a sound "
                             "file in real time: audio:VOICE.wav") from None
        device: int | str | None = int(arg) if arg.isdigit() else (arg or None)
        named = f"named {arg!r} " if arg else ""
        try:
            info = sd.query_devices(device, kind="input")
        except (sd.PortAudioError, ValueError) as exc:
            raise InputError(f"audio{':' + arg if arg else ''}: no sound input device {named}"
                             f"here ({exc}); {_NO_DEVICE_FIX}") from None
        if int(info.get("max_input_channels", 0)) < 1:
            raise InputError(f"audio:{arg}: {info['name']!r} has no input channels; "
                             f"{_NO_DEVICE_FIX}")
        rate_hz = float(info["default_samplerate"])
        self.envelope = Envelope(settings, rate_hz, what=f"the device {info['name']!r}")
        try:
            self._stream = sd.InputStream(device=device, channels=1, samplerate=rate_hz,
                                          blocksize=self.envelope.hop, dtype="float32",
                                          latency="low", callback=self._block,
                                          finished_callback=self._finished)
            self._stream.start()
        except (sd.PortAudioError, ValueError) as exc:
            raise InputError(f"audio:{arg}: cannot open {info['name']!r} ({exc}); "
                             f"{_NO_DEVICE_FIX}") from None
        self.overflows = 0
        self._closing = False
        self.description = (f"microphone {info['name']!r} ({rate_hz:g} Hz, blocks of "
                            f"{self.envelope.hop_s * 1000:.1f} ms, input latency "
                            f"{self._stream.latency * 1000:.1f} ms)")

    def _block(self, indata, frames, time, status) -> None:
        if status.input_overflow:
            self.overflows += 1
        deliver(self, self.envelope.feed(indata[:, 0]))

    def _finished(self) -> None:
        if not self._closing:
            self.error = "the sound input stopped (unplugged?)"

    def close(self) -> None:
        self._closing = True
        self._stream.close()

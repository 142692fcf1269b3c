"""Timecode sources: where the chase's samples come from, each polled by the loop.

`open_source(spec)` gives a `TimecodeSource` for a `TimecodeSpec`: an LTC file (played
from its first sample in real time from the first poll), an LTC audio input
(sounddevice), an MTC file (its messages at their times, from the first poll) or an MTC
port (python-rtmidi). `poll(now_s)` takes what has arrived, feeds the chase and returns
its `Reading`; it never waits. A live input's callback (its own thread) only appends to
a deque, with the monotonic time of what it got (`block_end_s`; a MIDI message's: when
the callback ran).
"""

from __future__ import annotations

import collections
import re
import time
from pathlib import Path

import numpy as np

from driver.errors import InputError
from driver.timecode.chase import Chase, Reading
from driver.timecode.spec import TimecodeSpec

#: Samples fed to the decoder at a time from a file: an audio input's usual block.
FILE_BLOCK = 256
#: An input's block, in samples (at 48 kHz: 5.3 ms).
INPUT_BLOCK = 256


class TimecodeSource:
    """A producer of chase samples. `poll(now_s)` → the chase's `Reading` at `now_s`."""

    name = "timecode"

    def __init__(self, chase: Chase | None):
        self.chase = chase or Chase()

    def _drain(self, now_s: float) -> None:
        raise NotImplementedError

    def poll(self, now_s: float) -> Reading:
        self._drain(now_s)
        return self.chase.position(now_s)

    def close(self) -> None:
        pass


class LtcFile(TimecodeSource):
    def __init__(self, path: Path, chase: Chase | None = None, block: int = FILE_BLOCK):
        super().__init__(chase)
        from driver.timecode.ltc import LtcReader

        self.audio, self.sample_rate = read_audio(path)
        self.name = f"LTC file {str(path)!r}"
        if not _has_ltc(self.audio, self.sample_rate):  # as an MTC file with none is refused
            raise InputError(f"timecode file {str(path)!r}: no LTC frame in its first channel; "
                             "give the timecode track (a DAW's LTC export, a recording of "
                             "the LTC output)")
        self.reader = LtcReader(self.sample_rate)
        self.block = block
        self.t0_s: float | None = None
        self._done = 0

    def start(self, now_s: float) -> None:
        """Its first sample plays at `now_s` (default: at the first poll)."""
        self.t0_s = now_s

    def _drain(self, now_s: float) -> None:
        if self.t0_s is None:
            self.t0_s = now_s
        upto = min(len(self.audio), int((now_s - self.t0_s) * self.sample_rate))
        sr, feed, reader = self.sample_rate, self.chase.feed, self.reader
        while self._done < upto:
            end = min(upto, self._done + self.block)
            for sample in reader.feed(self.audio[self._done:end], self.t0_s + end / sr):
                feed(sample)
            self._done = end

    def close(self) -> None:
        self.reader.close()


def _has_ltc(audio: np.ndarray, sample_rate: int, block: int = 8192) -> bool:
    """Whether any LTC frame decodes from `audio`, stopping at the first."""
    from driver.timecode.ltc import LtcReader

    reader = LtcReader(sample_rate)
    try:
        for at in range(0, len(audio), block):
            end = min(len(audio), at + block)
            if reader.feed(audio[at:end], end / sample_rate):
                return True
        return False
    finally:
        reader.close()


def read_audio(path: Path) -> tuple[np.ndarray, int]:
    """A sound file's first channel as float32 and its sample rate; InputError naming it."""
    import soundfile

    if not path.is_file():
        raise InputError(f"timecode file {str(path)!r} not found")
    try:
        data, sample_rate = soundfile.read(str(path), dtype="float32", always_2d=True)
    except (RuntimeError, soundfile.LibsndfileError) as exc:
        raise InputError(f"timecode file {str(path)!r}: not a sound file soundfile can read "
                         f"({exc})") from None
    return np.ascontiguousarray(data[:, 0]), int(sample_rate)


class LtcInput(TimecodeSource):
    def __init__(self, device: str, chase: Chase | None = None, sample_rate: int = 48000):
        super().__init__(chase)
        from driver.timecode.ltc import LtcReader

        sd = _sounddevice()
        index, name = pick_input_device(sd, device)
        self.name = f"LTC input {name!r}"
        self._blocks: collections.deque = collections.deque(maxlen=4096)
        blocks, clock = self._blocks, time.monotonic

        def callback(indata, frames, time_info, status):  # PortAudio's thread
            blocks.append((indata[:, 0].copy(),
                           block_end_s(clock(), time_info.currentTime,
                                       time_info.inputBufferAdcTime, frames, sample_rate)))

        try:
            self.stream = sd.InputStream(device=index, channels=1, samplerate=sample_rate,
                                         blocksize=INPUT_BLOCK, dtype="float32",
                                         callback=callback)
            self.stream.start()
        except sd.PortAudioError as exc:
            raise InputError(f"{self.name}: cannot open it at {sample_rate} Hz ({exc})") from None
        self.reader = LtcReader(sample_rate)

    def _drain(self, now_s: float) -> None:
        blocks, feed = self._blocks, self.chase.feed
        while blocks:
            block, end_s = blocks.popleft()
            for sample in self.reader.feed(block, end_s):
                feed(sample)

    def close(self) -> None:
        self.stream.stop()
        self.stream.close()
        self.reader.close()


def block_end_s(now_s: float, stream_now_s: float, adc_s: float, frames: int,
                sample_rate: int) -> float:
    """When an input block's last sample was heard, on the monotonic clock: PortAudio's
    capture time of its first sample (on the stream's clock, `adc_s`) moved to `now_s`'s
    clock, plus the block; where the host gives no such times (0, or not in the last
    second), the callback's own time, `now_s`, which is later by the input's latency."""
    latency_s = stream_now_s - adc_s
    if adc_s > 0 and 0 <= latency_s < 1.0:
        return now_s - latency_s + frames / sample_rate
    return now_s


def _sounddevice():
    try:
        import sounddevice
    except OSError as exc:  # the PortAudio library is missing
        raise InputError(f"LTC from an audio input needs PortAudio ({exc}); install Debian's "
                         "libportaudio2, or read LTC from a file: --timecode ltc:FILE.wav") from None
    return sounddevice


def pick_input_device(sd, wanted: str) -> tuple[int, str]:
    """(index, name) of the input device `wanted` names (its number or part of its name;
    "": the default input); InputError listing the inputs if none fits."""
    inputs = [(i, d["name"]) for i, d in enumerate(sd.query_devices())
              if d["max_input_channels"] > 0]
    listed = "; ".join(f"{i}: {n}" for i, n in inputs) or "none"
    if not inputs:
        raise InputError("no audio input device for LTC (PortAudio lists none); plug one in, "
                         "or read LTC from a file: --timecode ltc:FILE.wav")
    if not wanted:
        default = sd.default.device[0]
        for i, n in inputs:
            if i == default:
                return i, n
        return inputs[0]
    for i, n in inputs:
        if wanted == str(i) or wanted.lower() in n.lower():
            return i, n
    raise InputError(f"no audio input matches {wanted!r} for LTC; the inputs are: {listed}")


class MtcFile(TimecodeSource):
    """A MIDI file's MTC (quarter frames, full frames) at its times from the first poll."""

    def __init__(self, path: Path, chase: Chase | None = None):
        super().__init__(chase)
        import mido

        from driver.timecode.mtc import MtcReader

        if not path.is_file():
            raise InputError(f"timecode file {str(path)!r} not found")
        try:
            midi = mido.MidiFile(str(path))
        except (OSError, EOFError, ValueError, KeyError) as exc:
            raise InputError(f"timecode file {str(path)!r}: not a MIDI file ({exc})") from None
        self.name = f"MTC file {str(path)!r}"
        t, self.messages = 0.0, []
        for message in midi:
            t += message.time
            if not message.is_meta:
                self.messages.append((t, message))
        if not any(m.type == "quarter_frame" for _, m in self.messages):
            raise InputError(f"timecode file {str(path)!r} has no MTC quarter frames")
        self.reader = MtcReader()
        self.t0_s: float | None = None
        self._next = 0

    def start(self, now_s: float) -> None:
        self.t0_s = now_s

    def _drain(self, now_s: float) -> None:
        if self.t0_s is None:
            self.t0_s = now_s
        messages, t0 = self.messages, self.t0_s
        while self._next < len(messages) and t0 + messages[self._next][0] <= now_s:
            t, message = messages[self._next]
            self._next += 1
            sample = self.reader.feed(message, t0 + t)
            if sample is not None:
                self.chase.feed(sample)


class MtcPort(TimecodeSource):
    """A MIDI input port's MTC, read by python-rtmidi's callback (its arrival times)."""

    def __init__(self, wanted: str, chase: Chase | None = None):
        super().__init__(chase)
        from driver.input.sources.midi import midi_ports, pick_port
        from driver.timecode.mtc import MtcReader

        names, problem = midi_ports()
        if problem:
            why = re.split(r",? \(?or play a take", problem)[0]
            raise InputError(f"no MIDI input for MTC: {why}; or read MTC from a file: "
                             "--timecode mtc:FILE.mid")
        port = pick_port(names, wanted)
        import rtmidi

        self.name = f"MTC port {port!r}"
        self._queue: collections.deque = collections.deque(maxlen=4096)
        queue, clock = self._queue, time.monotonic
        self.midi_in = rtmidi.MidiIn()
        try:
            self.midi_in.ignore_types(sysex=False, timing=True)  # full frames are SysEx
            self.midi_in.set_callback(lambda event, data=None: queue.append((event[0], clock())))
            self.midi_in.open_port(names.index(port))
        except rtmidi.RtMidiError as exc:
            self.midi_in.delete()
            raise InputError(f"{self.name}: cannot open it ({exc})") from None
        self.reader = MtcReader()

    def _drain(self, now_s: float) -> None:
        import mido

        queue = self._queue
        while queue:
            data, at_s = queue.popleft()
            try:
                message = mido.Message.from_bytes(data)
            except ValueError:
                continue
            sample = self.reader.feed(message, at_s)
            if sample is not None:
                self.chase.feed(sample)

    def close(self) -> None:
        self.midi_in.close_port()
        self.midi_in.delete()


def open_source(spec: TimecodeSpec, chase: Chase | None = None) -> TimecodeSource:
    if spec.kind == "ltc":
        return LtcFile(spec.path, chase) if spec.path else LtcInput(spec.arg, chase)
    return MtcFile(spec.path, chase) if spec.path else MtcPort(spec.arg, chase)

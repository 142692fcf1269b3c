"""A voice's envelope for a jaw: the `[lipsync]` settings and the block-by-block DSP.

The DSP is scipy.signal's: a Butterworth band-pass to speech (second-order sections,
``sosfilt`` carrying its state ``zi`` from block to block), the RMS of each hop (over the
last ``window_s`` of hops), a noise gate and a dB range mapped to 0..1, attack and
release smoothing (a release ends, shut, under 1 % of the range while gated), and a
gamma curve. `Envelope.feed` takes any number of samples and
returns the values of the hops they complete, so a live source (a block of a
microphone at a time) and `envelope_of` (a whole file in one call) run the same code
and give the same values. Value k is the envelope of the hop ending at sample
(k + 1) * hop: causal, as a live jaw must be.

The settings are a `[lipsync]` table (a rig profile's, or a ``--settings`` file's);
every key is optional, an unknown key or a bad value is a `ProfileError` naming the
file and key. scipy is imported when an `Envelope` is made, not with this module
(a profile's table is checked without it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from driver._toml import Table, read_toml
from driver.errors import InputError, ProfileError

if TYPE_CHECKING:  # numpy is imported where the sound is worked on: a profile's
    import numpy as np  # [lipsync] table is read without it

#: The sound files read (soundfile's formats).
SOUND_SUFFIXES = (".wav", ".flac", ".ogg", ".aiff", ".aif")


@dataclass(frozen=True)
class LipsyncSettings:
    """The `[lipsync]` table; `source` names where the values came from (for errors)."""

    low_hz: float = 100.0  # band-pass: the lowest of speech kept
    high_hz: float = 3000.0  # and the highest (under half the sample rate)
    order: int = 4  # Butterworth order of each edge
    hop_s: float = 0.01  # one envelope value per hop; the live source's block size
    window_s: float = 0.02  # RMS over this much of the newest sound (whole hops)
    attack_s: float = 0.01  # time constant of the opening (0: at once)
    release_s: float = 0.06  # time constant of the closing (0: at once)
    gate_db: float = -45.0  # RMS below this (dB full scale) is silence: the jaw shut
    full_db: float = -15.0  # RMS at or over this opens the jaw fully
    gamma: float = 0.8  # the curve: value ** gamma (under 1 opens sooner)
    source: str = "the defaults"

    def table(self) -> dict[str, float | int]:
        """The settings as a `[lipsync]` table (for a recording's header)."""
        return {k: v for k, v in asdict(self).items() if k != "source"}


#: (key, kind, lowest, highest, what) of each setting; bounds inclusive.
_RANGES: dict[str, tuple[type, float, float, str]] = {
    "low_hz": (float, 1.0, 20000.0, "Hz"),
    "high_hz": (float, 1.0, 40000.0, "Hz"),
    "order": (int, 1, 10, "(the Butterworth order)"),
    "hop_s": (float, 0.001, 0.05, "s"),
    "window_s": (float, 0.001, 0.5, "s"),
    "attack_s": (float, 0.0, 2.0, "s"),
    "release_s": (float, 0.0, 5.0, "s"),
    "gate_db": (float, -120.0, 0.0, "dB full scale"),
    "full_db": (float, -120.0, 0.0, "dB full scale"),
    "gamma": (float, 0.1, 5.0, "(the curve's exponent)"),
}
KEYS = tuple(_RANGES)
#: A release below this share of the range, the voice gated, ends: the jaw is shut.
_SHUT = 0.01


def parse_settings(table: Mapping[str, Any] | None, where: str | None,
                   base: LipsyncSettings = LipsyncSettings()) -> LipsyncSettings:
    """A `[lipsync]` table's settings over `base`; errors name `where` and ``lipsync.KEY``."""
    t = Table(where, "lipsync", dict(table or {}), KEYS)
    values: dict[str, Any] = {}
    for key, (kind, low, high, unit) in _RANGES.items():
        value = t.get(key, kind, default=None)
        if value is None:
            continue
        if not low <= value <= high:
            t.fail(key, f"{key} = {value!r} is out of range; give {low:g} to {high:g} {unit}")
        values[key] = value
    out = replace(base, **values, source=where or base.source) if values else base
    if out.high_hz <= out.low_hz:
        t.fail("high_hz" if "high_hz" in values else "low_hz",
               f"the band is {out.low_hz:g}..{out.high_hz:g} Hz: high_hz must be over low_hz")
    if out.window_s < out.hop_s:
        t.fail("window_s" if "window_s" in values else "hop_s",
               f"window_s ({out.window_s:g} s) must be at least hop_s ({out.hop_s:g} s)")
    if out.full_db <= out.gate_db:
        t.fail("full_db" if "full_db" in values else "gate_db",
               f"full_db ({out.full_db:g}) must be over gate_db ({out.gate_db:g}): the jaw "
               "opens from the gate up to full")
    return out


def profile_settings(profile_path: str | Path | None) -> LipsyncSettings:
    """The `[lipsync]` table of the rig profile at `profile_path` (None: the defaults)."""
    if profile_path is None:
        return LipsyncSettings()
    raw = read_toml(profile_path, "profile")
    return parse_settings(raw.get("lipsync"), str(profile_path))


def file_settings(path: str | Path, base: LipsyncSettings = LipsyncSettings()) -> LipsyncSettings:
    """A ``--settings FILE``: a TOML file of one `[lipsync]` table, over `base`."""
    raw = read_toml(path, "settings")
    Table(str(path), "", raw, ("lipsync",))
    if "lipsync" not in raw:
        raise ProfileError("no [lipsync] table; a settings file holds one, e.g. "
                           "[lipsync] gate_db = -40", path=str(path))
    if not isinstance(raw["lipsync"], dict):
        raise ProfileError("expected a table [lipsync]", path=str(path), key="lipsync")
    return parse_settings(raw["lipsync"], str(path), base)


class Envelope:
    """The envelope of one sound, fed block by block (`feed`); values 0..1, one per hop."""

    def __init__(self, settings: LipsyncSettings, sample_rate_hz: float, *,
                 what: str = "the sound"):
        import numpy as np
        from scipy import signal

        s = self.settings = settings
        nyquist_hz = sample_rate_hz / 2.0
        if s.high_hz >= nyquist_hz:
            raise InputError(f"{what}: its sample rate, {sample_rate_hz:g} Hz, cannot carry the "
                             f"band up to lipsync.high_hz = {s.high_hz:g} Hz (of {s.source}): "
                             f"resample it (sox IN -r 16000 OUT) or set high_hz under "
                             f"{nyquist_hz:g}")
        self.sample_rate_hz = float(sample_rate_hz)
        self.hop = max(1, round(s.hop_s * sample_rate_hz))  # samples per hop
        self.hop_s = self.hop / self.sample_rate_hz
        self._sos = signal.butter(s.order, [s.low_hz, s.high_hz], btype="bandpass",
                                  fs=sample_rate_hz, output="sos")
        self._sosfilt = signal.sosfilt
        self._zi = np.zeros((self._sos.shape[0], 2))  # at rest: silence before the sound
        self._pending = np.zeros(0)  # filtered samples short of a whole hop
        self._energies = np.zeros(max(1, round(s.window_s / s.hop_s)))  # the window's hops
        self._next = 0  # where the next hop's energy goes in the ring
        self._attack = math.exp(-self.hop_s / s.attack_s) if s.attack_s > 0 else 0.0
        self._release = math.exp(-self.hop_s / s.release_s) if s.release_s > 0 else 0.0
        self._span_db = s.full_db - s.gate_db
        self._level = 0.0
        self.hops = 0  # values given so far

    def feed(self, samples: np.ndarray) -> np.ndarray:
        """The values of the hops these samples (mono, full scale ±1) complete, in order."""
        import numpy as np

        y, self._zi = self._sosfilt(self._sos, np.asarray(samples, dtype=np.float64),
                                    zi=self._zi)
        if len(self._pending):
            y = np.concatenate((self._pending, y))
        n = len(y) // self.hop
        self._pending = y[n * self.hop:]
        if not n:
            return np.zeros(0)
        energies = np.mean(np.square(y[:n * self.hop]).reshape(n, self.hop), axis=1)
        out = np.empty(n)
        ring, size, gate_db, span_db = self._energies, len(self._energies), \
            self.settings.gate_db, self._span_db
        level, gamma = self._level, self.settings.gamma
        for k in range(n):
            ring[self._next] = energies[k]
            self._next = (self._next + 1) % size
            mean_square = float(np.mean(ring))
            db = 10.0 * math.log10(mean_square) if mean_square > 0.0 else -math.inf
            # The gate and the range: silence below gate_db, fully open from full_db.
            target = min(max((db - gate_db) / span_db, 0.0), 1.0)
            a = self._attack if target > level else self._release
            level = a * level + (1.0 - a) * target
            if level < _SHUT and target == 0.0:
                level = 0.0  # shut, not an endless tail of a release
            out[k] = level ** gamma
        self._level = level
        self.hops += n
        return out


def read_sound(path: str | Path) -> tuple[np.ndarray, float]:
    """(mono samples, full scale ±1; sample rate in Hz) of a sound file; errors name it."""
    import soundfile

    if not Path(path).is_file():
        raise InputError(f"{path}: no such sound file; check the path")
    try:
        data, rate = soundfile.read(str(path), dtype="float64", always_2d=True)
    except (OSError, RuntimeError, soundfile.LibsndfileError) as exc:
        raise InputError(f"{path}: cannot read the sound ({exc}); give a WAV, FLAC or OGG "
                         "file") from None
    if not len(data):
        raise InputError(f"{path}: the sound file holds no samples")
    return data.mean(axis=1), float(rate)


def envelope_of(samples: np.ndarray, sample_rate_hz: float, settings: LipsyncSettings,
                what: str = "the sound") -> tuple[np.ndarray, np.ndarray]:
    """(t_s, values) of a whole sound: value k at the end of hop k (`Envelope`)."""
    import numpy as np

    env = Envelope(settings, sample_rate_hz, what=what)
    values = env.feed(samples)
    return (np.arange(1, len(values) + 1) * env.hop_s), values


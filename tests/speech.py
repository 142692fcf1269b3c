"""Speech for the lipsync tests, made by espeak-ng and cut together by sox (Debian's
packages, which `make` installs): phrases with silences between them, at a given rate."""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest


@dataclass(frozen=True)
class Speech:
    path: Path
    spoken_s: tuple[tuple[float, float], ...]  # (start, end) of each phrase's sound
    silent_s: tuple[tuple[float, float], ...]  # (start, end) of the silences around them


def _run(*args: str) -> None:
    subprocess.run(args, check=True, capture_output=True, timeout=60)


def _length_s(path: Path) -> float:
    out = subprocess.run(["soxi", "-D", str(path)], check=True, capture_output=True, text=True)
    return float(out.stdout)


def speech(folder: Path, phrases=("Hello there, my friend.", "How are you today?"),
           pause_s: float = 0.8, rate_hz: int = 16000, name: str = "voice.wav") -> Speech:
    """The phrases, each after `pause_s` of silence, and `pause_s` after the last, as one
    mono WAV at `rate_hz`. espeak-ng's own leading and trailing silence is cut off (sox
    ``silence``), so the phrases' times are where their sound is."""
    if not (shutil.which("espeak-ng") and shutil.which("sox")):
        pytest.skip("needs espeak-ng and sox (make installs them)")
    parts, spoken, silent, t = [], [], [], 0.0
    for i, text in enumerate(phrases):
        raw, cut = folder / f"phrase{i}.wav", folder / f"phrase{i}-cut.wav"
        _run("espeak-ng", "-w", str(raw), text)
        _run("sox", str(raw), "-r", str(rate_hz), "-c", "1", str(cut),
             "silence", "1", "0.01", "0.5%", "reverse", "silence", "1", "0.01", "0.5%",
             "reverse")
        length = _length_s(cut)
        silent.append((t, t + pause_s))
        spoken.append((t + pause_s, t + pause_s + length))
        t += pause_s + length
        parts.append(str(cut))
    silent.append((t, t + pause_s))
    out = folder / name
    joined = folder / "joined.wav"
    _run("sox", *parts, str(joined)) if len(parts) > 1 else shutil.copy(parts[0], joined)
    # pause_s before each phrase: sox `pad` at the joins, and after the last.
    positions = [f"{pause_s}@{start - pause_s * (i + 1):.6f}"
                 for i, (start, _) in enumerate(spoken)]
    _run("sox", str(joined), str(out), "pad", *positions, f"{pause_s}")
    return Speech(out, tuple(spoken), tuple(silent))


def silence(folder: Path, length_s: float = 2.0, rate_hz: int = 16000,
            noise_db: float | None = None, name: str = "silence.wav") -> Path:
    """`length_s` of digital silence, or of white noise at `noise_db` dB full scale (RMS)."""
    import soundfile

    n = int(length_s * rate_hz)
    samples = np.zeros(n)
    if noise_db is not None:
        samples = np.random.default_rng(7).standard_normal(n) * 10 ** (noise_db / 20)
    path = folder / name
    soundfile.write(str(path), samples, rate_hz, subtype="PCM_16")
    return path

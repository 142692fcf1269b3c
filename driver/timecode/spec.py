"""``--timecode`` specs: ``ltc[:DEVICE|FILE.wav]`` and ``mtc[:PORT|FILE.mid]``.

An argument naming a sound file (``.wav``, ``.flac``, ``.ogg``, ``.aif(f)``) or a MIDI
file (``.mid``, ``.midi``) is a file, resolved against `base_dir`; anything else is an
audio input device or a MIDI port (its number or part of its name; none: the default).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from driver.errors import InputError

SPEC_HELP = "ltc[:DEVICE|FILE.wav] or mtc[:PORT|FILE.mid]"
SOUND_SUFFIXES = (".wav", ".flac", ".ogg", ".aif", ".aiff")
MIDI_SUFFIXES = (".mid", ".midi")


@dataclass(frozen=True)
class TimecodeSpec:
    kind: str  # "ltc" or "mtc"
    arg: str = ""  # a device or port, when not a file
    path: Path | None = None  # a file

    @property
    def text(self) -> str:
        return f"{self.kind}:{self.path or self.arg}" if (self.path or self.arg) else self.kind


def parse_spec(text: str, base_dir: Path | None = None) -> TimecodeSpec:
    kind, _, arg = text.strip().partition(":")
    kind = kind.lower()
    if kind not in ("ltc", "mtc"):
        raise InputError(f"--timecode {text!r}: choose {SPEC_HELP}")
    suffix = Path(arg).suffix.lower()
    own, other = ((SOUND_SUFFIXES, MIDI_SUFFIXES) if kind == "ltc"
                  else (MIDI_SUFFIXES, SOUND_SUFFIXES))
    if suffix in other:
        raise InputError(f"--timecode {text!r}: {kind} does not read a {suffix} file "
                         f"({'LTC is audio: ltc:FILE.wav' if kind == 'mtc' else 'MTC is MIDI: mtc:FILE.mid'})")
    if suffix in own:
        path = Path(arg).expanduser()
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        if not path.is_file():
            raise InputError(f"--timecode {text!r}: file {str(path)!r} not found")
        return TimecodeSpec(kind, path=path)
    if "/" in arg or Path(arg).expanduser().is_file():  # a path, not to a file it reads
        files = "a sound file (.wav, .flac, .ogg, .aiff)" if kind == "ltc" else \
            "a MIDI file (.mid)"
        raise InputError(f"--timecode {text!r}: {kind} reads {files}, or a "
                         f"{'device' if kind == 'ltc' else 'port'} by number or name")
    return TimecodeSpec(kind, arg=arg)

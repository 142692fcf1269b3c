"""Export: a take or a show rendered for a microcontroller player on the servo bus.

`export(profile, files, outdir, target)` renders the goal ticks `play` would send
(`driver.export.render`), packs them with the servos' limits, speed clamps, the protocol's
registers and the torque policies into the binary (`driver.export.binary`), refuses what
the target cannot run (`driver.export.targets`) before writing anything, and writes the
sketch folder (`driver.export.sketch`): the player core from ``player/`` (plain C++ on the
Arduino API; ``player/linux/`` builds the same core on Linux against a pty), the board
file, the show as a header and as a file. Format and player: docs/export.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from driver.export.binary import ShowImage
    from driver.profile import Profile

#: The player's static state (`SkPlayer`), bytes: a base and a share per servo of
#: SK_MAX_SERVOS (its state, read misses, packet buffer), as the Linux build's
#: ``player_linux --state-bytes`` counts them on a 64-bit host (a 32-bit board's is a
#: little smaller). The tests check it against the build.
STATE_BASE_BYTES = 228
STATE_PER_SERVO_BYTES = 30


@dataclass(frozen=True)
class Exported:
    image: ShowImage
    data: bytes
    written: tuple[Path, ...]
    seconds: float  # of takes (each once)
    servo_seconds: float
    notes: tuple[str, ...] = ()  # what `play` would say of the recordings

    @property
    def bytes_per_servo_second(self) -> float:
        return len(self.data) / self.servo_seconds if self.servo_seconds else 0.0


def render_files(profile: Profile, show_path: str | None, keys: list[str], takes: list[str],
                 *, rate_hz: float | None = None, loops: int = 1,
                 notes: list[str] | None = None) -> tuple[ShowImage, str]:
    """(the image, its title) for a show file, or else for ``KEYS... TAKE.jsonl...``;
    what `play` would say of the recordings goes to `notes`."""
    from driver.export.render import show_image, take_image

    if show_path is not None:
        from driver.show import load_show

        show = load_show(show_path)
        if rate_hz is not None:
            raise ValueError(f"{show_path}: a show plays at its own rate_hz ({show.rate_hz:g}); "
                             "drop --rate, or change rate_hz in the show file")
        return show_image(profile, show, notes), show.name
    return take_image(profile, keys, takes, rate_hz, loops, notes), Path(takes[0]).stem


def export(profile: Profile, outdir: str | Path, target_name: str = "esp32", *,
           show_path: str | None = None, keys: Sequence[str] = (), takes: Sequence[str] = (),
           rate_hz: float | None = None, loops: int = 1) -> Exported:
    """Render a show (`show_path`) or a take (`keys`, `takes`, as `play`), refuse what the
    target cannot run, and write the sketch into `outdir`."""
    from driver.errors import ExportRefused
    from driver.export.binary import encode
    from driver.export.sketch import write_sketch
    from driver.export.targets import get_target, refusals

    target = get_target(target_name)
    notes: list[str] = []
    image, title = render_files(profile, show_path, list(keys), list(takes), rate_hz=rate_hz,
                                loops=loops, notes=notes)
    data = encode(image)
    ticks = sum(len(t.goal_ticks) for t in image.takes)
    seconds = ticks * image.period_us / 1e6
    why = refusals(target, data_bytes=len(data), n_servos=len(image.servos),
                   baudrate=image.baudrate, seconds=seconds)
    if why:
        raise ExportRefused(f"{title}: the {target.name} cannot play it: " + "; ".join(why)
                            + ". Nothing was written")
    written = write_sketch(Path(outdir), image, data, target, title)
    return Exported(image, data, tuple(written), seconds, seconds * len(image.servos),
                    tuple(dict.fromkeys(notes)))


def state_bytes(n_servos: int) -> int:
    """The player's static state (RAM) for `n_servos`: see STATE_BASE_BYTES."""
    return STATE_BASE_BYTES + STATE_PER_SERVO_BYTES * n_servos

"""The sketch folder `spatialkey export` writes: the player core (copied from this
package's ``player/``), a board file for the target, the show as a header and as a
file, and the ``.ino`` the Arduino IDE or PlatformIO opens. Every file is written
atomically; the folder's name is the sketch's (the IDE wants ``NAME/NAME.ino``).
"""

from __future__ import annotations

import re
from pathlib import Path

from driver.export.binary import ShowImage
from driver.export.targets import Target
from spatialkey.files import atomic_write_bytes, atomic_write_text

PLAYER_DIR = Path(__file__).resolve().parent / "player"
#: The core, copied as it is (the Linux build in the tests compiles the same files).
CORE = ("sk_player.h", "sk_player.cpp")
#: What the folder holds besides NAME.ino.
WRITTEN = (*CORE, "sk_board.h", "show_data.h", "show.bin")


def sketch_name(outdir: Path) -> str:
    """The .ino's name: the folder's, made a C identifier as the IDE requires."""
    name = re.sub(r"\W", "_", outdir.resolve().name) or "show"
    return name if not name[0].isdigit() else f"show_{name}"


def write_sketch(outdir: Path, image: ShowImage, data: bytes, target: Target,
                 title: str) -> list[Path]:
    """Write the sketch into `outdir` (created if missing); the paths written."""
    outdir.mkdir(parents=True, exist_ok=True)
    written = []
    for name in CORE:
        path = outdir / name
        atomic_write_text(path, (PLAYER_DIR / name).read_text())
        written.append(path)
    files = {"sk_board.h": board_file(image, target), "show_data.h": data_header(image, data,
                                                                                title),
             f"{sketch_name(outdir)}.ino": ino(target, title)}
    for name, text in files.items():
        atomic_write_text(outdir / name, text)
        written.append(outdir / name)
    atomic_write_bytes(outdir / "show.bin", data)
    written.append(outdir / "show.bin")
    return written


def board_file(image: ShowImage, target: Target) -> str:
    return f"""// Board file for the {target.name}: {target.board}.
// Edit the pins here; nothing else in the sketch names them (the bus UART's are the
// core's own). How to wire and build it: docs/export.md, "Build it and wire it".
#pragma once
// The servo bus: {target.uart} ({target.uart_pins}) to the adapter, at {image.baudrate:,} bps
// (the profile's bus, carried in the show data; the player opens the port at it).
#define SK_BUS {target.uart}
#define SK_BUS_SETUP() do {{ {target.bus_setup}; }} while (0)
// The half-duplex adapter's direction pin (DE/RE): HIGH while sending. Comment it out for
// an adapter that turns the line round by itself.
#define SK_DIR_PIN {target.dir_pin}
// GO and STOP: buttons to ground (the pins' pull-ups hold them HIGH).
#define SK_GO_PIN {target.go_pin}
#define SK_STOP_PIN {target.stop_pin}
#define SK_LOG_BEGIN() Serial.begin(115200)
#define SK_LOG(line) Serial.println(line)
// How long past a reply's own wire time the player waits for it.
#define SK_REPLY_SLACK_US {target.reply_slack_us}
#define SK_MAX_SERVOS {len(image.servos)}
"""


def data_header(image: ShowImage, data: bytes, title: str) -> str:
    lines = [f"// The show {title!r}, exported by spatialkey: {len(data):,} bytes "
             "(format: docs/export.md). The same bytes are in show.bin.",
             f"// {len(image.servos)} servos (ids "
             f"{', '.join(str(s.id) for s in image.servos)}) at "
             f"{1e6 / image.period_us:g} Hz."]
    for k, cue in enumerate(image.cues):
        wait = "GO" if cue.wait_go else f"{cue.wait_ms / 1000:g} s"
        loops = "until GO" if cue.loops == 0 else f"{cue.loops}x"
        lines.append(f"// cue {k + 1} {cue.name!r}: waits {wait}, plays {loops}, "
                     f"{len(image.takes[cue.take].goal_ticks)} ticks")
    if image.idle is not None:
        lines.append(f"// idle: {len(image.takes[image.idle].goal_ticks)} ticks, looped "
                     "between cues")
    lines += ["#pragma once", "#include <stdint.h>",
              f"#define SK_SHOW_BYTES {len(data)}u",
              "static const uint8_t SK_SHOW_DATA[] PROGMEM = {"]
    for at in range(0, len(data), 24):
        lines.append("  " + ",".join(f"0x{b:02x}" for b in data[at:at + 24]) + ",")
    lines.append("};")
    return "\n".join(lines) + "\n"


def ino(target: Target, title: str) -> str:
    return f"""// spatialkey show player: {title!r} for the {target.name} ({target.board}).
// Open this folder in the Arduino IDE and upload (arduino-cli, PlatformIO and the wiring:
// docs/export.md). GO starts the next cue, STOP ends the show as the profile's on_exit says.
#include "sk_player.h"
#include "show_data.h"

static SkPlayer player;

void setup() {{
  SK_LOG_BEGIN();
  SK_BUS_SETUP();
  const char* refused = player.load(SK_SHOW_DATA, SK_SHOW_BYTES);
  if (refused) {{
    SK_LOG(refused);
    return;
  }}
  if (!player.start(SK_BUS)) SK_LOG(player.message());
}}

void loop() {{ player.step(); }}
"""

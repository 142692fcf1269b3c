"""``python -m driver.stage.picture [OUT.png]`` (``make stage-picture``): the README's
picture of the stage, from a real run.

It runs ``spatialkey perform`` on the shipped figure against the simulator, with the
figure-eight input and ``--view`` on a free loopback port, opens the page in headless
Chromium (`driver.stage.browser`), waits until the figure is drawn and the loop has run
long enough for the panel's rate and jitter to be the run's own, and writes a
screenshot. So the picture shows what a user sees today, not a figure from an old build.
Needs Debian's ``chromium`` (``make test`` installs it as root).
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from driver import signals

ROOT = Path(__file__).resolve().parents[2]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"
SETTLE_S = 8.0  # the panel's figures cover the run so far: a few seconds of it
START_S = 120.0


def make(out: Path, width: int = 1280, height: int = 720) -> Path:
    """Write the stage's picture to `out`; the path written."""
    from driver.stage import browser
    from driver.stage.scene import FIGURE_RGB, KEY_RGB
    from driver.stage.scene import _free_port as free_port

    port = free_port("127.0.0.1", 0)
    proc = subprocess.Popen(
        [sys.executable, "-m", "driver.cli", "perform", str(FIGURE), str(KEYS), "--sim",
         "--input", "figure8", "--duration", "300", "--status", "off", f"--view={port}"],
        cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    try:
        url = _view_url(proc)
        with browser.headless_page(url, width, height) as page:
            browser.dismiss_notices(page)
            browser.wait_for_colour(page, FIGURE_RGB, timeout_s=90)
            browser.wait_for_colour(page, KEY_RGB, timeout_s=30, at_least=1e-5)
            time.sleep(SETTLE_S)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_bytes(page.screenshot())
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            signals.reap_killed(proc, 30)
    return out


def _view_url(proc: subprocess.Popen) -> str:
    deadline = time.monotonic() + START_S
    said = []
    output = proc.stdout
    assert output is not None  # started with stdout=PIPE
    while time.monotonic() < deadline:
        line = output.readline()
        if not line:
            break
        said.append(line.strip())
        found = re.match(r"view: (http://\S+)", line.strip())
        if found:
            # The rest is read as it comes, so the command never blocks on a full pipe.
            threading.Thread(target=output.read, daemon=True).start()
            return found.group(1)
    raise RuntimeError("the stage did not start: " + " / ".join(said[-3:]))


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else ROOT / "docs" / "stage.png"
    print(f"wrote {make(out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

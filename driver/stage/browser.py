"""A real headless browser on the stage's page, for the bench and the tests.

Playwright drives the system's Chromium (Debian's ``chromium`` package) through
its DevTools protocol (``connect_over_cdp``): no browser build is downloaded.
WebGL runs in software (SwiftShader) where there is no GPU, as on CI.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time

import numpy as np

from driver import signals

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
INSTALL_HINT = ("install Chromium (Debian/Ubuntu: apt-get update && apt-get install -y "
                "chromium) and Playwright (pip install playwright; no browser download needed)")
CHROMIUM_ARGS = ("--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--ignore-gpu-blocklist", "--disable-dev-shm-usage")


def find_chromium() -> str | None:
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def missing() -> str | None:
    """Why no headless page can be opened here (what to install), or None."""
    if find_chromium() is None:
        return f"no Chromium found; {INSTALL_HINT}"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return f"Playwright is not installed; {INSTALL_HINT}"
    return None


@contextlib.contextmanager
def headless_page(url: str, width: int = 1280, height: int = 720, nice: int = 0):
    """A Playwright page on `url` in headless system Chromium; closed on exit.

    Chromium is started here (``--remote-debugging-port``) and Playwright attaches over
    DevTools, so the browser can run at a lower priority (`nice`), as a browser drawing
    on a GPU costs the machine's CPU little; software WebGL draws on the CPU."""
    with headless_browser(width, height, nice) as chromium, \
            chromium.page(url, width, height) as page:
        yield page


class HeadlessBrowser:
    """A running headless Chromium that Playwright is attached to (`headless_browser`):
    `page` opens a new page (tab) in the browser's own window, closed on exit with the
    cookies it set (a context of its own is a second window, which a loaded machine may
    leave undrawn for longer than a screenshot waits)."""

    def __init__(self, browser, pgid: int):
        self._browser, self.pgid = browser, pgid

    @contextlib.contextmanager
    def page(self, url: str, width: int = 1280, height: int = 720):
        """A new page on `url`; closed on exit, and the browser's cookies cleared."""
        contexts = self._browser.contexts
        context = contexts[0] if contexts else self._browser.new_context()
        page = context.new_page()
        try:
            page.set_viewport_size({"width": width, "height": height})
            page.goto(url)
            page.browser_pgid = self.pgid  # for `group_pids`: what the browser costs
            yield page
        finally:
            page.close()
            context.clear_cookies()


@contextlib.contextmanager
def headless_browser(width: int = 1280, height: int = 720, nice: int = 0):
    """Headless system Chromium with Playwright attached (a `HeadlessBrowser`), for one
    page or many; stopped, with its helper processes, on exit. `nice`: as `headless_page`."""
    from playwright.sync_api import sync_playwright

    reason = missing()
    if reason:
        raise OSError(reason)
    with tempfile.TemporaryDirectory(prefix="spatialkey-chromium-",
                                     ignore_cleanup_errors=True) as profile:
        command = [find_chromium(), "--headless=new", "--remote-debugging-port=0",
                   f"--user-data-dir={profile}", f"--window-size={width},{height}",
                   *CHROMIUM_ARGS, "about:blank"]
        if nice:
            command = ["nice", "-n", str(nice), *command]
        # Its own process group: Chromium's helper processes go with it at the end.
        proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True, start_new_session=True)
        try:
            endpoint = _devtools_endpoint(proc)
            with sync_playwright() as p:
                browser = p.chromium.connect_over_cdp(endpoint)
                try:
                    yield HeadlessBrowser(browser, proc.pid)
                finally:
                    browser.close()
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                signals.reap_killed(proc, 10)


def _devtools_endpoint(proc, timeout_s: float = 60.0) -> str:
    """The ws:// address Chromium prints on stderr once its DevTools server is up."""
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        seen.append(line)
        if line.startswith("DevTools listening on "):
            # Keep draining stderr, or a chatty Chromium blocks on a full pipe.
            threading.Thread(target=proc.stderr.read, daemon=True).start()
            return line.split(" on ", 1)[1].strip()
    raise OSError("Chromium did not start its DevTools server: " + "".join(seen[-5:]))


def screenshot(page) -> np.ndarray:
    """The page as pixels (H, W, 3) uint8."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))


def cpu_s(pids) -> float:
    """CPU seconds (user + system) the processes `pids` have used so far (Linux /proc;
    0 for one that is gone)."""
    total = 0.0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def group_pids(pgid: int) -> list[int]:
    """The processes of process group `pgid` (Chromium and its helpers)."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[2]) == pgid:
                        pids.append(int(entry))
            except (OSError, IndexError, ValueError):
                continue
    return pids


def colour_share(pixels: np.ndarray, rgb, tolerance: int = 40) -> float:
    """The share of `pixels` within `tolerance` of colour `rgb` (each channel)."""
    near = np.all(np.abs(pixels.astype(int) - np.asarray(rgb)) <= tolerance, axis=-1)
    return float(near.mean())


def wait_for_colour(page, rgb, timeout_s: float = 60.0, at_least: float = 2e-4) -> np.ndarray:
    """Screenshots until `rgb` covers `at_least` of the page; the last one. TimeoutError
    if it never does."""
    deadline = time.monotonic() + timeout_s
    while True:
        pixels = screenshot(page)
        if colour_share(pixels, rgb) >= at_least:
            return pixels
        if time.monotonic() > deadline:
            raise TimeoutError(f"colour {rgb} never covered {at_least:.2%} of the page")
        time.sleep(0.5)


def wait_for_text(page, text: str, timeout_s: float = 30.0) -> str:
    """The page's text once it holds `text`: the panel's parts arrive in their own messages,
    after the scene may already be drawn. TimeoutError (naming the text) if it never does."""
    from playwright.sync_api import TimeoutError as PageTimeout

    try:
        page.wait_for_function("t => document.body.innerText.includes(t)", arg=text,
                               timeout=timeout_s * 1000)
    except PageTimeout as exc:
        raise TimeoutError(f"the page never showed {text!r} in {timeout_s:g} s: "
                           f"{page.inner_text('body')[-500:]!r}") from exc
    return page.inner_text("body")


def frame_rate(page, seconds: float = 2.0) -> float:
    """Frames a second the page draws (requestAnimationFrame callbacks)."""
    return float(page.evaluate(
        """(ms) => new Promise(done => { let n = 0; const t0 = performance.now();
             function frame() { n++; if (performance.now() - t0 < ms) requestAnimationFrame(frame);
               else done(n / ((performance.now() - t0) / 1000)); }
             requestAnimationFrame(frame); })""", seconds * 1000))


_DRAW_COUNTER = """() => {
  if (window.__spatialkeyDrawn !== undefined) return;
  window.__spatialkeyDrawn = 0;
  // A frame is the task (an animation-frame callback) whose WebGL calls draw it: the first
  // draw of a task counts it, and a timeout queued behind the task ends it. No frame loop
  // of our own: one would keep Chromium compositing at the display's rate, which would be
  // our cost, not the page's.
  let inFrame = false;
  const ended = () => { inFrame = false; };
  for (const C of [window.WebGL2RenderingContext, window.WebGLRenderingContext]) {
    if (!C) continue;
    for (const f of ["drawElements", "drawArrays", "drawElementsInstanced",
                     "drawArraysInstanced"]) {
      const draw = C.prototype[f];
      if (!draw) continue;
      C.prototype[f] = function (...a) {
        if (!inFrame) { inFrame = true; window.__spatialkeyDrawn++; setTimeout(ended, 0); }
        return draw.apply(this, a);
      };
    }
  }
}"""


def count_draws(page) -> None:
    """Count, from now on, the page's animation frames that drew anything in WebGL: the
    frames the page actually renders (viser renders on demand, so a frame callback is
    not a drawn frame). Read with `frames_drawn`."""
    page.evaluate(_DRAW_COUNTER)


def frames_drawn(page) -> int:
    """Frames drawn since `count_draws` (0 before it)."""
    return int(page.evaluate("window.__spatialkeyDrawn || 0"))


def process_kind(pid: int) -> str:
    """A Chromium process's kind (``gpu-process``, ``renderer``, ...; ``browser`` for the
    main one): Chromium rewrites its command line as one space-separated string."""
    try:
        with open(f"/proc/{pid}/cmdline") as f:
            words = f.read().replace("\0", " ").split()
    except OSError:
        return "gone"
    return next((w[len("--type="):] for w in words if w.startswith("--type=")), "browser")


def dismiss_notices(page) -> None:
    """Close viser's notices (the software-WebGL one): they cover the scene."""
    with contextlib.suppress(Exception):
        page.add_style_tag(content=".mantine-Notification-root, .mantine-Notifications-root "
                                   "{display: none !important}")

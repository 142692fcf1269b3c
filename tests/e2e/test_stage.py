"""The stage end to end: the real commands with --view on the simulator, the page in a
real headless Chromium (the system's, driven by Playwright over DevTools).

Chromium missing: installed here when the tests run as root with apt (as CI's
`make test` does on a fresh machine), else these tests skip saying how to install it.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from driver.stage import browser
from driver.stage.scene import FIGURE_RGB, KEY_RGB
from tests.e2e.conftest import ROOT, figure_profile

KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"
# The first test may install Chromium first (a fresh CI machine): minutes, not seconds.
pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def chromium():
    """One headless Chromium for the module's tests; each test opens a new page on its own
    command's server (its own port), closed after it (`HeadlessBrowser.page`)."""
    if browser.find_chromium() is None and os.geteuid() == 0 and shutil.which("apt-get"):
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        subprocess.run(["apt-get", "update"], env=env, capture_output=True, timeout=600)
        subprocess.run(["apt-get", "install", "-y", "chromium"], env=env, capture_output=True,
                       timeout=1200)
    reason = browser.missing()
    if reason:
        pytest.skip(f"the stage's browser tests need a headless Chromium: {reason}")
    with browser.headless_browser() as running:
        yield running


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(args: list[str], **kwargs) -> tuple[subprocess.Popen, str]:
    """A spatialkey command in its own process; (process, the URL of its view: line)."""
    proc = subprocess.Popen([sys.executable, "-m", "driver.cli", *args], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **kwargs)
    seen = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        found = re.match(r"view: (http://\S+)", line.strip())  # (a moved port adds a note)
        if found:
            # The rest is read as it comes, so a chatty command never blocks on the pipe.
            proc.seen = seen
            proc.reader = threading.Thread(target=lambda: seen.extend(proc.stdout), daemon=True)
            proc.reader.start()
            return proc, found.group(1)
    proc.kill()
    raise AssertionError(f"no view: line from spatialkey {' '.join(args)}:\n{''.join(seen)}")


def _stop(proc: subprocess.Popen, wait_s: float = 0.0) -> str:
    """The command's output, once it ended (by itself within `wait_s`, else on Ctrl-C)."""
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(wait_s)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    proc.reader.join(10)
    return "".join(proc.seen)


def test_perform_with_view_draws_the_figure_and_the_keys(tmp_path, chromium):
    profile = figure_profile(tmp_path, stall_timeout_ms=5000)
    port = _free_port()
    proc, url = _start(["perform", str(profile.path), str(KEYS), "--sim", "--input", "figure8",
                        "--duration", "120", "--status", "off", f"--view={port}"])
    try:
        assert url == f"http://127.0.0.1:{port}"
        with chromium.page(url) as page:
            browser.dismiss_notices(page)
            pixels = browser.wait_for_colour(page, FIGURE_RGB, timeout_s=90)
            (tmp_path / "stage.png").write_bytes(page.screenshot())
            # The figure's links and the keys' markers are on the canvas...
            assert browser.colour_share(pixels, FIGURE_RGB) > 2e-4
            # The keys' markers arrive in their own scene messages, maybe a frame later.
            keys_pixels = browser.wait_for_colour(page, KEY_RGB, timeout_s=30, at_least=1e-5)
            assert browser.colour_share(keys_pixels, KEY_RGB) > 1e-5
            # ...and the panel shows the loop's numbers and every servo.
            text = browser.wait_for_text(page, "(target 100 Hz)")
            assert re.search(r"loop \d+\.\d Hz \(target 100 Hz\)", text)
            assert all(s.name in text for s in profile.servos)
            # The figure moves: the cursor's figure-eight turns the servos, so the
            # figure's pixels change between two looks (looked for until they do, where a
            # fixed 2 s wait was).
            def figure_mask(image):
                return np.all(np.abs(image.astype(int) - FIGURE_RGB) <= 40, axis=-1)

            first, deadline = figure_mask(pixels), time.monotonic() + 30
            while not (moved := np.any(first != figure_mask(browser.screenshot(page)))):
                assert time.monotonic() < deadline, "the figure did not move in 30 s"
                time.sleep(0.2)
            assert moved
    except BaseException as exc:
        exc.add_note(f"perform said:\n{_stop(proc)}")
        raise
    out = _stop(proc)
    assert "interrupt" in out, out


def test_teach_on_the_page_turns_the_simulated_servo(tmp_path, chromium):
    from driver.kinematics import joint_rotation
    from spatialkey import KeyframeSet
    from tests.e2e.conftest import hold_script

    profile = figure_profile(tmp_path, stall_timeout_ms=5000)
    keys = tmp_path / "taught.json"
    port = _free_port()
    proc, url = _start(["teach", str(profile.path), str(keys), "--sim", "--joints", "neck",
                        "--input", f"script:{hold_script(tmp_path, [0.5, 0.5, 0.5])}",
                        f"--view={port}"], stdin=subprocess.PIPE)
    try:
        with chromium.page(url, height=1000) as page:
            browser.dismiss_notices(page)
            browser.wait_for_colour(page, FIGURE_RGB, timeout_s=90)
            before = browser.screenshot(page)
            # The servo picker starts on neck_pan; its slider to the top of its range
            # (End), as a builder drags it: the simulated servo turns by hand to 90°.
            thumb = page.get_by_role("slider").first
            thumb.focus()
            thumb.press("End")
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                row = page.locator("tr", has_text="neck_pan").first.inner_text()
                if "+90.0" in row or "+89.9" in row:
                    break
                time.sleep(0.2)
            assert "+90.0" in row or "+89.9" in row, row  # read back from the servo
            after = browser.screenshot(page)
            assert not np.array_equal(before, after)  # the figure turned on the page
            # Capture the pose at the cursor from the page, as from the keyboard.
            page.get_by_role("button", name="capture at the cursor").dispatch_event("click")
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not keys.exists():
                time.sleep(0.2)
        proc.stdin.write("q\n")
        proc.stdin.flush()
    except BaseException as exc:
        exc.add_note(f"teach said:\n{_stop(proc)}")
        raise
    out = _stop(proc, wait_s=30)
    assert "captured key1" in out, out
    taught = KeyframeSet.load(keys)
    rotation = taught.get("key1").rotations[taught.joints.index("neck")]
    assert np.allclose(rotation, joint_rotation("zy", [90.0, 0.0]), atol=5e-3)


def test_play_with_view_stays_up_after_the_take_to_scrub_it(tmp_path, chromium):
    import urllib.request

    from driver.stage.scene import GHOST_RGB
    from tests.e2e.conftest import keyset
    from tests.e2e.test_record_play import _perform

    profile = figure_profile(tmp_path, stall_timeout_ms=5000)
    keys = keyset(profile)
    take = tmp_path / "take.jsonl"
    _perform(profile, tmp_path, [("keys", keys, "figure8")], take, duration_s=1.0)
    args = ["play", str(profile.path), str(tmp_path / "keys.json"), str(take), "--sim",
            "--status", "off"]
    # Off a terminal with nothing on standard input, the take ends the command. That run
    # and the one kept up below are independent: they run side by side.
    alone = subprocess.Popen([sys.executable, "-m", "driver.cli", *args,
                              f"--view={_free_port()}"], cwd=ROOT, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             stdin=subprocess.DEVNULL)
    try:
        proc, url = _start([*args, f"--view={_free_port()}"], stdin=subprocess.PIPE)
    except BaseException:
        alone.kill()
        alone.communicate()
        raise
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not any("stays up" in s for s in proc.seen):
            time.sleep(0.1)
        assert any(f"the stage stays up at {url}; q or Ctrl-C quits" in s for s in proc.seen)
        up_s = time.monotonic()
        assert proc.poll() is None  # the take is over; the page is still served
        with urllib.request.urlopen(url, timeout=30) as page:
            assert page.status == 200
        with chromium.page(url, height=1000) as page:
            browser.dismiss_notices(page)
            browser.wait_for_colour(page, FIGURE_RGB, timeout_s=90)
            assert "the stage stays up" in browser.wait_for_text(page, "the stage stays up")
            # Scrub to the take's start: the pose there is drawn as the ghost. The page is
            # looked at once it is still (two looks alike), where a fixed 1 s wait was.
            before, deadline = browser.screenshot(page), time.monotonic() + 10
            while time.monotonic() < deadline:
                time.sleep(0.25)
                if np.array_equal(before, settled := browser.screenshot(page)):
                    break
                before = settled
            timeline = page.get_by_role("slider").first
            timeline.focus()
            timeline.press("Home")
            after = browser.wait_for_colour(page, GHOST_RGB, timeout_s=30, at_least=1e-5)
            deadline = time.monotonic() + 30
            while np.array_equal(before, after) and time.monotonic() < deadline:
                time.sleep(0.5)
                after = browser.screenshot(page)
            assert not np.array_equal(before, after)  # the ghost moved to the scrubbed pose
            assert "time s" in browser.wait_for_text(page, "time s")
        # Still up a while after the take (at least the second the test used to wait).
        time.sleep(max(0.0, up_s + 1.0 - time.monotonic()))
        assert proc.poll() is None
        proc.stdin.write("q\n")
        proc.stdin.flush()
        assert proc.wait(30) == 0
        stdout, stderr = alone.communicate(timeout=180)
        assert alone.returncode == 0, stdout + stderr
        assert "the stage stays up" in stdout and "exit: " in stderr
    except BaseException as exc:
        exc.add_note(f"play said:\n{_stop(proc)}")
        if alone.poll() is None:
            alone.kill()
        with contextlib.suppress(Exception):
            said = alone.communicate(timeout=30)
            exc.add_note("the play off a terminal said:\n" + "".join(t or "" for t in said))
        raise
    out = _stop(proc)
    assert "exit: " in out, out

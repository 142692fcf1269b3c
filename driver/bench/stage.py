"""Bench section ``stage``: does the live loop notice the stage?

The shipped figure on the simulator, the shipped keys, a figure-eight cursor, at the
default 100 Hz and flat out (``--rate max``), the loop built as ``perform`` builds it
(same `LiveLoop` defaults, so the same thread priority) and the stage opened as
``perform --view`` opens it (`driver.stage.make_stage`). Three kinds of run, in one
simulator session: without the stage; with the stage watching (its process drawing
every state); with the stage and a headless Chromium on its page (Playwright over
DevTools on the system's Chromium) at the priority a user's browser has: not niced.
Each round runs every kind, and the order turns from round to round (A B C, B C A,
C A B), so a busy spell of the shared machine or a warming cache hits every kind.

Figures, the medians over the rounds: the loop's rate and tick p99 of each kind and
their ratios to the run without; the stage's frames a second (states it drew and sent);
the page's frames a second, counted as the animation frames in which the page drew
anything in WebGL (viser renders on demand: a frame callback is not a drawn frame),
and its updates a second (the lesser of the two: what a viewer sees change);
the CPU, in cores, of the stage's process, of the browser's processes, and of both;
the browser's CPU per drawn frame; and, after each browser run, the page at rest (the
figure holding still: viser then draws about once a second) with its CPU; and the
page's own weight: the browser's CPU per drawn frame for the scene as the stage draws
it against the same scene with viser's default lines and spheres, swept by a writer
with no loop (`_page_weight`). With no
GPU, Chromium draws WebGL on the CPU (SwiftShader), which a browser on a GPU does not.
Without Chromium or Playwright the browser runs are left out and ``browser`` says why.
"""

from __future__ import annotations

import contextlib
import os
import re
import statistics
import tempfile
import time
from importlib.resources import files
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from driver.profile import Profile

NAME = "stage"
TITLE = "Stage: the loop with --view (and a browser) vs without, same run (ratios)"
FIGURE = Path(__file__).resolve().parents[2] / "hw_profiles" / "dxl_figure.toml"
#: Quiet time before each run: the last run's browser winding down, a new stage's
#: process starting (imports, the first frames) are not what is measured.
SETTLE_S = 2.0
#: How long the page is watched at rest after a browser run.
IDLE_S = 2.0
#: The page's size (as in the figures docs/stage.md quotes from earlier sessions).
PAGE = (960, 540)


def _profile(folder: Path):
    from driver.profile import load_profile

    # A scheduling hiccup of the shared machine must not end a run: this measures timing.
    text = re.sub(r"stall_timeout_ms = \d+", "stall_timeout_ms = 5000", FIGURE.read_text())
    path = folder / "figure.toml"
    path.write_text(text)
    return load_profile(path)


def _run(profile: Profile, bus, keys, keys_path: str, rate_hz, duration_s: float, publisher):
    """One run as ``perform PROFILE KEYS --sim --input figure8 --status off`` makes it."""
    from driver.live import Layer, LiveLoop
    from driver.panel import StatusPanel
    from driver.session import open_input
    from driver.status import StatusView

    with open_input("figure8", profile, key_sets=[keys]) as source:
        loop = LiveLoop(profile, bus, [Layer("figure_keys", keys, keys_path, source, "figure8")],
                        rate_hz=rate_hz, duration_s=duration_s,
                        observers=[StatusPanel(StatusView("off"))]
                        + ([] if publisher is None else [publisher]))
        result = loop.run()
    return {"rate_hz": result.timing.rate_hz, "tick_p99_ms": result.timing.tick_p99_ms,
            "event": result.event, "message": result.message,
            "priority": getattr(result, "priority", "normal")}


def run(quick: bool = False) -> dict:
    from driver.session import connected_rig
    from driver.stage import browser, make_stage
    from driver.stage.process import LoopPublisher
    from spatialkey import KeyframeSet

    duration_s, rounds = (2.0, 1) if quick else (8.0, 3)
    keys_path = str(files("spatialkey") / "examples" / "figure_keys.json")
    keys = KeyframeSet.load(keys_path)
    no_browser = browser.missing()
    kinds = ["without", "stage"] + ([] if no_browser else ["browser"])
    out: dict = {"rounds": rounds, "duration_s": duration_s,
                 "browser": no_browser or "headless chromium (software WebGL), not niced, "
                                          f"{PAGE[0]} x {PAGE[1]}",
                 "load_avg_before": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp, \
            connected_rig(_profile(Path(tmp)), sim=True) as (profile, bus):
        for label, rate_hz in (("100hz", 100.0), ("max", None)):
            got: dict[str, list[dict]] = {k: [] for k in kinds}
            seen: dict[str, list[float]] = {}  # figure -> one value per run
            note = _noter(seen)
            for r in range(rounds):
                for kind in kinds[r % len(kinds):] + kinds[:r % len(kinds)]:
                    if kind == "without":
                        time.sleep(SETTLE_S)
                        got[kind].append(_run(profile, bus, keys, keys_path, rate_hz,
                                              duration_s, None))
                        continue
                    stage = make_stage(profile, [("figure_keys", keys_path)], mode="perform",
                                       rate_hz=rate_hz)
                    with stage, contextlib.ExitStack() as stack:
                        page = None
                        if kind == "browser":
                            page = stack.enter_context(browser.headless_page(
                                stage.url, width=PAGE[0], height=PAGE[1]))
                            browser.dismiss_notices(page)
                            browser.wait_for_colour(page, _figure_rgb(), timeout_s=60.0,
                                                    at_least=1e-5)
                            browser.count_draws(page)
                        time.sleep(SETTLE_S)
                        chromium = browser.group_pids(page.browser_pgid) if page else []
                        before = stage.stats()
                        drawn = browser.frames_drawn(page) if page else 0
                        started = time.monotonic()
                        cpu0 = browser.cpu_s([stage.pid]), browser.cpu_s(chromium)
                        got[kind].append(_run(profile, bus, keys, keys_path, rate_hz,
                                              duration_s, LoopPublisher(stage.slot, profile)))
                        wall_s = time.monotonic() - started
                        stage_cpu = (browser.cpu_s([stage.pid]) - cpu0[0]) / wall_s
                        note(f"{kind}_stage_fps",
                             (stage.stats()["frames"] - before["frames"]) / wall_s)
                        note(f"{kind}_stage_only_cpu", stage_cpu)
                        if page is None:
                            continue
                        browser_cpu = (browser.cpu_s(chromium) - cpu0[1]) / wall_s
                        page_fps = (browser.frames_drawn(page) - drawn) / wall_s
                        note("page_fps", page_fps)
                        note("browser_only_cpu", browser_cpu)
                        note("browser_cpu", stage_cpu + browser_cpu)
                        note("browser_ms_per_frame", 1e3 * browser_cpu / max(page_fps, 1e-9))
                        # The run is over and the figure holds still: the page at rest.
                        time.sleep(0.5)
                        drawn, idle0 = browser.frames_drawn(page), browser.cpu_s(chromium)
                        time.sleep(IDLE_S)
                        note("page_idle_fps", (browser.frames_drawn(page) - drawn) / IDLE_S)
                        note("browser_idle_cpu", (browser.cpu_s(chromium) - idle0) / IDLE_S)
            base = {m: statistics.median(r[m] for r in got["without"])
                    for m in ("rate_hz", "tick_p99_ms")}
            for kind in kinds:
                for m in ("rate_hz", "tick_p99_ms"):
                    value = statistics.median(r[m] for r in got[kind])
                    out[f"{label}_{kind}_{m}"] = value
                    if kind != "without":
                        out[f"{label}_{kind}_{m}_ratio"] = value / base[m] if base[m] else 0.0
            med = {name: statistics.median(values) for name, values in seen.items()}
            out[f"{label}_stage_fps"] = med.get("stage_stage_fps", 0.0)
            # CPU in cores: the stage's process alone ("stage"), the stage and the browser
            # ("browser", the name kept from before), the browser's processes alone.
            out[f"{label}_stage_cpu_share"] = med.get("stage_stage_only_cpu", 0.0)
            if "browser" in kinds:
                out[f"{label}_browser_stage_fps"] = med["browser_stage_fps"]
                for name in ("browser_cpu", "browser_only_cpu", "browser_idle_cpu"):
                    out[f"{label}_{name}_share"] = med[name]
                for name in ("page_fps", "page_idle_fps", "browser_ms_per_frame"):
                    out[f"{label}_{name}"] = med[name]
                # What the viewer sees change: new states sent, as far as the page drew them.
                out[f"{label}_page_updates_fps"] = min(med["browser_stage_fps"], med["page_fps"])
            out[f"{label}_stops"] = ",".join(sorted({r["event"] for k in kinds for r in got[k]}))
            out[f"{label}_faults"] = " | ".join(sorted({f"{k}: {r['message']}" for k in kinds
                                                       for r in got[k]
                                                       if r["event"] != "exit"}))
            out[f"{label}_stops_by_kind"] = "; ".join(
                f"{k}: {','.join(sorted({r['event'] for r in got[k]}))}" for k in kinds)
            out[f"{label}_priority"] = ",".join(sorted({r["priority"] for k in kinds
                                                        for r in got[k]}))
    if "browser" in kinds:
        out.update(_page_weight(rounds=1 if quick else 2))
    worst = "browser" if "browser" in kinds else "stage"
    out["ratio"] = out[f"100hz_{worst}_tick_p99_ms_ratio"]
    out["load_avg_after"] = os.getloadavg()[0]
    return out


def _page_weight(rounds: int, seconds: float = 4.0) -> dict:
    """The browser's CPU per drawn frame for the page as the stage draws it, against the
    same scene with viser's defaults (world-unit lines, full spheres with shadows), the
    figure swept by a writer in this process (no loop, no simulator): what the page's
    own weight costs a software rasteriser. Interleaved, medians over `rounds`."""
    import threading

    import numpy as np

    from driver.profile import load_profile
    from driver.stage import browser
    from driver.stage.process import StageProcess, publish_positions

    profile = load_profile(FIGURE)
    keys_path = str(files("spatialkey") / "examples" / "figure_keys.json")
    got: dict[str, list[float]] = {"light": [], "heavy": []}

    def sweep(stage, stop: threading.Event) -> None:
        t0, n = time.monotonic(), 0
        while not stop.is_set():
            t, n = time.monotonic() - t0, n + 1
            present = {s.name: s.angle_to_ticks((s.min_deg + s.max_deg) / 2 + 0.3 * (
                s.max_deg - s.min_deg) / 2 * np.sin(t + k)) for k, s in enumerate(profile.servos)}
            publish_positions(stage.slot, profile, present, t_s=t, ticks=n,
                              cursor=np.array([0.6 * np.sin(t), 0.4 * np.sin(2 * t), 0.0]))
            time.sleep(0.01)

    for r in range(rounds):
        for variant in (("light", "heavy") if r % 2 == 0 else ("heavy", "light")):
            stop = threading.Event()
            with StageProcess(profile, [("figure_keys", keys_path)], mode="perform",
                              rate_hz=100.0, light=variant == "light") as stage, \
                    browser.headless_page(stage.url, width=PAGE[0], height=PAGE[1]) as page:
                writer = threading.Thread(target=sweep, args=(stage, stop), daemon=True)
                writer.start()
                try:
                    browser.dismiss_notices(page)
                    browser.wait_for_colour(page, _figure_rgb(), timeout_s=60.0, at_least=1e-5)
                    browser.count_draws(page)
                    time.sleep(1.0)
                    chromium = browser.group_pids(page.browser_pgid)
                    drawn, cpu0 = browser.frames_drawn(page), browser.cpu_s(chromium)
                    time.sleep(seconds)
                    frames = browser.frames_drawn(page) - drawn
                    got[variant].append(1e3 * (browser.cpu_s(chromium) - cpu0)
                                        / max(frames, 1) if frames else float("nan"))
                finally:
                    stop.set()
                    writer.join(2.0)
    light, heavy = (statistics.median(got[v]) for v in ("light", "heavy"))
    return {"page_ms_per_frame": light, "page_ms_per_frame_viser_defaults": heavy,
            "page_weight_ratio": light / heavy if heavy else 0.0}


def _noter(seen: dict):
    def note(name: str, value: float) -> None:
        seen.setdefault(name, []).append(value)
    return note


def _figure_rgb():
    from driver.stage.scene import FIGURE_RGB

    return FIGURE_RGB


def headline(f: dict):
    import dataclasses

    from driver.bench import Headline, at_least, at_most, detail

    kind = "browser" if "100hz_browser_rate_hz" in f else "stage"
    who = "the stage and a browser" if kind == "browser" else "the stage (no browser)"
    goal = "watching never slows the loop"
    heads = [
        Headline(f"loop rate at 100 Hz with {who}", f[f"100hz_{kind}_rate_hz"], "Hz",
                 baseline=f["100hz_without_rate_hz"], baseline_name="without the stage",
                 ratio=f[f"100hz_{kind}_rate_hz_ratio"], ratio_name="× without",
                 goal=at_least(0.95, on="ratio", source=goal)),
        Headline(f"tick p99 at 100 Hz with {who}", f[f"100hz_{kind}_tick_p99_ms"], "ms",
                 baseline=f["100hz_without_tick_p99_ms"], baseline_name="without the stage",
                 ratio=f[f"100hz_{kind}_tick_p99_ms_ratio"], ratio_name="× without",
                 goal=at_most(1.05, on="ratio", source=goal)),
    ]
    if "100hz_page_fps" in f:
        heads.append(Headline(
            "the page's updates a second at 100 Hz (states sent, as far as the page drew them)",
            f.get("100hz_page_updates_fps", f["100hz_page_fps"]), "fps",
            goal=at_least(30.0, source="smooth to the eye")))
    rows = [
        detail("with the stage alone (no browser): rate × / tick p99 ×, 100 Hz; max",
               f"{f['100hz_stage_rate_hz_ratio']:.2f} / {f['100hz_stage_tick_p99_ms_ratio']:.2f}; "
               f"{f['max_stage_rate_hz_ratio']:.2f} / {f['max_stage_tick_p99_ms_ratio']:.2f}"),
        detail("--rate max with / without",
               f"{f[f'max_{kind}_rate_hz']:.0f} / {f['max_without_rate_hz']:.0f} Hz "
               f"(× {f[f'max_{kind}_rate_hz_ratio']:.2f}); tick p99 × "
               f"{f[f'max_{kind}_tick_p99_ms_ratio']:.2f}"),
        detail("the stage's frames a second, 100 Hz / max",
               f"{f['100hz_stage_fps']:.0f} / {f['max_stage_fps']:.0f}"),
        detail("CPU at 100 Hz, in cores: the stage alone", f"{f['100hz_stage_cpu_share']:.2f}"),
    ]
    if kind == "browser":
        rows += [
            detail("CPU at 100 Hz, in cores: the browser / the stage and the browser",
                   f"{f['100hz_browser_only_cpu_share']:.2f} / {f['100hz_browser_cpu_share']:.2f}"
                   f" ({f['100hz_browser_ms_per_frame']:.0f} ms of the browser's CPU a frame)"),
            detail("the page's weight: browser CPU per drawn frame, as drawn / with viser's "
                   "default lines and spheres (no loop)",
                   f"{f['page_ms_per_frame']:.0f} / {f['page_ms_per_frame_viser_defaults']:.0f}"
                   f" ms (× {f['page_weight_ratio']:.2f})"),
            detail("the page at rest (the figure still): frames drawn a second, browser CPU",
                   f"{f['100hz_page_idle_fps']:.1f} fps, {f['100hz_browser_idle_cpu_share']:.2f}"
                   " cores"),
            detail("the page's frames drawn a second, 100 Hz / max; states sent a second",
                   f"{f['100hz_page_fps']:.0f} / {f['max_page_fps']:.0f}; "
                   f"{f['100hz_browser_stage_fps']:.0f} / {f['max_browser_stage_fps']:.0f}"),
        ]
    rows += [
        detail("browser", str(f["browser"])),
        detail("the loop's priority", str(f.get("100hz_priority", "normal"))),
        detail("runs ended by", str(f.get("100hz_stops_by_kind", f["100hz_stops"]))),
        *([detail("why the others stopped (100 Hz)", f["100hz_faults"])]
          if f.get("100hz_faults") else []),
        detail("load average, before / after",
               f"{f['load_avg_before']:.1f} / {f['load_avg_after']:.1f}"),
    ]
    heads[-1] = dataclasses.replace(heads[-1], details=rows)
    return heads

"""`spatialkey bench` says what its figures mean: each section's headline (figure,
baseline, ratio, goal, verdict) first, a few details below, every figure in --json; a
section without a headline, or whose headline cannot be made, still prints all it has."""

from __future__ import annotations

import json
import math
import types

import pytest

from driver import bench
from driver.bench import Headline, at_least, at_most, detail, fmt
from driver.cli import main


def _section(name: str, figures: dict, headline=None):
    module = types.ModuleType(f"fake_{name}")
    module.NAME, module.TITLE = name, f"{name} title"
    module.run = lambda quick=False: dict(figures)
    if headline is not None:
        module.headline = headline
    return module


@pytest.fixture
def fake_sections(monkeypatch):
    found = {
        "fast": _section("fast", {"tick_us": 4.0, "base_us": 40.0, "ratio": 10.0,
                                  "other": 1.5},
                         lambda f: Headline("tick", f["tick_us"], "µs", baseline=f["base_us"],
                                            baseline_name="scipy", ratio=f["ratio"],
                                            ratio_name="× faster", goal=at_most(10.0),
                                            details=[detail("other thing", f["other"], "ms")])),
        "slow": _section("slow", {"rate": 50.0, "limit": 100.0, "ratio": 0.5},
                         lambda f: [Headline("rate", f["rate"], "Hz", ratio=f["ratio"],
                                             goal=at_least(0.9, on="ratio")),
                                    Headline("info only", 3.0)]),
        "plain": _section("plain", {"ratio": 0.25, "count": 3}),
        "broken": _section("broken", {"ratio": 1.0}, lambda f: Headline("x", f["renamed"])),
    }
    crashing = _section("crashing", {})

    def crash(quick=False):
        raise OSError("no such port /dev/ttyNONE")

    crashing.run = crash
    found["crashing"] = crashing
    monkeypatch.setattr(bench, "sections", lambda: found)
    return found


def test_verdicts_follow_the_goal_on_value_or_ratio():
    assert Headline("a", 9.0, goal=at_most(10.0)).verdict == "met"
    assert Headline("a", 11.0, goal=at_most(10.0)).verdict == "missed"
    assert Headline("a", 5.0, ratio=0.95, goal=at_least(0.9, on="ratio")).verdict == "met"
    assert Headline("a", 5.0, ratio=0.5, goal=at_least(0.9, on="ratio")).verdict == "missed"
    assert Headline("a", math.nan, goal=at_most(10.0)).verdict == "missed"
    assert Headline("a", 5.0, goal=at_least(1.0, on="ratio")).verdict == "missed"  # no ratio
    assert Headline("a", 5.0).verdict == "info"
    with pytest.raises(ValueError, match="use <= or >="):
        at_most(1.0, on="baseline")


def test_figures_are_shown_to_three_significant_figures_with_units():
    assert fmt(6.6312, "µs") == "6.63 µs"
    assert fmt(1408.4, "Hz") == "1,408 Hz"
    assert fmt(97.46, "×") == "97.5×"
    assert fmt(3) == "3" and fmt(None) == "—" and fmt(math.nan, "ms") == "nan ms"


def test_text_report_puts_headline_baseline_ratio_goal_and_verdict_first(fake_sections,
                                                                           capsys):
    assert main(["bench", "--only", "fast", "--only", "slow"]) == 0
    out = capsys.readouterr().out
    fast = out[out.index("fast: fast title"):out.index("slow: slow title")]
    assert fast.splitlines()[0].endswith("=> MET")
    assert "tick: 4 µs   [MET]" in fast
    assert "baseline 40 µs (scipy)" in fast and "ratio 10× faster" in fast
    assert "goal ≤ 10 µs" in fast and "other thing  1.5 ms" in fast
    assert "base_us" not in fast  # details are chosen, not every figure
    slow = out[out.index("slow: slow title"):]
    assert slow.splitlines()[0].endswith("=> MISSED")
    assert "rate: 50 Hz   [MISSED]" in slow and "goal ratio ≥ 0.9" in slow
    assert "info only: 3   [INFO]" in slow
    assert "2 section(s): 1 met, 1 missed" in out


def test_a_section_without_a_headline_or_with_a_broken_one_shows_all_its_figures(
        fake_sections, capsys):
    assert main(["bench", "--only", "plain", "--only", "broken"]) == 0
    out = capsys.readouterr().out
    assert "plain: plain title" in out and "no headline declared" in out
    assert "count" in out and "0.25" in out
    assert "broken: broken title" in out and "no headline (KeyError: 'renamed')" in out
    assert "2 section(s): 2 info" in out


def test_a_section_that_fails_is_reported_and_the_others_still_run(fake_sections, capsys):
    assert main(["bench", "--only", "crashing", "--only", "fast"]) == 1
    captured = capsys.readouterr()
    assert "crashing: crashing title   => FAILED" in captured.out
    assert "OSError: no such port /dev/ttyNONE" in captured.out
    assert "tick: 4 µs   [MET]" in captured.out
    assert "1 met, 1 failed" in captured.out and "crashing failed" in captured.err


def test_json_keeps_every_figure_and_adds_the_headlines(fake_sections, capsys):
    assert main(["bench", "--json", "--only", "fast", "--only", "slow", "--only", "plain",
                 "--only", "broken"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"fast", "slow", "plain", "broken"}
    fast = data["fast"]
    assert {k: fast[k] for k in ("tick_us", "base_us", "ratio", "other")} == {
        "tick_us": 4.0, "base_us": 40.0, "ratio": 10.0, "other": 1.5}
    (head,) = fast["headlines"]
    assert head == {"name": "tick", "value": 4.0, "unit": "µs", "baseline": 40.0,
                    "baseline_name": "scipy", "ratio": 10.0, "ratio_name": "× faster",
                    "goal": {"op": "<=", "limit": 10.0, "on": "value", "text": "≤ 10 µs",
                             "source": ""},
                    "verdict": "met"}
    assert fast["verdict"] == "met" and data["slow"]["verdict"] == "missed"
    assert [h["verdict"] for h in data["slow"]["headlines"]] == ["missed", "info"]
    assert data["plain"]["headlines"] == [] and data["plain"]["verdict"] == "info"
    assert data["broken"]["headlines"] == [] and data["broken"]["ratio"] == 1.0


CONVERTED = {"core", "sim", "packet", "tick", "buses", "input", "loop", "startup", "endings",
             "faults", "simcontrol", "stage", "scan", "protocols", "soak"}


def test_the_shipped_sections_declare_a_headline():
    # A section that lands later without one is still printed (see above); these have one.
    found = bench.sections()
    for name in CONVERTED:
        assert callable(getattr(found[name], "headline", None)), name


def _stage_figures(browser: bool) -> dict:
    """Figures shaped as `driver.bench.stage.run` returns them (running it takes minutes
    and a browser): 2 % slower with the stage, the page at 31 fps."""
    kinds = ["without", "stage"] + (["browser"] if browser else [])
    f = {"rounds": 1, "duration_s": 2.0, "load_avg_before": 1.0, "load_avg_after": 1.0,
         "browser": "headless chromium" if browser else "no chromium", "ratio": 1.0}
    for label in ("100hz", "max"):
        for kind in kinds:
            f[f"{label}_{kind}_rate_hz"] = 100.0 if kind == "without" else 98.0
            f[f"{label}_{kind}_tick_p99_ms"] = 1.0
            if kind != "without":
                f[f"{label}_{kind}_rate_hz_ratio"], f[f"{label}_{kind}_tick_p99_ms_ratio"] = 0.98, 1.0
                f[f"{label}_{kind}_cpu_share"] = 0.1
        f[f"{label}_stage_fps"] = 30.0
        f[f"{label}_stops"] = "exit"
        f[f"{label}_priority"] = "realtime"
        if browser:
            f[f"{label}_page_fps"] = 31.0
            f[f"{label}_page_idle_fps"] = 1.0
            f[f"{label}_page_updates_fps"] = 31.0
            f[f"{label}_browser_stage_fps"] = 30.0
            f[f"{label}_browser_ms_per_frame"] = 30.0
            f[f"{label}_browser_only_cpu_share"] = 0.9
            f[f"{label}_browser_idle_cpu_share"] = 0.05
    if browser:
        f.update(page_ms_per_frame=47.0, page_ms_per_frame_viser_defaults=59.0,
                 page_weight_ratio=0.8)
    return f


@pytest.mark.parametrize("browser", [True, False])
def test_stage_headlines_judge_the_loop_within_5_percent_and_the_page_at_30_fps(browser):
    from driver.bench import stage
    from tests.bench_headlines import assert_headlines

    heads = assert_headlines(stage, _stage_figures(browser))
    assert [h.verdict for h in heads] == ["met"] * (3 if browser else 2)
    assert heads[0].ratio == 0.98 and heads[0].goal.limit == 0.95
    assert ("a browser" in heads[0].name) == browser


def test_a_stop_signal_in_a_sections_live_loop_ends_the_bench_in_that_section(
        fake_sections, capsys):
    import signal

    from driver import signals

    ran = []

    def looping(quick=False):
        with signals.as_flag(signals.Flag()):  # as the live loop runs: a flag region
            signal.raise_signal(signal.SIGTERM)
        ran.append("the rest of the section")  # the loop ended; the section would go on
        return {"ratio": 1.0}

    fake_sections["looping"] = _section("looping", {})
    fake_sections["looping"].run = looping
    saved = {s: signal.getsignal(s) for s in signals.STOP_SIGNALS}
    try:
        code = main(["bench", "--only", "fast", "--only", "looping", "--only", "slow"])
    finally:  # `main` leaves stop signals ignored after one ended it: this is no process end
        for s, handler in saved.items():
            signal.signal(s, handler)
    out, err = capsys.readouterr()
    assert code == 143 and ran == []
    assert "fast: fast title" in out and "slow title" not in out
    assert err.strip().splitlines()[-1] == ("spatialkey bench: stopped (SIGTERM) after 1 "
                                            "section(s): fast")

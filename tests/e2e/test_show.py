"""`spatialkey show` on the simulator: a cue list run from GO presses (OSC from python-osc's
client, a MIDI note), its dry run, its refusals before anything moves, and the bumpless
ramp into each cue. The takes are recorded here, by `perform --sim`."""

from __future__ import annotations

import re
import shutil
import time
import wave
from pathlib import Path

import mido
import numpy as np
import pytest
from pythonosc.udp_client import SimpleUDPClient

from driver.live import Layer, LiveLoop
from driver.observers import LoopObserver, Stop
from driver.recorders import Recorder
from driver.safety import MAX_STEP_DT_S, Limits
from driver.session import open_input, recording_header
from driver.show import load_show
from driver.show.plan import plan_show, ramp_s
from driver.show.run import SETTLED_TICKS, ShowRunner, ShowSource, live_inputs, read_log
from spatialkey.performance import PerformanceWriter, read_performance
from tests.cli_run import Scripted, run_cli
from tests.driver.input.test_osc import free_port
from tests.e2e.conftest import figure_profile, fresh_sim, keyset, rig_bus

MIDI_TABLE = """
[input.midi]
x = "cc:1:7"
"note:10:36" = "go"
"note:10:37" = "estop"
"""

SHOW = """\
name = "window"
ramp_s = 3.0

[[figure]]
profile = "figure.toml"
keys = ["keys.json"]

[idle]
takes = ["idle.jsonl"]

[[cue]]
name = "hello"
takes = ["eight.jsonl"]

[[cue]]
name = "far"
takes = ["right.jsonl"]

[[cue]]
name = "bye"
takes = ["eight.jsonl"]
"""


@pytest.fixture(scope="session")
def takes(tmp_path_factory) -> Path:
    """A folder with the figure, its keys and three short takes: the figure-eight (1 s),
    the same as an idle take, and a hold at the keys' "right" pose (0.5 s). Recorded once
    for the modules that use it (they copy it, `show_file`: it is never changed)."""
    folder = tmp_path_factory.mktemp("show")
    profile = figure_profile(folder, extra=MIDI_TABLE)
    keyset(profile).save(folder / "keys.json")
    script = folder / "right.csv"
    script.write_text("t,x,y,z\n0,0.8,0,0\n0.5,0.8,0,0\n")
    for take, spec, extra in (("eight", "figure8", ["--duration", "1"]),
                              ("right", f"script:{script}", [])):
        ran = run_cli("perform", profile.path, folder / "keys.json", "--sim", "--input", spec,
                      *extra, "--record", folder / f"{take}.jsonl", "--status", "off",
                      "--priority", "normal")
        assert ran.returncode == 0, ran.stderr
    shutil.copy(folder / "eight.jsonl", folder / "idle.jsonl")
    return folder


def show_file(takes: Path, tmp_path: Path, text: str = SHOW) -> Path:
    for name in ("figure.toml", "keys.json", "eight.jsonl", "right.jsonl", "idle.jsonl"):
        shutil.copy(takes / name, tmp_path / name)
    path = tmp_path / "show.toml"
    path.write_text(text)
    return path


def events(log: Path) -> list[tuple[str, str]]:
    try:
        return [(line["event"], line["what"]) for line in read_log(log) if "event" in line]
    except (FileNotFoundError, ValueError):  # not there yet, or a line being written
        return []


def until(log: Path, event: tuple[str, str], after: int = 0, timeout_s: float = 60.0,
          exact: bool = True) -> int:
    """Wait for `event` in the show's log after its first `after` events (not `exact`:
    one whose text starts so); the index after it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for i, (e, what) in enumerate(events(log)[after:], start=after):
            if e == event[0] and (what == event[1] or (not exact and what.startswith(event[1]))):
                return i + 1
        time.sleep(0.02)
    raise AssertionError(f"no {event} after event {after} in {timeout_s} s: {events(log)}")


def test_a_three_cue_show_with_an_idle_loop_runs_from_osc_go_presses(takes, tmp_path):
    path = show_file(takes, tmp_path)
    log = tmp_path / "log.jsonl"
    port = free_port()
    client = SimpleUDPClient("127.0.0.1", port)
    with Scripted("show", path, "--sim", "--input", f"osc:{port}", "--record", log,
                  "--status", "off", "--priority", "normal") as run:
        seen = _idle_started(log, 0)
        for n, name in ((1, "hello"), (2, "far"), (3, "bye")):
            client.send_message("/spatialkey/action/go", [])
            label = f"cue {n} {name!r}"
            seen = until(log, ("go", label), seen)
            seen = until(log, ("end", label), seen)
            seen = _idle_started(log, seen)  # between cues, and after the last
        client.send_message("/spatialkey/action/go", [])  # no cue left: nothing moves
        seen = until(log, ("go", "no cue left to go"), seen)
        client.send_message("/spatialkey/action/back", [])  # the last cue again, on GO
        seen = until(log, ("back", "next: cue 3 'bye'"), seen)
        client.send_message("/spatialkey/action/go", [])
        seen = until(log, ("start", "cue 3 'bye' (ramp"), seen, exact=False)
        client.send_message("/spatialkey/action/stop", [])
        code = run.finish()
    assert code == 0, run.seen
    lines = read_log(log)
    assert lines[0]["format"] == "spatialkey.show-log/1"
    assert [c["name"] for c in lines[0]["cues"]] == ["hello", "far", "bye"]
    assert lines[-1]["stop"] == "exit"
    assert lines[-1]["message"] == "stop pressed during cue 3 'bye'"
    cue_events = [(e, w.split(" (")[0]) for e, w in events(log)
                  if w.startswith("cue ") or e == "ended"]
    expected = []
    for label in ("cue 1 'hello'", "cue 2 'far'", "cue 3 'bye'"):
        expected += [("go", label), ("ramp", label), ("start", label), ("end", label)]
    expected += [("go", "cue 3 'bye'"), ("ramp", "cue 3 'bye'"), ("start", "cue 3 'bye'"),
                 ("ended", "stop pressed during cue 3 'bye'")]
    assert [c for c in cue_events if c[0] != "back"] == expected
    times: dict = {}  # the first of each
    for line in lines[1:-1]:
        times.setdefault((line["event"], line["what"].split(" (")[0]), line["t"])
    for label, length_s in (("cue 1 'hello'", 1.0), ("cue 3 'bye'", 1.0), ("cue 2 'far'", 0.5)):
        # Each cue plays its whole take, on the loop's clock, after its ramp.
        played_s = times[("end", label)] - times[("start", label)]
        assert length_s - 0.05 <= played_s <= length_s + 1.0, (label, played_s)


def _idle_started(log: Path, after: int) -> int:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        got = events(log)
        for i, (event, what) in enumerate(got[after:], start=after):
            if event == "start" and what.startswith("the idle take"):
                return i + 1
        time.sleep(0.02)
    raise AssertionError(f"the idle take did not start after event {after}: {events(log)}")


def test_check_prints_the_cue_list_with_lengths_and_poses(takes, tmp_path):
    path = show_file(takes, tmp_path)
    ran = run_cli("show", path, "--check")  # the profile's port is no device here: not opened
    assert ran.returncode == 0, ran.stderr
    out = ran.stdout
    assert out.startswith(f"show 'window' ({path}): 3 cue(s), 1 figure(s), ramp_s 3")
    for n, name, length_s in ((1, "hello", 1.0), (2, "far", 0.5), (3, "bye", 1.0)):
        said = re.search(rf"^{n}\. {name!r}: (\d+\.\d\d) s, waits for GO, once$", out, re.M)
        assert said and abs(float(said.group(1)) - length_s) <= 0.05, out
    # The takes are recorded for 1 s on a busy machine: their lengths vary by a tick or two.
    idle = re.search(r"^\s*idle \[dxl_figure\] idle\.jsonl: (\d+\.\d\d) s, looped", out, re.M)
    assert idle and abs(float(idle.group(1)) - 1.0) <= 0.05, out
    far = out.split("2. 'far'")[1].split("3. 'bye'")[0]
    # The "right" key's pose, at the start and the end of the hold.
    for line in far.splitlines()[2:4]:
        assert "neck_pan=30.0" in line and "l_elbow=90.0" in line and "jaw=30.0" in line
    assert out.count("    start: ") == 4 and out.count("    end:   ") == 4
    assert "end [dxl_figure]: the idle take, until stopped" in out


@pytest.mark.parametrize(("edit", "said"), [
    (('name = "far"', 'name = "far"\nwiat = 2'),
     "show.toml, cue 2 'far', key 'wiat': unknown key 'wiat'; did you mean 'wait'?"),
    (('takes = ["right.jsonl"]', 'takes = ["gone.jsonl"]'),
     "show.toml, cue 2 'far', key 'takes': no such take: {tmp}/gone.jsonl"),
    (('takes = ["right.jsonl"]', 'takes = ["keys.json"]'), "show.toml, cue 2 'far', key 'takes': "),
])
def test_a_show_with_errors_is_refused_before_anything_moves(takes, tmp_path, edit, said):
    path = show_file(takes, tmp_path, SHOW.replace(*edit))
    log = tmp_path / "log.jsonl"
    ran = run_cli("show", path, "--sim", "--record", log, "--priority", "normal")
    assert ran.returncode == 1
    assert said.format(tmp=tmp_path.resolve()) in ran.stderr
    assert "Traceback" not in ran.stderr
    assert "starting the simulator" not in ran.stdout and not log.exists()


def test_a_cue_the_figure_cannot_reach_within_ramp_s_is_refused(takes, tmp_path):
    path = show_file(takes, tmp_path, SHOW.replace("ramp_s = 3.0", "ramp_s = 0.2"))
    for extra in (["--check"], ["--sim"]):
        ran = run_cli("show", path, *extra, "--priority", "normal")
        assert ran.returncode == 1 and "starting the simulator" not in ran.stdout
        assert "cue 2 'far', key 'takes': figure 'dxl_figure' needs " in ran.stderr
        assert "longer than the show's ramp_s 0.2" in ran.stderr
    # A short ramp_s: the ramp it refuses is said longer than it, never "0.0 s".
    ran = run_cli("show", show_file(takes, tmp_path, SHOW.replace("ramp_s = 3.0",
                                                                  "ramp_s = 0.001")), "--check")
    needs = re.search(r"needs ([\d.e-]+) s to ramp", ran.stderr)
    assert needs and float(needs.group(1)) > 0.001, ran.stderr
    plan = plan_show(load_show(show_file(takes, tmp_path)))
    into_far = {r.start: r.seconds for r in plan.ramps if r.into == "cue 2 'far'"}
    assert set(into_far) == {"the end of cue 1 'hello'", "any pose of the idle take"}
    assert 0.2 < max(into_far.values()) < 3.0


def tick_at(t: np.ndarray, t_s: float) -> int:
    """The recording's row of the tick at `t_s` (a runner's event time): the recording
    keeps its times to the microsecond."""
    return int(np.searchsorted(t, t_s - 5e-6))


def go_presses(path: Path, at_s) -> None:
    """A MIDI file pressing note 36 on channel 10 (bound to go) at each time of `at_s`."""
    midi = mido.MidiFile(ticks_per_beat=480)  # 120 bpm: 960 ticks a second
    track = mido.MidiTrack()
    midi.tracks.append(track)
    now = 0
    for t in at_s:
        track.append(mido.Message("note_on", channel=9, note=36, velocity=100,
                                  time=round(t * 960) - now))
        track.append(mido.Message("note_off", channel=9, note=36, time=48))
        now = round(t * 960) + 48
    midi.save(path)


def test_each_cue_starts_bumplessly_within_the_speed_limits(takes, tmp_path, shared_sim):
    """A MIDI note bound to go starts a cue far from where the figure is: the goals never
    move faster than the speed limit, and the take's clock starts once the figure is at
    its first pose."""
    text = SHOW.replace("[idle]\ntakes = [\"idle.jsonl\"]\n", "").replace(
        '[[cue]]\nname = "bye"\ntakes = ["eight.jsonl"]\n', "")
    path = show_file(takes, tmp_path, text)
    plan = plan_show(load_show(path))
    fig = plan.figures[0]
    profile = fig.profile
    go_presses(tmp_path / "go.mid", [0.3, 1.9])  # cue 1 is over by ~1.5 s
    record = tmp_path / "goals.jsonl"
    with fresh_sim(shared_sim, profile) as sim, rig_bus(profile, sim) as bus:
        control = open_input(f"midi-file:{tmp_path / 'go.mid'}", profile)
        runner = ShowRunner(plan)
        layers = [Layer("keys", fig.sets[0], fig.keys_paths[0],
                        ShowSource(runner, "dxl_figure", 0, [control]), "show")]
        panel = PanelLines(runner)
        loop = LiveLoop(profile, bus, layers, rate_hz=100.0, duration_s=6.0, priority="normal",
                        observers=[runner.observer("dxl_figure"), panel, Recorder(PerformanceWriter(
                            record, recording_header(profile, layers, 100.0)))])
        result = loop.run()
        control.close()
    assert result.event == "exit", result.message
    assert result.message == "the show ended: 2 cues played"
    perf = read_performance(record)
    keys = [f"body:{s.id}" for s in profile.servos]
    goals = perf.goal_ticks(keys)
    t = perf.times_s
    limits = Limits.from_profile(profile)
    # The first goal is where the servos were (the loop's bumpless start) ...
    first_present = np.array([perf.ticks[0].present[k] for k in keys])
    assert np.all(np.abs(goals[0] - first_present) <= limits.max_speed_ticks_per_s *
                  MAX_STEP_DT_S + 1)
    # ... and no tick, ramps and cue changes included, moves faster than the limit.
    step = np.abs(np.diff(goals, axis=0))
    allowed = limits.max_speed_ticks_per_s * np.minimum(np.diff(t), MAX_STEP_DT_S)[:, None] + 1
    assert np.all(step <= allowed)
    said = {(e, w.split(" (")[0]): ts for ts, e, w in runner.events}
    for number, label in ((1, "cue 1 'hello'"), (2, "cue 2 'far'")):
        track = fig.cues[number]
        row = tick_at(t, said[("start", label)])
        # The take's clock started with the figure at its first pose ...
        assert np.abs(goals[row] - track.ticks[0]).max() <= 2
        # ... after a ramp at the speed limit from where the GO found it.
        at_go = goals[tick_at(t, said[("ramp", label)])]
        needed_s, _ = ramp_s(fig, at_go, track.ticks[0])
        took_s = said[("start", label)] - said[("ramp", label)]
        assert needed_s * 0.8 - 0.02 <= took_s <= needed_s + 1.0, (label, needed_s, took_s)
    far_s = said[("start", "cue 2 'far'")] - said[("ramp", "cue 2 'far'")]
    assert far_s > 0.1  # the far pose is a real ramp, not a step
    assert ("ramp", "rest") in said and any(e == "rest" for e, _ in said)  # then it ended
    # The panel's line lists the cues, the current one and its time.
    lines = panel.lines
    assert "cues: 1 'hello' · 2 'far' · next GO: 1 'hello'" in lines
    assert "cues: >1 'hello' ramping · 2 'far' · next GO: 2 'far'" in lines
    playing = [float(m.group(1)) for line in lines
               if (m := re.search(r">1 'hello' (\d\.\d)/1\.0 s", line))]
    assert playing[0] <= 0.1 and max(playing) >= 0.9
    assert lines[-1] == "cues: 1 'hello' · 2 'far' · ended · no cue left"


class PanelLines(LoopObserver):
    """The show's panel line as the status panel shows it, each tick, in the slack."""

    every_tick = False

    def __init__(self, runner: ShowRunner):
        self.runner, self.lines = runner, []

    def on_tick(self, tick) -> None:
        line = self.runner.status_line()
        if not self.lines or self.lines[-1] != line:
            self.lines.append(line)


TWO = """\
[[figure]]
name = "left"
profile = "figure.toml"
keys = ["keys.json"]

[[figure]]
name = "right"
profile = "figure.toml"
keys = ["keys.json"]

[idle]
takes_by_figure = { left = ["idle.jsonl"] }

[[cue]]
name = "both"
takes_by_figure = { left = ["eight.jsonl"], right = ["right.jsonl"] }

[[cue]]
name = "solo"
takes_by_figure = { right = ["eight.jsonl"] }
"""


def test_two_figures_run_one_show_together_and_stop_together(takes, tmp_path):
    """Each figure on its own loop (and simulator), one cue list: a cue starts when both
    are at their first poses and ends when both takes have; an e-stop stops both."""
    path = show_file(takes, tmp_path, TWO)
    log = tmp_path / "log.jsonl"
    port = free_port()
    client = SimpleUDPClient("127.0.0.1", port)
    with Scripted("show", path, "--sim", "--input", f"osc:{port}", "--record", log,
                  "--status", "off", "--priority", "normal") as run:
        seen = _idle_started(log, 0)
        for label in ("cue 1 'both'", "cue 2 'solo'"):
            client.send_message("/spatialkey/action/go", [])
            seen = until(log, ("end", label), seen)
        client.send_message("/spatialkey/estop", [])
        code = run.finish()
    assert code == 1, run.seen
    lines = read_log(log)
    assert lines[0]["figures"] == ["left", "right"]
    stops = {line["figure"]: line for line in lines if "stop" in line}
    assert set(stops) == {"left", "right"}
    assert stops["left"]["stop"] == stops["right"]["stop"] == "estop"
    assert "e-stop pressed on show 'show' (OSC on udp" in stops["left"]["message"]
    assert "e-stop pressed on show 'show'" in stops["right"]["message"]
    assert "left: estop: " in run.seen and "right: estop: " in run.seen
    t = {(line["event"], line["what"].split(" (")[0]): line["t"] for line in lines
         if "event" in line}
    # Cue 1 lasts its longer take (left's figure-eight, 1 s), not right's 0.5 s hold.
    assert 0.95 <= t[("end", "cue 1 'both'")] - t[("start", "cue 1 'both'")] <= 2.0
    assert 0.95 <= t[("end", "cue 2 'solo'")] - t[("start", "cue 2 'solo'")] <= 2.0


LOOPS = """\
[[figure]]
profile = "figure.toml"
keys = ["keys.json"]

[[cue]]
name = "twice"
takes = ["right.jsonl"]
loop = 2

[[cue]]
name = "after"
takes = ["right.jsonl"]
wait = 0.3

[[cue]]
name = "forever"
takes = ["right.jsonl"]
wait = 0
loop = true
sound = "hello.wav"
"""


def test_timed_waits_loops_and_the_way_back_to_rest(takes, tmp_path):
    """A cue played twice, the next 0.3 s after it, the last looping until a GO on its
    sound's clock (a sound longer than its take: each play lasts the sound); then, with
    no idle take, back to rest and the run ends by itself."""
    path = show_file(takes, tmp_path, LOOPS)
    with wave.open(str(tmp_path / "hello.wav"), "wb") as sound:  # 0.8 s of silence
        sound.setnchannels(1)
        sound.setsampwidth(2)
        sound.setframerate(8000)
        sound.writeframes(b"\0\0" * 6400)
    log = tmp_path / "log.jsonl"
    port = free_port()
    client = SimpleUDPClient("127.0.0.1", port)
    with Scripted("show", path, "--sim", "--input", f"osc:{port}", "--record", log,
                  "--status", "off", "--priority", "normal") as run:
        seen = until(log, ("rest", "reached after"), 0, exact=False)  # before the first GO
        client.send_message("/spatialkey/action/go", [])
        seen = until(log, ("loop", "cue 3 'forever' play 3"), seen)
        client.send_message("/spatialkey/action/go", [])
        code = run.finish()
    assert code == 0, run.seen
    assert "Traceback" not in run.seen
    got = [(e, "reached after" if e == "rest" else w.split(" (")[0]) for e, w in events(log)]
    assert got[:3] == [("show", "3 cues"), ("ramp", "rest"), ("rest", "reached after")]
    last = len(got) - 1 - got[::-1].index(("ramp", "cue 3 'forever'"))
    if got[last + 1] == ("start", "cue 3 'forever'"):
        del got[last + 1]
    assert got[3:] == [
        ("go", "cue 1 'twice'"), ("ramp", "cue 1 'twice'"), ("start", "cue 1 'twice'"),
        ("loop", "cue 1 'twice' play 2"), ("ramp", "cue 1 'twice'"),
        ("start", "cue 1 'twice'"), ("end", "cue 1 'twice'"),
        ("wait", "cue 2 'after' in 0.3 s"), ("ramp", "cue 2 'after'"),
        ("start", "cue 2 'after'"), ("end", "cue 2 'after'"),
        ("wait", "cue 3 'forever' in 0 s"), ("ramp", "cue 3 'forever'"),
        ("start", "cue 3 'forever'"), ("loop", "cue 3 'forever' play 2"),
        ("ramp", "cue 3 'forever'"), ("start", "cue 3 'forever'"),
        ("loop", "cue 3 'forever' play 3"), ("ramp", "cue 3 'forever'"),
        # (its start, unless the GO came in the tick or two the ramp takes)
        ("go", "cue 3 'forever' stops looping"),
        ("end", "cue 3 'forever'"), ("ramp", "rest"), ("rest", "reached after"),
        ("ended", "the show ended: 3 cues played")]
    lines = read_log(log)
    t = {}
    for line in lines:
        if "event" in line:
            t.setdefault((line["event"], line["what"]), line["t"])
    waited_s = t[("ramp", "cue 2 'after'")] - t[("end", "cue 1 'twice'")]
    assert 0.29 <= waited_s <= 1.0
    starts = [line for line in lines if line.get("event") == "start"
              and line["what"].startswith("cue 3")]
    assert all(line["what"].endswith(", sound hello.wav)") for line in starts)
    # A play of cue 3 lasts its 0.8 s sound, not its 0.5 s take.
    played_s = t[("loop", "cue 3 'forever' play 2")] - starts[0]["t"]
    assert 0.79 <= played_s <= 1.8
    assert lines[-1]["stop"] == "exit" and lines[-1]["message"] == "the show ended: 3 cues played"


LIVE = """\
[[figure]]
profile = "figure.toml"
keys = ["keys.json"]

[[cue]]
name = "hello"
takes = ["right.jsonl"]

[[cue]]
name = "puppet"
live = { layer = "keys", input = "script:up.csv" }
"""


def test_a_cue_drives_a_layer_live_until_the_next_go(takes, tmp_path, shared_sim):
    """A cue with a live layer and no takes: the layer follows its input (a script
    holding the "up" key's cursor) from its GO to the next, within the speed limits;
    then, the last cue over, back to rest."""
    path = show_file(takes, tmp_path, LIVE)
    (tmp_path / "up.csv").write_text("t,x,y,z\n0,0,0.8,0\n")
    plan = plan_show(load_show(path))
    fig = plan.figures[0]
    profile = fig.profile
    go_presses(tmp_path / "go.mid", [0.3, 1.4, 2.5])  # cue 1 is over by ~1 s
    record = tmp_path / "goals.jsonl"
    with fresh_sim(shared_sim, profile) as sim, rig_bus(profile, sim) as bus:
        control = open_input(f"midi-file:{tmp_path / 'go.mid'}", profile)
        live = live_inputs(plan, lambda spec, f, i: open_input(spec, f.profile,
                                                               key_sets=[f.sets[i]]))
        runner = ShowRunner(plan)
        layers = [Layer("keys", fig.sets[0], fig.keys_paths[0], ShowSource(
            runner, "dxl_figure", 0, [control], None, live[("dxl_figure", 0)]), "show")]
        loop = LiveLoop(profile, bus, layers, rate_hz=100.0, duration_s=8.0, priority="normal",
                        observers=[runner.observer("dxl_figure"), Recorder(PerformanceWriter(
                            record, recording_header(profile, layers, 100.0)))])
        result = loop.run()
        control.close()
        for sources in live.values():
            for source in sources.values():
                source.close()
    assert result.event == "exit" and result.message == "the show ended: 2 cues played"
    said = {(e, w.split(":")[0]): ts for ts, e, w in runner.events}
    assert ("go", "cue 2 'puppet' ends") in said
    perf = read_performance(record)
    t = perf.times_s
    cursors = perf.cursor_path(0)
    begin, end = said[("live", "cue 2 'puppet'")], said[("go", "cue 2 'puppet' ends")]
    during = (t > begin + 0.05) & (t < end)
    assert during.sum() > 50 and np.allclose(cursors[during], [0.0, 0.8, 0.0])
    keys = [f"body:{s.id}" for s in profile.servos]
    goals = perf.goal_ticks(keys)
    row = tick_at(t, end) - 1
    angles = {s.name: s.ticks_to_angle(goals[row, i]) for i, s in enumerate(profile.servos)}
    # The "up" key's pose (tests.e2e.conftest.POSES), reached while the layer was live.
    assert abs(angles["neck_tilt"] - 20.0) < 1.0 and abs(angles["r_elbow"] - 45.0) < 1.0
    limits = Limits.from_profile(profile)
    allowed = limits.max_speed_ticks_per_s * np.minimum(np.diff(t), MAX_STEP_DT_S)[:, None] + 1
    assert np.all(np.abs(np.diff(goals, axis=0)) <= allowed)


def test_a_figure_that_stops_stops_the_others_as_a_fault(takes, tmp_path, shared_sim):
    """Another figure's loop stopping (here: told so at 1 s, as its loop's observer would
    be) ends this figure's loop as a fault naming it, under the profile's on_fault."""
    plan = plan_show(load_show(show_file(takes, tmp_path, TWO)))
    left = plan.figures[0]
    profile = left.profile
    runner = ShowRunner(plan)

    class OtherStops(LoopObserver):
        def on_tick(self, tick) -> None:
            if tick.t_s > 1.0 and not runner.abort:
                runner.stopped("right", Stop("fault", "bus 'body': the port vanished",
                                             1.0, None))

    with fresh_sim(shared_sim, profile) as sim, rig_bus(profile, sim) as bus:
        layers = [Layer("keys", left.sets[0], left.keys_paths[0],
                        ShowSource(runner, "left", 0), "show")]
        result = LiveLoop(profile, bus, layers, rate_hz=100.0, duration_s=10.0,
                          priority="normal", observers=[runner.observer("left"), OtherStops()]
                          ).run()
    assert result.event == "fault" and result.action == "hold"  # the profile's on_fault
    assert result.message.startswith(
        "figure 'right' stopped (fault): bus 'body': the port vanished")
    assert 1.0 < result.duration_s < 3.0


def test_space_on_the_terminal_is_go_and_s_stops_the_show(takes, tmp_path, shared_sim):
    """The show on a terminal (a pty, a real process on a simulator it did not start: the
    module's, fresh):
    its legend, space runs the next cue, the panel's line follows it, s stops."""
    from tests.e2e.test_endings import _under_terminal
    from tests.e2e.test_screens import Screen

    path = show_file(takes, tmp_path, SHOW.replace('[idle]\ntakes = ["idle.jsonl"]\n', ""))
    profile = figure_profile(tmp_path, extra=MIDI_TABLE)
    with fresh_sim(shared_sim, profile) as sim:
        figure_profile(tmp_path, extra=MIDI_TABLE, port=sim.port)  # show.toml's figure.toml
        cmd, master = _under_terminal("show", path, "--priority", "normal")
        screen = Screen(cmd, master)
        try:
            screen.wait("space GO · b back · s stop · e e-stop · q quit")
            screen.wait("next GO: 1 'hello'")
            screen.press(b" ", ">1 'hello'")
            screen.wait("next GO: 2 'far'")
            screen.press(b"s", "exit: stop pressed")
            code = cmd.finish()
        finally:
            cmd.kill()
    assert code == 0, cmd.stderr


def test_a_cue_started_part_way_in_ramps_to_the_pose_there(takes, tmp_path, shared_sim):
    """`ShowRunner.start_cue(index, now_s, from_s)` (a timecode chase's seek): the figure
    ramps to the take's pose `from_s` in, then plays the rest of it from there."""
    text = SHOW.replace('[idle]\ntakes = ["idle.jsonl"]\n', "").split('[[cue]]\nname = "far"')[0]
    plan = plan_show(load_show(show_file(takes, tmp_path, text)))  # one cue: its end ends
    fig = plan.figures[0]
    profile = fig.profile
    runner = ShowRunner(plan)
    record = tmp_path / "goals.jsonl"

    class Seek(LoopObserver):
        def on_tick(self, tick) -> None:
            if tick.t_s > 0.3 and runner.current is None and runner.next == 0:
                runner.start_cue(0, tick.now_s, from_s=0.6)

    with fresh_sim(shared_sim, profile) as sim, rig_bus(profile, sim) as bus:
        layers = [Layer("keys", fig.sets[0], fig.keys_paths[0],
                        ShowSource(runner, "dxl_figure", 0), "show")]
        LiveLoop(profile, bus, layers, rate_hz=100.0, duration_s=3.0, priority="normal",
                 observers=[runner.observer("dxl_figure"), Seek(), Recorder(
                     PerformanceWriter(record, recording_header(profile, layers, 100.0)))]
                 ).run()
    said = {(e, w.split(" (")[0]): ts for ts, e, w in runner.events}
    assert ("cue", "cue 1 'hello' at 0.60 s") in said
    track = fig.cues[1]
    perf = read_performance(record)
    t, goals = perf.times_s, perf.goal_ticks([f"body:{s.id}" for s in profile.servos])
    start = said[("start", "cue 1 'hello'")]
    at = int(np.searchsorted(track.t_s, 0.6))
    row = tick_at(t, start)
    # The goals had settled at the pose there (the offline track, speed-clamped, may lag
    # it by a tick or two) before the take's clock started.
    assert (goals[row - SETTLED_TICKS:row + 1] == goals[row]).all()
    assert np.abs(goals[row] - track.ticks[at]).max() <= 5
    played_s = said[("end", "cue 1 'hello'")] - start  # the rest of the take: 0.4 s
    assert track.duration_s - 0.6 - 0.02 <= played_s <= track.duration_s - 0.6 + 1.0


def test_a_one_cue_show_says_1_cue(takes, tmp_path):
    path = show_file(takes, tmp_path, 'ramp_s = 3.0\n[[figure]]\nprofile = "figure.toml"\n'
                     'keys = ["keys.json"]\n\n[[cue]]\ntakes = ["right.jsonl"]\nwait = 0\n')
    log = tmp_path / "log.jsonl"
    ran = run_cli("show", path, "--sim", "--record", log, "--status", "off",
                  "--priority", "normal")
    assert ran.returncode == 0, ran.stderr
    assert ("show", "1 cue") in events(log)
    assert read_log(log)[-1]["message"] == "the show ended: 1 cue played"

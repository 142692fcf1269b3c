"""Record → play, and layered performances, on the simulator.

The loop runs on a `SimClock` (time advances only as the loop sleeps), so ticks land at
exact times and two runs can be compared tick for tick; the bus, the SDK and the
simulated servos are real, and each run takes the module's simulator fresh (servos at
power-on: `fresh_sim`)."""

import dataclasses
import functools
import json
import re
from pathlib import Path

import numpy as np
import pytest

from driver.cli import main
from driver.input import open_source
from driver.live import Layer, LiveLoop, make_tick_math
from driver.play import (
    check_reach,
    export_csv,
    recorded_cursors,
    servo_tracks,
    tracking_errors_deg,
)
from driver.profile import load_profile
from driver.recorders import Recorder
from driver.session import input_config, open_input, playback_box, recording_header
from spatialkey import KeyframeSet
from spatialkey.performance import PerformanceError, PerformanceWriter, read_performance
from tests.cli_run import run_cli
from tests.e2e.conftest import (
    FIGURE,
    POSES,
    SimClock,
    figure_profile,
    fresh_sim,
    keyset,
    rig_bus,
    start_sim,
)


def fake_time(profile):
    """The profile with its tracking check out of the way: on a SimClock the loop's time
    runs ahead of the simulated servos' real time, so they lag goals that, in loop time,
    never move faster than the speed limit (no fault a real loop could meet)."""
    return dataclasses.replace(profile, safety=dataclasses.replace(
        profile.safety, tracking_error_deg=360.0))


def _perform(profile, tmp_path, layer_specs, record, duration_s=1.0, *, shared_sim=None):
    """layer_specs: [(name, KeyframeSet, input spec)]; returns (result, Performance). On
    `shared_sim` fresh (`fresh_sim`), else on a simulator of its own (other modules')."""
    profile = fake_time(profile)
    clock = SimClock(100.0)
    simulated = start_sim(profile) if shared_sim is None else fresh_sim(shared_sim, profile)
    with simulated as sim, rig_bus(profile, sim) as bus:
        layers = []
        for name, kset, spec in layer_specs:
            path = tmp_path / f"{name}.json"
            kset.save(path)
            source = (open_input(spec, profile, clock) if spec.startswith("recording:")
                      else open_source(spec, input_config(profile), clock))
            layers.append(Layer(name, kset, str(path), source, spec))
        loop = LiveLoop(profile, bus, layers, rate_hz=100.0, duration_s=duration_s,
                        feedback_every=5, clock=clock, sleep=clock.sleep,
                        observers=[Recorder(PerformanceWriter(
                            record, recording_header(profile, layers, 100.0)))])
        result = loop.run()
        for la in layers:
            la.source.close()
    return result, read_performance(record)


@pytest.fixture
def perform(shared_sim):
    """`_perform` on the module's simulator."""
    return functools.partial(_perform, shared_sim=shared_sim)


def test_playback_through_the_same_keys_reproduces_the_goals(tmp_path, perform):
    profile = figure_profile(tmp_path)
    keys = keyset(profile)
    _, first = perform(profile, tmp_path, [("keys", keys, "figure8")], tmp_path / "a.jsonl")
    _, again = perform(profile, tmp_path, [("keys", keys, f"recording:{first.path}")],
                       tmp_path / "b.jsonl")
    assert len(first.ticks) >= 99 and len(again.ticks) >= 99
    n = min(len(first.ticks), len(again.ticks))
    np.testing.assert_array_equal(first.goal_ticks()[:n], again.goal_ticks()[:n])
    np.testing.assert_allclose(first.cursor_path()[:n], again.cursor_path()[:n], atol=1e-9)
    assert any(tk.present for tk in again.ticks)


def test_playback_through_edited_keys_changes_only_what_was_edited(tmp_path, perform):
    profile = figure_profile(tmp_path)
    keys = keyset(profile)
    _, first = perform(profile, tmp_path, [("keys", keys, "figure8")], tmp_path / "a.jsonl")
    edited = dict(POSES)
    cursor, angles = edited["right"]
    edited["right"] = (cursor, {**angles, "jaw": 0.0})
    (t_same, same), (_t_new, new) = (
        servo_tracks(profile, [k], recorded_cursors([first.path], 1))
        for k in (keys, keyset(profile, poses=edited)))
    jaw = [s.name for s in profile.servos].index("jaw")
    assert np.allclose(np.delete(same, jaw, axis=1), np.delete(new, jaw, axis=1))
    assert np.max(np.abs(same[:, jaw] - new[:, jaw])) > 1.0
    csv_path = tmp_path / "tracks.csv"
    export_csv(csv_path, [s.name for s in profile.servos], t_same, same)
    rows = csv_path.read_text().splitlines()
    assert rows[0].startswith("t_s,neck_pan_deg,neck_tilt_deg,jaw_deg")
    assert len(rows) == len(first.ticks) + 1


def test_layered_second_pass_keeps_the_first_pass_and_adds_the_arms(tmp_path, perform):
    profile = figure_profile(tmp_path)
    head = keyset(profile, ["neck", "jaw"])
    arms = keyset(profile, ["l_shoulder", "l_elbow", "r_shoulder", "r_elbow"])
    head_servos = [i for i, s in enumerate(profile.servos) if s.name in
                   ("neck_pan", "neck_tilt", "jaw")]
    arm_servos = [i for i in range(len(profile.servos)) if i not in head_servos]
    _, head_pass = perform(profile, tmp_path, [("head", head, "figure8")],
                           tmp_path / "head.jsonl")
    # Pass 1 moved only the head: the arms held their power-on position.
    assert np.all(head_pass.goal_ticks()[:, arm_servos] == 2048)
    script = tmp_path / "arms.csv"
    script.write_text("t,x,y,z\n0,0.8,0,0\n1,0,0.8,0\n")
    _, both = perform(profile, tmp_path, [("head", head, f"recording:{head_pass.path}"),
                                          ("arms", arms, f"script:{script}")],
                      tmp_path / "both.jsonl")
    n = min(len(head_pass.ticks), len(both.ticks))
    np.testing.assert_array_equal(both.goal_ticks()[:n, head_servos],
                                  head_pass.goal_ticks()[:n, head_servos])
    assert np.any(both.goal_ticks()[:, arm_servos] != 2048)
    assert [la.name for la in both.header.layers] == ["head", "arms"]
    np.testing.assert_allclose(both.cursor_path(1)[-1], [0.0, 0.8, 0.0], atol=0.02)
    # The layered recording re-renders offline through both sets, layer by layer.
    _t_s, angles = servo_tracks(profile, [head, arms], recorded_cursors([both.path], 2))
    assert angles.shape == (len(both.ticks), len(profile.servos))


def test_play_command_exports_without_a_bus(tmp_path, perform):
    profile = figure_profile(tmp_path)
    keys = keyset(profile)
    _, first = perform(profile, tmp_path, [("keys", keys, "figure8")], tmp_path / "a.jsonl",
                       duration_s=0.3)
    out = run_cli("play", profile.path, tmp_path / "keys.json", first.path, "--no-drive",
                  "--export", tmp_path / "t.csv", "--speed", "2")
    assert out.returncode == 0, out.stderr
    rows = (tmp_path / "t.csv").read_text().splitlines()
    last_t = float(rows[-1].split(",")[0])
    assert abs(last_t - first.times_s[-1] / 2) < 1e-6
    bad = run_cli("play", profile.path, first.path, tmp_path / "keys.json")
    assert bad.returncode == 1 and "keyframe file(s) first" in bad.stderr


def test_play_export_writes_the_tracks_and_plays_only_when_asked(tmp_path, perform, capsys):
    # The Quick start's step: `play P keys take --sim --export tracks.csv` after a take.
    profile = figure_profile(tmp_path)
    keys = keyset(profile)
    _, take = perform(profile, tmp_path, [("keys", keys, "figure8")], tmp_path / "take.jsonl",
                      duration_s=0.3)
    keys_json, csv_path = str(tmp_path / "keys.json"), tmp_path / "tracks.csv"
    base = ["play", str(profile.path), keys_json, str(take.path), "--export", str(csv_path)]
    assert main([*base, "--sim"]) == 0
    captured = capsys.readouterr()
    rows = csv_path.read_text().splitlines()
    assert (f"wrote {csv_path}: {len(rows) - 1} rows, {len(profile.servos)} servos, "
            f"{take.times_s[-1]:.1f} s of take; not played (--and-play plays it on the figure "
            "too)") in captured.out
    # Nothing started: no simulator, no bus, no loop.
    assert "spatialkey play:" not in captured.out and "ticks in" not in captured.out
    assert ("spatialkey play: note: --sim is for playing the take, and --export alone only "
            "writes the tracks (add --and-play to play the take too)") in captured.err
    # Both, when asked: the tracks, then the take on the (simulated) figure.
    assert main([*base, "--force", "--sim", "--and-play", "--status", "plain"]) == 0
    out = capsys.readouterr().out
    assert out.index(f"wrote {csv_path}") < out.index("spatialkey play: starting the simulator")
    assert re.search(r"^exit: .* ticks in", out, re.M), out
    assert main(["play", str(profile.path), keys_json, str(take.path), "--and-play"]) == 1
    assert "--and-play is for --export" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["play", "--help"])
    helped = " ".join(capsys.readouterr().out.split())
    assert "With --export it only writes the tracks" in helped and "--and-play" in helped
    assert "--no-drive" not in helped  # the old spelling of --export alone: still taken


def test_feedback_groups_take_the_servos_in_turn(tmp_path, shared_sim):
    profile = figure_profile(tmp_path)
    keys = keyset(profile)
    keys.save(tmp_path / "keys.json")
    clock = SimClock(10.0)
    profile = fake_time(profile)
    with fresh_sim(shared_sim, profile) as sim, rig_bus(profile, sim) as bus, \
            open_source("figure8", input_config(profile), clock) as src:
        layers = [Layer("keys", keys, str(tmp_path / "keys.json"), src, "figure8")]
        loop = LiveLoop(profile, bus, layers, duration_s=0.1, feedback_every=1, feedback_group=4,
                        clock=clock, sleep=clock.sleep,
                        observers=[Recorder(PerformanceWriter(
                            tmp_path / "g.jsonl", recording_header(profile, layers, 100.0)))])
        assert loop.run().event == "exit"
    perf = read_performance(tmp_path / "g.jsonl")
    read = [sorted(tk.present) for tk in perf.ticks]
    assert [len(r) for r in read[:6]] == [4, 4, 1, 4, 4, 1]  # 9 servos in groups of 4
    assert read[0] == read[3] and set().union(*read[:3]) == set(perf.header.servos)
    _, errors = tracking_errors_deg(profile, perf)
    assert np.isnan(errors).any() and np.isfinite(np.nanmax(errors))


def test_play_warns_about_another_profile_swapped_layers_and_edited_keys_and_refuses_bad_speeds(
        tmp_path, perform, capsys):
    profile = figure_profile(tmp_path)
    head, arms = keyset(profile, ["neck", "jaw"]), keyset(profile, ["l_shoulder", "l_elbow"])
    _, both = perform(profile, tmp_path, [("head", head, "figure8"), ("arms", arms, "figure8")],
                      tmp_path / "both.jsonl", duration_s=0.2)
    head_json, arms_json, csv_path = (str(tmp_path / n) for n in ("head.json", "arms.json",
                                                                  "t.csv"))

    def play(*argv) -> tuple[int, str]:
        code = main(["play", *argv, "--no-drive", "--export", csv_path, "--force"])
        return code, capsys.readouterr().err

    code, err = play(str(profile.path), head_json, arms_json, str(both.path))
    assert code == 0 and err == ""  # the keys and the rig it was recorded with: nothing to say
    code, err = play(str(profile.path), arms_json, head_json, str(both.path))
    assert code == 0
    assert (f"warning: {arms_json} covers l_shoulder, l_elbow, but layer 'head' of {both.path} "
            "was recorded for neck, jaw") in err and "recorded layers' order" in err
    head.move("left", [-0.7, 0.1, 0.0]).save(head_json)
    other = tmp_path / "other.toml"
    other.write_text(profile.path.read_text().replace('name = "dxl_figure"', 'name = "twin"'))
    code, err = play(str(other), head_json, arms_json, str(both.path))
    assert code == 0
    assert (f"warning: {both.path} was recorded on profile 'dxl_figure', playing on 'twin'"
            in err)
    assert f"note: {head_json} differs from the keys layer 'head' of {both.path}" in err
    assert f"{arms_json} differs" not in err
    Path(csv_path).unlink()
    for speed in ("0", "-2", "nan", "inf"):
        code, err = play(str(profile.path), head_json, arms_json, str(both.path),
                         "--speed", speed)
        assert code == 1 and "--speed must be a positive number" in err, (speed, err)
    assert not Path(csv_path).exists()
    empty = tmp_path / "empty.jsonl"
    with PerformanceWriter(empty, both.header):
        pass  # the run died before its first tick
    code, err = play(str(profile.path), head_json, arms_json, str(empty))
    assert code == 1 and f"{empty}: the recording has no ticks to play" in err


def test_without_a_cursor_box_perform_and_play_keep_the_cursor_around_the_keys(tmp_path, capsys):
    text = FIGURE.read_text()
    start = text.index("[cursor]")
    no_box = tmp_path / "no_box.toml"
    no_box.write_text(text[:start] + text[text.index("[buses.body]", start):])
    profile = load_profile(no_box)
    assert profile.cursor_box is None
    wide = {name: ([2.5 * c for c in cursor], angles) for name, (cursor, angles) in POSES.items()}
    keyset(profile, poses=wide).save(tmp_path / "wide.json")
    script = tmp_path / "reach.csv"
    script.write_text("t,x,y,z\n0,0,0,0\n0.4,1.8,0,0\n")
    record = tmp_path / "reach.jsonl"
    assert main(["perform", str(no_box), str(tmp_path / "wide.json"), "--input", f"script:{script}",
                 "--record", str(record), "--duration", "0.8", "--status", "off", "--sim"]) == 0
    capsys.readouterr()
    perf = read_performance(record)
    # The keys reach x = ±2: the cursor is not cut off at the input's default ±1 box.
    assert perf.cursor_path(0)[:, 0].max() == pytest.approx(1.8)
    keys = KeyframeSet.load(tmp_path / "wide.json")
    recorded = recorded_cursors([record], 1)
    low, high = playback_box(profile, [keys], recorded)
    np.testing.assert_allclose([low[0], high[0]], [-2.4, 2.4])  # the keys' box, padded 10 %
    # Keys edited closer together since: playback still follows the path as recorded.
    low, high = playback_box(profile, [keyset(profile)], recorded)
    assert high[0] == pytest.approx(1.8) and low[0] == pytest.approx(-0.96)


def _edited(perf, out: Path, row: int, layer: int, cursor: str) -> Path:
    """`perf`'s file with layer `layer`'s cursor on tick `row` replaced by `cursor` (JSON
    text: NaN is what Python's json writes for a NaN), as an edit by hand would leave it."""
    lines = Path(perf.path).read_text().splitlines()
    tick = json.loads(lines[row + 1])
    tick["layer_cursors"][layer] = "CURSOR"
    if layer == 0:
        tick["cursor"] = "CURSOR"
    lines[row + 1] = json.dumps(tick).replace('"CURSOR"', cursor)
    out.write_text("\n".join(lines) + "\n")
    return out


def test_play_refuses_a_cursor_the_keys_cannot_pose_before_anything_moves(tmp_path, perform,
                                                                          capsys):
    # No [cursor] box: playback's box takes in the whole recorded path, so an edited cursor
    # reaches the rig as it is, and used to stop the run there, the figure part way through.
    boxed = figure_profile(tmp_path)
    path = tmp_path / "nobox.toml"
    path.write_text(re.sub(r"\[cursor\]\nbox_min = .*\nbox_max = .*\n", "",
                           boxed.path.read_text()))
    profile = load_profile(path)
    assert profile.cursor_box is None and boxed.cursor_box is not None
    head, arms = keyset(profile, ["neck", "jaw"]), keyset(profile, ["l_shoulder", "l_elbow"])
    _, both = perform(profile, tmp_path, [("head", head, "figure8"), ("arms", arms, "figure8")],
                      tmp_path / "both.jsonl", duration_s=0.3)
    head_json, arms_json = str(tmp_path / "head.json"), str(tmp_path / "arms.json")
    far = _edited(both, tmp_path / "far.jsonl", 10, 1, "[0.0, -1e200, 0.0]")
    nan = _edited(both, tmp_path / "nan.jsonl", 3, 0, "[NaN, 0.0, 0.0]")
    t_far = both.ticks[10].t
    for recording, expected in (
            (far, f"{far}, line 12 (t = {t_far:.3f} s, layer 'arms'): its cursor [0.0, -1e+200, "
                  f"0.0] is more than 1e+06 times the layout's size ("),
            (far, f"from the keys of {arms_json}, too far out for them to pose: playing would "
                  "stop at that tick, part way through the take. Nothing was played; correct "
                  "that line's cursor (was the recording edited?), or give the profile "
                  f"({path}) a [cursor] box around the keys"),
            # A cursor no run records is refused as the file is read, as other bad values.
            (nan, f"{nan}, line 5: the tick's 'cursor' must be finite numbers, got [nan, 0.0, "
                  "0.0]; correct that line (was the recording edited?), or cut the file just "
                  "before it")):
        code = main(["play", str(path), head_json, arms_json, str(recording), "--sim",
                     "--status", "plain"])
        out, err = capsys.readouterr()
        assert code == 1
        assert err.startswith("spatialkey play: error: ") and expected in err, err
        # Refused before the simulator started: no bus opened, nothing moved.
        assert "starting the simulator" not in out and "connecting to" not in out, out
    # With the profile's [cursor] box the playback keeps the far cursor inside it: it plays.
    check_reach(make_tick_math(boxed, [head, arms], [head_json, arms_json]), [head_json, arms_json],
                recorded_cursors([far], 2))
    with pytest.raises(PerformanceError, match=r"line 5: the tick's 'cursor' must be finite"):
        recorded_cursors([nan], 2)


def test_export_renders_what_play_sends_for_a_cursor_outside_the_box(tmp_path, capsys,
                                                                     monkeypatch):
    # A recording whose cursor lies outside the profile's [cursor] box (the box changed
    # since, or the file was edited): the live `play --sim` keeps it inside the box, and
    # `--export` must render those goals, not the ones the unclamped cursor would give.
    import driver.live

    profile = figure_profile(tmp_path)
    keys = keyset(profile)
    keys_json = tmp_path / "keys.json"
    keys.save(keys_json)
    low, high = (np.asarray(b) for b in profile.cursor_box)
    holds = [(np.array([2.5, -0.4, 0.3]), 0.0), (np.array([-0.3, 3.0, -1.8]), 1.0)]
    for cursor, _ in holds:
        assert np.any(cursor < low) or np.any(cursor > high)
    servos = [f"{s.bus}:{s.id}" for s in profile.servos]
    take = tmp_path / "outside.jsonl"
    with PerformanceWriter(take, recording_header(profile, [Layer(
            "keys", keys, str(keys_json), None, "figure8")], 100.0)) as w:
        for k in range(200):
            cursor = holds[0][0] if k < 100 else holds[1][0]
            w.write_tick(k / 100, [cursor], [0], dict.fromkeys(servos, 2048))
        w.close("exit", "ran its 1.99 s", t_s=1.99)

    played = tmp_path / "played.jsonl"

    class RecordedLoop(driver.live.LiveLoop):
        """The command's own loop, with its goals written down as they go out."""

        def __init__(self, profile, bus, layers, **kwargs):
            recorder = Recorder(PerformanceWriter(
                played, recording_header(profile, layers, kwargs.get("rate_hz"))))
            observers = [recorder, *kwargs.pop("observers", ())]
            super().__init__(profile, bus, layers, observers=observers, **kwargs)

    monkeypatch.setattr(driver.live, "LiveLoop", RecordedLoop)
    csv_path = tmp_path / "tracks.csv"
    code = main(["play", str(profile.path), str(keys_json), str(take), "--sim",
                 "--export", str(csv_path), "--and-play", "--status", "off"])
    assert code == 0, capsys.readouterr().err
    live = read_performance(played)
    rig = make_tick_math(profile, [keys], [str(keys_json)])
    t_s, angles = servo_tracks(profile, [keys], recorded_cursors([take], 1))
    exported = np.floor(rig.angles_to_ticks(angles) + 0.5).astype(int)
    # The CSV is those tracks (to its 4 decimals).
    rows = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    np.testing.assert_allclose(rows[:, 1:], angles, atol=6e-5)
    # Late in each hold both have ramped in (the live one from the power-on pose): the
    # same goal ticks, tick for tick.
    for _, start_s in holds:
        window = (start_s + 0.7, start_s + 0.98)
        expected = exported[(t_s >= window[0]) & (t_s <= window[1])]
        assert len(expected) and np.all(expected == expected[0])
        got = live.goal_ticks()[(live.times_s >= window[0]) & (live.times_s <= window[1])]
        assert len(got) >= 5, live.times_s  # a busy machine may skip ticks, not all of them
        np.testing.assert_array_equal(got, np.broadcast_to(expected[0], got.shape))

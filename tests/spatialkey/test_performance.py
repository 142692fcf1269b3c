import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from spatialkey.performance import (
    FORMAT,
    PerformanceError,
    PerformanceWriter,
    RecordedLayer,
    TruncatedRecordingWarning,
    combined_sha256,
    file_sha256,
    new_header,
    read_performance,
    servo_key,
    write_performance,
)


def _header(n_layers=1):
    layers = [RecordedLayer(name=f"layer{i}", keys=f"keys{i}.json", keys_sha256=f"{i:064x}",
                    joints=(f"joint{i}",), input="figure8") for i in range(n_layers)]
    return new_header(profile="rig", rate_hz=100.0, servos=["body:1", "body:2"], layers=layers,
                      version="0.1.0")


def _write(path, n_ticks=5, n_layers=1, stop="duration"):
    with PerformanceWriter(path, _header(n_layers)) as w:
        for i in range(n_ticks):
            cursors = [[0.1 * i + j, -0.2 * i, 0.5] for j in range(n_layers)]
            w.write_tick(0.01 * i, cursors, [i % 2] * n_layers,
                         {"body:1": 2000 + i, "body:2": 1000 - i},
                         present={"body:1": 1990 + i, "body:2": 1010 - i} if i % 2 else None)
        w.close(stop, "ran its duration", t_s=0.01 * n_ticks)


def test_round_trip_keeps_every_field(tmp_path):
    path = tmp_path / "p.jsonl"
    _write(path)
    perf = read_performance(path)
    assert perf.header.profile == "rig" and perf.header.rate_hz == 100.0
    assert perf.header.servos == ("body:1", "body:2")
    assert perf.header.layers[0].joints == ("joint0",)
    assert perf.header.started_at.endswith("Z")
    assert len(perf.ticks) == 5 and not perf.truncated
    assert perf.stop["stop"] == "duration"
    np.testing.assert_allclose(perf.times_s, 0.01 * np.arange(5))
    np.testing.assert_allclose(perf.cursor_path()[:, 0], 0.1 * np.arange(5))
    np.testing.assert_array_equal(perf.goal_ticks()[:, 0], 2000 + np.arange(5))
    assert perf.ticks[0].present is None and perf.ticks[1].present == {"body:1": 1991,
                                                                       "body:2": 1009}
    assert perf.ticks[3].buttons == (1,)


def test_header_line_is_the_documented_schema(tmp_path):
    path = tmp_path / "p.jsonl"
    _write(path, n_ticks=1)
    head, tick = (json.loads(s) for s in path.read_text().splitlines()[:2])
    assert head["format"] == FORMAT
    assert {"profile", "keys_sha256", "rate_hz", "servos", "layers", "started_at",
            "version"} <= head.keys()
    assert head["keys_sha256"] == f"{0:064x}"
    assert set(tick) == {"t", "cursor", "buttons", "goals"}


def test_layered_recording_has_one_cursor_per_layer(tmp_path):
    path = tmp_path / "p.jsonl"
    _write(path, n_layers=2)
    perf = read_performance(path)
    assert perf.ticks[2].cursors.shape == (2, 3)
    np.testing.assert_allclose(perf.cursor_path(1)[:, 0], 0.1 * np.arange(5) + 1)
    np.testing.assert_allclose(perf.ticks[2].cursor, perf.ticks[2].cursors[0])
    assert perf.header.keys_sha256 == combined_sha256([f"{0:064x}", f"{1:064x}"])


def test_a_recording_made_offline_is_written_whole_and_reads_as_a_run_s(tmp_path):
    path, live = tmp_path / "offline.jsonl", tmp_path / "live.jsonl"
    header = _header(n_layers=2)
    t = 0.01 * np.arange(4)
    cursors = np.stack([[[0.1 * i, 0.0, 0.0], [0.0, 0.2 * i, 0.0]] for i in range(4)])
    goals = np.array([[2000 + i, 1000 - i] for i in range(4)])
    write_performance(path, header, t, cursors, goals, message="the voice ended")
    with PerformanceWriter(live, header) as w:
        for i in range(4):
            w.write_tick(t[i], cursors[i], [0, 0], {"body:1": 2000 + i, "body:2": 1000 - i})
        w.close("exit", "the voice ended", t_s=t[-1])
    assert path.read_text() == live.read_text()  # the same lines as a run's recorder writes
    perf = read_performance(path)
    np.testing.assert_array_equal(perf.goal_ticks(), goals)
    np.testing.assert_allclose(perf.cursor_path(1), cursors[:, 1])
    assert perf.stop == {"t": 0.03, "stop": "exit", "message": "the voice ended"}
    before = path.read_text()
    with pytest.raises(FileExistsError):
        write_performance(path, header, t[:1], cursors[:1], goals[:1], replace=False)
    with pytest.raises(ValueError, match="expected cursors"):
        write_performance(path, header, t, cursors[:, :1], goals)
    assert path.read_text() == before and sorted(p.name for p in tmp_path.iterdir()) == [
        "live.jsonl", "offline.jsonl"]  # no temp file left


def test_every_tick_is_on_disk_before_close(tmp_path):
    # A killed recorder must leave all its ticks readable: kill -9 a child mid-run.
    path = tmp_path / "p.jsonl"
    script = textwrap.dedent(f"""
        import os, signal
        from spatialkey.performance import PerformanceWriter, RecordedLayer, new_header
        h = new_header(profile="rig", rate_hz=None, servos=["b:1"],
                       layers=[RecordedLayer("l", "k.json", "0" * 64, ("j",), "figure8")])
        w = PerformanceWriter({str(path)!r}, h)
        for i in range(7):
            w.write_tick(i * 0.01, [[0, 0, i]], [0], {{"b:1": i}})
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    subprocess.run([sys.executable, "-c", script], check=False)
    perf = read_performance(path)
    assert [tk.goals["b:1"] for tk in perf.ticks] == list(range(7))
    assert perf.stop is None and perf.header.rate_hz is None


def test_truncated_last_line_is_tolerated_with_a_warning(tmp_path):
    path = tmp_path / "p.jsonl"
    _write(path, stop=None)
    text = path.read_text()
    path.write_text(text[: len(text) - 9])
    with pytest.warns(TruncatedRecordingWarning, match=r"p\.jsonl, line 6: the last line"):
        perf = read_performance(path)
    assert perf.truncated and len(perf.ticks) == 4


def test_malformed_middle_line_names_file_and_line(tmp_path):
    path = tmp_path / "p.jsonl"
    _write(path)
    lines = path.read_text().splitlines(keepends=True)
    lines[2] = lines[2][:10] + "\n"
    path.write_text("".join(lines))
    with pytest.raises(PerformanceError, match=r"p\.jsonl, line 3: not valid JSON"):
        read_performance(path)


MEND = r"; correct that line \(was the recording edited\?\), or cut the file just before it"


@pytest.mark.parametrize(("edit", "message"), [
    (lambda t: t.pop("goals"), r"line 2: the tick has no 'goals'"),
    (lambda t: t.update(cursor=[0, 1]), r"line 2: the tick's 'cursor' must be a list of 3"),
    (lambda t: t.update(goals={"body:1": 1.5}), r"line 2: the tick's 'goals' must map"),
    (lambda t: t.update(buttons="x"), r"line 2: the tick key 'buttons' must be an integer"),
    # Values an edit can give that JSON parses (Infinity, NaN) or that no run records.
    (lambda t: t.update(t=float("inf")), r"line 2: the tick's 't' is inf s: a recording's "
                                         r"times are seconds since its start, from 0 to 86400 "
                                         r"\(a day\)" + MEND),
    (lambda t: t.update(t=float("nan")), r"line 2: the tick's 't' is nan s"),
    (lambda t: t.update(t=1e9), r"line 2: the tick's 't' is 1000000000.0 s"),
    (lambda t: t.update(t=-1), r"line 2: the tick's 't' is -1 s"),
    (lambda t: t.update(t="0.5"), r"line 2: the tick key 't' must be a number"),
    (lambda t: t.update(cursor=[0, float("nan"), 0]),
     r"line 2: the tick's 'cursor' must be finite numbers, got \[0, nan, 0\]" + MEND),
    (lambda t: t.update(buttons=-1), r"line 2: the tick's 'buttons' must be a button bitmask "
                                     r"\(an integer >= 0\), got -1" + MEND),
    (lambda t: t["goals"].pop("body:2"), r"line 2: the tick's 'goals' has no 'body:2', one of "
                                         r"the header's servos"),
])
def test_bad_tick_fields_are_clear_errors(tmp_path, edit, message):
    path = tmp_path / "p.jsonl"
    _write(path)
    lines = path.read_text().splitlines()
    tick = json.loads(lines[1])
    edit(tick)
    lines[1] = json.dumps(tick)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PerformanceError, match=message):
        read_performance(path)


def test_time_going_backwards_names_the_line(tmp_path):
    path = tmp_path / "p.jsonl"
    _write(path)
    lines = path.read_text().splitlines()
    tick = json.loads(lines[3])  # t = 0.02, after 0.01
    tick["t"] = 0.005
    lines[3] = json.dumps(tick)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PerformanceError, match=r"line 4: the tick's 't' goes backwards "
                                               r"\(0.005 s after 0.01 s\)" + MEND):
        read_performance(path)


def test_bad_layer_buttons_and_stop_time_and_rate_are_clear_errors(tmp_path):
    path = tmp_path / "p.jsonl"
    _write(path, n_layers=2)
    lines = path.read_text().splitlines()

    def edited(index, edit):
        doc = json.loads(lines[index])
        edit(doc)
        path.write_text("\n".join([*lines[:index], json.dumps(doc), *lines[index + 1:]]) + "\n")
        return path

    for value in ("1", None, 1.5, True):
        with pytest.raises(PerformanceError, match=r"line 2: the tick's 'layer_buttons\[1\]' "
                                                   r"must be a button bitmask"):
            read_performance(edited(1, lambda t, v=value: t.update(layer_buttons=[0, v])))
    with pytest.raises(PerformanceError, match=r"line 2: the tick's 'layer_cursors\[0\]' must "
                                               r"be finite numbers"):
        read_performance(edited(1, lambda t: t.update(layer_cursors=[[float("inf"), 0, 0],
                                                                      [0, 0, 0]])))
    with pytest.raises(PerformanceError, match=r"line 7: the stop line's 't' is inf s"):
        read_performance(edited(6, lambda t: t.update(t=float("inf"))))
    for rate in (0, -100, float("inf"), float("nan")):
        with pytest.raises(PerformanceError, match=r"line 1: the header key 'rate_hz' must be a "
                                                   r"positive number of Hz, or null"):
            read_performance(edited(0, lambda h, r=rate: h.update(rate_hz=r)))


def test_a_writer_that_may_not_replace_leaves_an_existing_file(tmp_path):
    path = tmp_path / "p.jsonl"
    path.write_text("keep me\n")
    with pytest.raises(FileExistsError, match=r"p.jsonl exists; record to a new file, or give "
                                              r"--force to replace it"):
        PerformanceWriter(path, _header(), replace=False)
    assert path.read_text() == "keep me\n"
    with PerformanceWriter(tmp_path / "new.jsonl", _header(), replace=False) as w:
        w.write_tick(0.0, [[0, 0, 0]], [0], {"body:1": 1, "body:2": 2})
    assert len(read_performance(tmp_path / "new.jsonl").ticks) == 1


def test_wrong_format_and_missing_file_and_empty(tmp_path):
    path = tmp_path / "p.jsonl"
    path.write_text(json.dumps({"format": "spatialkey.keyframes/1"}) + "\n")
    with pytest.raises(PerformanceError, match=r"line 1: format is 'spatialkey.keyframes/1'"):
        read_performance(path)
    with pytest.raises(PerformanceError, match="no such recording"):
        read_performance(tmp_path / "missing.jsonl")
    (tmp_path / "e.jsonl").write_text("")
    with pytest.raises(PerformanceError, match="empty"):
        read_performance(tmp_path / "e.jsonl")


def test_line_after_stop_is_an_error(tmp_path):
    path = tmp_path / "p.jsonl"
    _write(path)
    lines = path.read_text().splitlines()
    path.write_text("\n".join([*lines, lines[1]]) + "\n")
    with pytest.raises(PerformanceError, match="line 8: a line after the stop line"):
        read_performance(path)


def test_layer_count_is_checked_on_write_and_read(tmp_path):
    path = tmp_path / "p.jsonl"
    with PerformanceWriter(path, _header(2)) as w, pytest.raises(ValueError, match="one per layer"):
        w.write_tick(0.0, [[0, 0, 0]], [0], {})
    _write(path, n_layers=2)
    lines = path.read_text().splitlines()
    tick = json.loads(lines[1])
    tick["layer_cursors"] = tick["layer_cursors"][:1]
    lines[1] = json.dumps(tick)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PerformanceError, match="line 2: 'layer_cursors'/'layer_buttons' need 2"):
        read_performance(path)


def test_helpers(tmp_path):
    assert servo_key("body", 7) == "body:7"
    f = tmp_path / "k.json"
    f.write_bytes(b"abc")
    assert file_sha256(f) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    assert combined_sha256(["x"]) == "x"


def test_unwritable_path_is_a_clear_error(tmp_path):
    with pytest.raises(PerformanceError, match="cannot write the recording"):
        PerformanceWriter(tmp_path / "no" / "such" / "dir.jsonl", _header())


def test_ticks_are_made_from_columns_with_what_each_line_held(tmp_path):
    path = tmp_path / "p.jsonl"
    _write(path, n_ticks=6)
    lines = path.read_text().splitlines()
    edited = json.loads(lines[3])  # tick 2: a key beyond the header's, and a partial read
    edited["goals"]["arm:7"] = 99
    edited["present"] = {"body:2": 5, "arm:7": 98}
    lines[3] = json.dumps(edited)
    path.write_text("\n".join(lines) + "\n")
    perf = read_performance(path)
    ticks = perf.ticks
    assert len(ticks) == 6 and ticks[-1].t == pytest.approx(0.05) and ticks[1:][0].t == 0.01
    assert ticks[2].goals == {"body:1": 2002, "body:2": 998, "arm:7": 99}
    assert ticks[2].present == {"body:2": 5, "arm:7": 98} and ticks[0].present is None
    assert ticks[3].present == {"body:1": 1993, "body:2": 1007}
    assert [tk.t for tk in ticks[::2]] == pytest.approx([0.0, 0.02, 0.04])
    assert perf.goal_ticks(["body:2"])[:, 0].tolist() == [1000, 999, 998, 997, 996, 995]
    assert perf.buttons_of(0).tolist() == [0, 1, 0, 1, 0, 1]
    with pytest.raises(ValueError):
        perf.columns.goals[0, 0] = 1  # the recording as read, not to be changed in place


def test_a_long_recording_is_held_in_a_few_hundred_bytes_a_tick(tmp_path):
    import tracemalloc

    path, n, servos = tmp_path / "long.jsonl", 20_000, [f"body:{i}" for i in range(1, 10)]
    header = new_header(profile="rig", rate_hz=100.0, servos=servos, layers=_header().layers)
    with PerformanceWriter(path, header) as w:
        for i in range(n):
            w.write_tick(0.01 * i, [[0.1, 0.2, 0.3]], [0],
                         {k: 1000 + i % 3000 + j for j, k in enumerate(servos)},
                         {k: 2040 + i % 500 for k in servos} if i % 4 == 0 else None)
    tracemalloc.start()
    try:
        perf = read_performance(path)
        held, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # A Tick object per line, with its dicts and a small array, held 1.5 KB a tick (and
    # reading it held the whole text as well): a 100 MB recording took a gigabyte.
    assert len(perf.ticks) == n and held / n < 400 and peak / n < 800, (held / n, peak / n)

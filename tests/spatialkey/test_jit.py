"""spatialkey.jit: caches keyed on every module a kernel is built from, a package that works
with no writable cache, one compiled signature whatever the caller passes, and a first
compile that Ctrl-C stops at once."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
FIGURE_KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"


def run_python(code: str, env_extra: dict, cwd: Path | None = None, path: list | None = None,
               timeout: float = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, **env_extra)
    env["PYTHONPATH"] = os.pathsep.join(map(str, path or [ROOT]))
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


#: The forking interpreter of `Runs`: it loads numba (and has it compile a function of its
#: own, which sets up numba's compiler) but nothing of the project's, then for each line of
#: its input (a program, as JSON) forks a process that runs it as ``python -c`` would, its
#: output in files, and answers its exit status.
_FORKER = r"""
import json, os, sys, tempfile, traceback
import numba
numba.njit(lambda x: x + 1.0)(1.0)
answers = os.fdopen(os.dup(1), "w")
os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
for line in sys.stdin:
    code = json.loads(line)
    out, err = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    pid = os.fork()
    if pid == 0:
        os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        status = 0
        try:
            exec(compile(code, "<string>", "exec"), {"__name__": "__main__"})
        except SystemExit as exc:
            status = exc.code if isinstance(exc.code, int) else (exc.code is not None)
        except BaseException:
            traceback.print_exc()
            status = 1
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    status = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
    out.seek(0), err.seek(0)
    answers.write(json.dumps([status, out.read().decode(), err.read().decode()]) + "\n")
    answers.flush()
"""


class Runs:
    """`run_python(code, env_extra, cwd, path)` again and again, cheaper: each run is a
    process of its own (forked), which imports, keys, loads, compiles and saves its kernels
    itself, with the environment, folder and path a new interpreter would have; only numba's
    own loading (about a second of CPU a run) is done once, before any of the project's
    code or a cache is touched. What the runs share is the cache on disk, as runs do."""

    def __init__(self, env_extra: dict, cwd: Path, path: list):
        env = dict(os.environ, **env_extra)
        env["PYTHONPATH"] = os.pathsep.join(map(str, path))
        self._forker = subprocess.Popen([sys.executable, "-c", _FORKER], env=env, cwd=cwd,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        text=True)

    def __call__(self, code: str, timeout: float = 600) -> subprocess.CompletedProcess:
        import json
        import select

        self._forker.stdin.write(json.dumps(textwrap.dedent(code)) + "\n")
        self._forker.stdin.flush()
        assert select.select([self._forker.stdout], [], [], timeout)[0], f"no answer in {timeout} s"
        answer = self._forker.stdout.readline()
        assert answer, f"the forking interpreter ended: {self._forker.wait()}"
        status, stdout, stderr = json.loads(answer)
        assert status == 0, stderr[-3000:]
        return subprocess.CompletedProcess(code, status, stdout, stderr)

    def close(self) -> None:
        self._forker.stdin.close()
        try:
            self._forker.wait(timeout=60)
        finally:
            if self._forker.poll() is None:
                self._forker.kill()
                self._forker.wait()
            self._forker.stdout.close()


def write_package(folder: Path, step: int) -> None:
    pkg = folder / "kpkg"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "dep.py").write_text(textwrap.dedent(f"""
        from spatialkey.jit import kernel

        @kernel(inline="always")
        def bump(x):
            return x + {step}.0
    """))
    (pkg / "consts.py").write_text(f"SCALE = {10 * step}.0\n")
    (pkg / "top.py").write_text(textwrap.dedent("""
        from kpkg.consts import SCALE
        from kpkg.dep import bump
        from spatialkey.jit import kernel

        @kernel
        def twice(x):
            return 2.0 * bump(x) + SCALE
    """))


KERNEL_RUN = """
    from kpkg.top import twice
    print(twice(1.0), sum(twice.stats.cache_hits.values()), sum(twice.stats.cache_misses.values()))
"""


def kernel_env(cache: Path) -> dict:
    return {"NUMBA_CACHE_DIR": str(cache), "PYTHONDONTWRITEBYTECODE": "1"}


@pytest.fixture(scope="module")
def compiled_cache(tmp_path_factory) -> Path:
    """A cache folder that `kpkg` at step 1 was compiled into, once for the module: the
    first run with an empty cache is a miss that compiles (asserted here). A cache is filed
    by what its kernels are built from, not by where the package sits, so a copy of it
    (`step_one`) serves the step-1 package of another folder from the start."""
    folder = tmp_path_factory.mktemp("compiled")
    write_package(folder, 1)
    run = Runs(kernel_env(folder / "cache"), folder, [folder, ROOT])
    try:
        done = run(KERNEL_RUN)
    finally:
        run.close()
    assert done.stdout.split() == ["14.0", "0", "1"]  # compiled
    return folder / "cache"


@pytest.fixture(scope="module")
def _workspace(tmp_path_factory):
    """The folder the module's tests put `kpkg` and its cache in, and its `Runs`."""
    folder = tmp_path_factory.mktemp("kpkg")
    run = Runs(kernel_env(folder / "cache"), folder, [folder, ROOT])
    yield folder, run
    run.close()


@pytest.fixture
def step_one(_workspace, compiled_cache):
    """(folder, run): `kpkg` at step 1 in `folder`, made anew, with a fresh copy of the
    compiled cache for it in ``folder / "cache"``; `run(code)` runs code there, as
    `run_python` would. Nothing of a test before is left in the folder."""
    import shutil

    folder, run = _workspace
    for name in ("kpkg", "cache"):
        shutil.rmtree(folder / name, ignore_errors=True)
    write_package(folder, 1)
    shutil.copytree(compiled_cache, folder / "cache")
    return folder, run


@pytest.mark.slow
def test_editing_a_module_a_kernel_calls_invalidates_its_cache(step_one):
    folder, run = step_one  # compiled (the fixture asserts)

    def result():
        value, hits, misses = run(KERNEL_RUN).stdout.split()
        return float(value), int(hits), int(misses)

    assert result() == (14.0, 1, 0)  # served from the cache
    write_package(folder, 2)  # only the callee's and the constant's modules change
    assert result() == (26.0, 0, 1)  # compiled again: the old entry is not served
    assert result() == (26.0, 1, 0)


@pytest.mark.slow
def test_editing_only_a_constant_a_kernel_imports_invalidates_its_cache(step_one):
    folder, runs_here = step_one

    def run():
        return runs_here(KERNEL_RUN).stdout

    assert run().split()[:3] == ["14.0", "1", "0"]  # served from the cache
    (folder / "kpkg" / "consts.py").write_text("SCALE = 100.0\n")
    assert run().split()[:3] == ["104.0", "0", "1"]


def test_the_cache_key_covers_the_modules_a_kernel_reaches():
    from driver import tickmath as rig
    from spatialkey import jit

    reached = jit._reached_modules(rig._tick.py_func, set())
    assert {"driver.tickmath", "driver.kinematics", "driver.safety", "spatialkey.fast"} <= reached
    # safety's ramp reaches nothing else of the project: its key is its own module's.
    from driver import safety

    assert jit._reached_modules(safety.ramp.py_func, set()) == {"driver.safety"}


@pytest.mark.slow
def test_with_no_writable_cache_location_the_rig_still_compiles_and_runs(tmp_path):
    # A read-only install: a copy of the source where no __pycache__ can be made (a file
    # stands in its place, which stops root too), and no writable cache folder anywhere.
    import shutil

    for package in ("spatialkey", "driver"):
        shutil.copytree(ROOT / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
        for folder in [tmp_path / package, *(p for p in (tmp_path / package).rglob("*")
                                              if p.is_dir())]:
            (folder / "__pycache__").write_text("not a folder")
    unwritable = str(tmp_path / "spatialkey" / "__init__.py" / "cache")  # under a file
    env = {"NUMBA_CACHE_DIR": unwritable, "XDG_CACHE_HOME": unwritable, "HOME": unwritable,
           "PYTHONDONTWRITEBYTECODE": "1"}
    done = run_python(f"""
        import numpy as np
        import driver.tickmath as rig
        from driver.profile import load_profile
        from spatialkey import KeyframeSet, jit
        assert rig.__file__.startswith({str(tmp_path)!r}), rig.__file__
        r = rig.TickMath(load_profile({str(FIGURE)!r}), [KeyframeSet.load({str(FIGURE_KEYS)!r})])
        ticks, _ = r.goal_ticks([0.3, 0.2, 0.1], np.zeros(len(r.servo_names)))
        assert np.all(np.isfinite(ticks))
        assert jit.cache_location(rig._tick) is None and jit.UNCACHED
        print("ok")
    """, env, cwd=tmp_path, path=[tmp_path])
    assert done.stdout.strip() == "ok"
    assert "No cache folder is writable" in done.stderr


@pytest.mark.parametrize("make", [
    lambda c: np.array(c),
    lambda c: np.array(c, dtype=np.float32),
    lambda c: list(c),
    lambda c: tuple(c),
    lambda c: np.repeat(np.array(c), 2)[::2],  # strided
    lambda c: np.frombuffer(np.array(c).tobytes()),  # read-only
    lambda c: np.array(c, dtype=np.int64),
], ids=["float64", "float32", "list", "tuple", "strided", "read-only", "int"])
def test_no_cursor_type_compiles_another_signature(make):
    from driver import kinematics, safety
    from driver import tickmath as rig
    from driver.profile import load_profile
    from spatialkey import KeyframeSet, fast, jit

    keys = KeyframeSet.load(FIGURE_KEYS)
    evaluator = keys.compile()
    the_rig = rig.TickMath(load_profile(FIGURE), [keys])
    kernels = (fast._evaluate, rig._tick, kinematics.solve, safety.ramp)
    before = [jit.signatures(k) for k in kernels]
    cursor = make([0.5, -0.25, 0.0])
    evaluator(cursor)
    previous = make(np.zeros(len(the_rig.servo_names)))
    goal, _ = the_rig.goal_ticks(cursor, previous)
    state = safety.start(safety.Limits.from_profile(the_rig.profile),
                         the_rig.angles_to_ticks(np.zeros(len(the_rig.servo_names))))
    safety.step(state, goal, 0.01)
    assert [jit.signatures(k) for k in kernels] == before


def test_ctrl_c_during_the_first_compile_stops_at_once(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "empty"),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    child = subprocess.Popen(
        [sys.executable, "-m", "driver.cli", "perform", str(FIGURE), str(FIGURE_KEYS), "--sim",
         "--input", "figure8", "--duration", "1", "--status", "off"],
        env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    try:
        line = child.stderr.readline()
        from driver.tickmath import FIRST_RUN_LINE

        assert line.strip() == FIRST_RUN_LINE
        time.sleep(0.5)  # well into the compiler, which takes seconds
        assert child.poll() is None
        sent_s = time.monotonic()
        child.send_signal(signal.SIGINT)
        child.wait(timeout=30)
        took_s = time.monotonic() - sent_s
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        child.stdout.close()
        child.stderr.close()
    # A second on a quiet machine; the margin is for a loaded one (the compile takes 5+ s).
    assert took_s < 3.0, took_s
    assert child.returncode != 0


def _age(path: Path, days: float) -> None:
    """Make a key folder look last used `days` ago (its stamp, itself and its files)."""
    then = time.time() - days * 86400
    for p in [*path.iterdir(), path]:
        os.utime(p, (then, then))


@pytest.mark.slow
def test_old_keys_of_a_kernel_are_pruned_once_unused_for_a_month(step_one):
    from spatialkey.jit import LAST_USED

    workspace, run_here = step_one  # step 1 compiled
    cache = workspace / "cache" / "spatialkey"
    results = []  # each run's (value, hits, misses)

    def run(step):
        write_package(workspace, step)
        value, hits, misses = run_here(KERNEL_RUN).stdout.split()
        results.append((float(value), int(hits), int(misses)))
        return {p.name for p in cache.iterdir()}

    first = {p.name for p in cache.iterdir()}  # two kernels (twice, and bump that it
    # inlines), a key folder each
    second = run(2) - first  # the edit filed both under new keys
    assert results == [(26.0, 0, 1)]
    assert len(first) == len(second) == 2
    old = [cache / name for name in sorted(first)]
    assert all((folder / LAST_USED).exists() for folder in old)
    # Used 29 days ago (by another install, say): kept. Unused for 31: pruned by the next run.
    for folder in old:
        _age(folder, 29)
    assert first <= run(2)
    # A folder that is not a key folder, and another kernel's file in a stale one: kept.
    (cache / "notes").mkdir()
    (old[0] / "other.kernel-7.py311.nbi").write_bytes(b"x")
    for folder in old:
        _age(folder, 31)
    assert run(2) == {"notes", old[0].name, *second}
    assert sorted(p.name for p in old[0].iterdir()) == [LAST_USED, "other.kernel-7.py311.nbi"]
    (old[0] / "other.kernel-7.py311.nbi").unlink()
    _age(old[0], 31)
    assert run(2) == {"notes", *second}  # nothing else in it: the folder goes too
    # The current keys' folders keep the kernel cached throughout: each run's prune (as it
    # imports the kernels) leaves it a hit, the last run's too.
    assert results[1:] == [(26.0, 1, 0)] * 3


def test_pruning_that_fails_never_fails_the_run_and_keeps_the_current_key(tmp_path):
    from spatialkey.jit import LAST_USED, prune_stale

    folder = tmp_path / "spatialkey"
    current, stale, young = "a" * 24, "b" * 24, "c" * 24
    for name in (current, stale, young):
        (folder / name).mkdir(parents=True)
        (folder / name / "top.twice-12.py311.nbi").write_bytes(b"i")
        (folder / name / "top.twice-12.py311.1.nbc").write_bytes(b"d")
        (folder / name / LAST_USED).touch()
    (folder / ("d" * 24)).write_bytes(b"a file named like a key folder")
    now = time.time() + 40 * 86400  # everything is 40 days old by then but `young`
    os.utime(folder / young / LAST_USED, (now, now))
    removed = prune_stale(folder, current + "f" * 40, "top.twice-", now_s=now)
    assert sorted(removed) == sorted([str(folder / stale / "top.twice-12.py311.nbi"),
                                      str(folder / stale / "top.twice-12.py311.1.nbc"),
                                      str(folder / stale)])
    assert sorted(p.name for p in folder.iterdir()) == [current, young, "d" * 24]
    assert len(list((folder / current).iterdir())) == 3
    # A cache folder that cannot be read, or vanishes: nothing removed, nothing raised.
    assert prune_stale(tmp_path / "no such folder", current, "top.twice-", now_s=now) == []
    assert prune_stale(folder / ("d" * 24), current, "top.twice-", now_s=now) == []


@pytest.mark.parametrize("damaged", [".nbc", ".nbi"], ids=["data", "index"])
def test_a_damaged_cache_file_is_compiled_again_and_mended(damaged, step_one):
    # A file cut off by a crash or a full disk used to raise UnpicklingError on every run.
    folder, runs_here = step_one  # compiled (the fixture asserts)

    def run():
        return runs_here(KERNEL_RUN)

    (cut,) = (folder / "cache").rglob(f"top.twice-*{damaged}")
    cut.write_bytes(cut.read_bytes()[:20])
    again = run()
    assert again.stdout.split() == ["14.0", "0", "1"]  # a miss: compiled, not failed
    assert again.stderr.count("CacheWarning") == 1, again.stderr
    assert "is damaged (" in again.stderr and "compiling again (about 10 s), which mends it" \
        in again.stderr
    mended = run()
    assert mended.stdout.split() == ["14.0", "1", "0"] and "CacheWarning" not in mended.stderr


PERFORM_SHORT = ("--input", "figure8", "--duration", "0.2", "--status", "off")


def _start_perform(env_extra: dict, preexec_fn=None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "driver.cli", "perform", str(FIGURE), str(FIGURE_KEYS), "--sim",
         *PERFORM_SHORT],
        env=dict(os.environ, PYTHONPATH=str(ROOT), PYTHONDONTWRITEBYTECODE="1", **env_extra),
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=preexec_fn)


def _finish_perform(child: subprocess.Popen) -> subprocess.CompletedProcess:
    try:
        stdout, stderr = child.communicate(timeout=600)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    done = subprocess.CompletedProcess(child.args, child.returncode, stdout, stderr)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    return done


def _perform(env_extra: dict, preexec_fn=None) -> subprocess.CompletedProcess:
    return _finish_perform(_start_perform(env_extra, preexec_fn))


@pytest.fixture(scope="module")
def rig_cache(tmp_path_factory) -> Path:
    """A cache folder (NUMBA_CACHE_DIR) holding every kernel a `perform --sim` of the figure
    loads: this process's own key folders of them, copied once a run of it here has loaded
    or compiled and saved them (a key folder is filed by what its kernels are built from,
    so it serves from anywhere); else, where this process runs uncached, a run's."""
    import shutil

    from numba.core.dispatcher import Dispatcher

    from spatialkey import jit
    from tests.cli_run import run_cli

    done = run_cli("perform", FIGURE, FIGURE_KEYS, "--sim", *PERFORM_SHORT)
    assert done.returncode == 0, done.stderr
    seed = tmp_path_factory.mktemp("rig") / "cache"
    (seed / "spatialkey").mkdir(parents=True)
    for name, module in list(sys.modules.items()):
        if name.partition(".")[0] not in ("driver", "spatialkey"):
            continue
        for value in list(vars(module).values()):
            if isinstance(value, Dispatcher) and jit.cache_location(value) is not None:
                folder = Path(jit.cache_location(value))
                if folder.is_dir():
                    # Not numba's temporary files: another process's save in progress.
                    shutil.copytree(folder, seed / "spatialkey" / folder.name,
                                    ignore=shutil.ignore_patterns("*.tmp.*"),
                                    dirs_exist_ok=True)
    if not any(seed.rglob("tickmath._tick-*.nbc")):
        _perform({"NUMBA_CACHE_DIR": str(seed)})
    return seed


def test_a_rig_command_runs_uncached_on_a_full_disk_and_mends_a_damaged_cache(tmp_path,
                                                                             rig_cache):
    # A file-size limit fails the cache's writes in the kernel, as a full disk does (EFBIG
    # here, ENOSPC there: the same path). The command runs, and one line says it is uncached,
    # however many kernels fail to save: here the tick and a kernel it calls, which are not
    # in its cache (the rest of the rig's are). Meanwhile a run whose cache has every kernel
    # but the tick's data file cut off compiles it again. (The two runs at once.)
    import resource
    import shutil

    full_cache, cache = tmp_path / "full", tmp_path / "cache"
    shutil.copytree(rig_cache, full_cache)
    shutil.copytree(rig_cache, cache)
    unsaved = ("tickmath._tick-", "kinematics.twist_angle-")
    for prefix in unsaved:
        for file in full_cache.rglob(prefix + "*"):
            file.unlink()
    (tick,) = cache.rglob("tickmath._tick-*.nbc")
    tick.write_bytes(tick.read_bytes()[:100])

    def full():
        resource.setrlimit(resource.RLIMIT_FSIZE, (256, 256))

    on_full = _start_perform({"NUMBA_CACHE_DIR": str(full_cache)}, full)
    try:
        mending = _start_perform({"NUMBA_CACHE_DIR": str(cache)})
    except BaseException:
        on_full.kill()
        _finish_perform(on_full)
        raise
    try:
        done = _finish_perform(on_full)
    except BaseException:
        mending.kill()
        mending.communicate()
        raise
    lines = [line for line in done.stderr.splitlines() if "cache" in line]
    assert lines == [f"spatialkey perform: warning: cannot save compiled code in "
                     f"{full_cache / 'spatialkey'} (File too large): running uncached, so the "
                     "next run compiles again (about 10 s); free space there, or set "
                     "NUMBA_CACHE_DIR to a folder with room"], done.stderr
    assert not [f for prefix in unsaved for f in full_cache.rglob(prefix + "*")]  # none saved
    done = _finish_perform(mending)
    lines = [line for line in done.stderr.splitlines() if "cache" in line]
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(f"spatialkey perform: warning: a file of the compiled-code cache "
                               f"in {cache / 'spatialkey'} is damaged (UnpicklingError: "), \
        done.stderr
    assert "exit: ran its 0.2 s" in done.stdout + done.stderr
    (mended,) = cache.rglob("tickmath._tick-*.nbc")
    assert mended.stat().st_size > 100  # saved over the cut-off file

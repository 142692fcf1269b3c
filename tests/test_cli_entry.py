import json
import subprocess
import sys

import pytest

from driver.cli import build_parser, main
from tests.imported import loaded_after


def test_help_lists_every_registered_command():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert "bench" in sub.choices


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage: spatialkey" in capsys.readouterr().out


def test_unknown_bench_section_is_a_clear_error(capsys):
    assert main(["bench", "--only", "nosuchsection"]) == 1
    err = capsys.readouterr().err
    assert "unknown bench section" in err and "nosuchsection" in err


def test_console_module_runs():
    out = subprocess.run([sys.executable, "-m", "driver.cli", "--version"],
                         capture_output=True, text=True, check=True)
    assert out.stdout.startswith("spatialkey ")


def test_building_the_parser_leaves_numpy_and_scipy_unimported():
    # `spatialkey --help` and every `--sim` child build the whole parser: numpy and scipy
    # (about half a second on a busy machine) load in the handlers that use them.
    assert loaded_after("from driver.cli import build_parser; build_parser()",
                        ("numpy", "scipy", "numba")) == []


def test_reading_a_profile_and_its_sim_servers_leaves_numpy_unimported():
    # `sim serve PROFILE` (every --sim child's simulator) and the set-up commands read a
    # profile: numpy, with its BLAS threads, cost them more CPU than the rest of their
    # start. The profile's arrays import it when first asked for.
    from pathlib import Path

    profile = Path(__file__).resolve().parents[1] / "hw_profiles" / "dxl_figure.toml"
    code = ("from driver.profile import load_profile\n"
            "from driver.cli.sim import bus_configs\n"
            f"load_profile({str(profile)!r})\n")
    assert loaded_after(code, ("numpy", "scipy", "numba")) == []


def test_warnings_print_as_one_line_naming_the_command(tmp_path, capsys):
    import warnings

    from driver.cli import _warning_printer

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = _warning_printer("play")
        warnings.warn("take.jsonl, line 9: cut off; 8 ticks kept", UserWarning, stacklevel=1)
    err = capsys.readouterr().err
    assert err == "spatialkey play: warning: take.jsonl, line 9: cut off; 8 ticks kept\n"


def test_one_command_s_parser_is_the_whole_parser_s_for_it():
    # `main` builds only the named command's parser (its module's alone): the same parser.
    def commands(parser):
        return next(a for a in parser._actions if a.dest == "command").choices

    whole = commands(build_parser())
    for name, command in whole.items():
        alone = commands(build_parser(name))
        assert name in alone and alone[name].format_help() == command.format_help(), name
    assert commands(build_parser("core")).keys() == whole.keys()  # a module, not a command


def test_the_help_lists_the_workflow_first_and_describes_every_command():
    from driver.cli import WORKFLOW, build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    listed = [a.dest for a in sub._choices_actions]
    assert listed[:3] == ["perform", "teach", "play"] and listed[-1] == "bench"
    known = [c for c in WORKFLOW if c in listed]
    assert listed[:len(known)] == known
    for name, command in sub.choices.items():
        assert command.description, f"spatialkey {name} --help has no description"
        for action in command._actions:  # every positional and option says what it is
            if action.dest != "help" and not isinstance(action, type(sub)):
                assert action.help, f"spatialkey {name}: {action.dest} has no help"


def test_play_usage_reads_as_its_files_are_given():
    from driver.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    play = sub.choices["play"]
    assert play.format_usage().split() == ["usage:", "spatialkey", "play", "[options]",
                                           "PROFILE", "KEYS...", "RECORDING.jsonl..."]
    positionals = {a.metavar for cmd in sub.choices.values() for a in cmd._actions
                   if not a.option_strings and a.help}
    assert {"KEYFILE", "IN.txt", "OUT.json"} <= positionals


#: A command whose start is cut by SIGTERM inside an import that a C extension makes
#: (numpy's takes Python's datetime): the KeyboardInterrupt is swallowed there and an
#: ImportError comes out instead.
_STOPPED_IN_AN_IMPORT = """
import os, signal, sys, time
import driver.cli.sim as sim

def serve(args):
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
    except KeyboardInterrupt:
        raise ImportError('PyCapsule_Import could not import module "datetime"') from None

sim._serve = serve
from driver.cli import main
sys.exit(main(["sim", "serve"]))
"""


#: The same stop landing in a descriptor's __set_name__ as a class is made (numpy's
#: `finfo` as its import runs): Python 3.11 raises RuntimeError from it.
_STOPPED_IN_A_CLASS = """
import os, signal, sys, time
import driver.cli.sim as sim

class Cached:
    def __set_name__(self, owner, name):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)

def serve(args):
    class Limits:
        eps = Cached()

sim._serve = serve
from driver.cli import main
sys.exit(main(["sim", "serve"]))
"""


@pytest.mark.parametrize("script", [_STOPPED_IN_AN_IMPORT, _STOPPED_IN_A_CLASS],
                         ids=["import", "class"])
def test_a_stop_that_cuts_an_import_short_is_the_stop_not_a_traceback(script):
    out = subprocess.run([sys.executable, "-c", script], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 128 + 15, out.stderr
    assert out.stderr.strip().splitlines() == ["spatialkey: interrupted (SIGTERM)"], out.stderr


def test_a_child_refusing_its_files_has_not_imported_the_loop(tmp_path):
    # A `--sim` child (perform, teach, play) given a wrong path or a bad file says so before
    # the loop's imports (numba, scipy: most of a second of CPU), not after them.
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    profile = str(root / "hw_profiles" / "dxl_figure.toml")
    keys = str(root / "spatialkey" / "examples" / "figure_keys.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "spatialkey.keyframes/1", "joints": ["neck"], '
                   '"keyframes": [{"name": 1}]}')
    take = tmp_path / "take.jsonl"
    take.write_text("{}\n")
    missing = str(tmp_path / "missing.toml")
    runs = [["perform", missing, keys, "--sim"], ["perform", profile, str(bad), "--sim"],
            ["teach", missing, str(tmp_path / "new.json"), "--sim"],
            ["teach", profile, str(bad), "--sim"],
            ["play", missing, keys, str(take), "--sim"], ["play", profile, str(bad), str(take)]]
    check = ("import sys, json; from driver.cli import main\n"
             f"for argv in {runs!r}:\n"
             "    code = main(argv)\n"
             "    heavy = [m for m in ('numba', 'scipy', 'driver.live') if m in sys.modules]\n"
             "    print(json.dumps([argv[0], code, heavy]))\n"
             "print(*sorted(m for m in sys.modules if m.startswith('driver.cli.')))\n")
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True,
                         check=True)
    said = out.stderr.splitlines()
    assert [line for line in said if "error:" in line] == [
        f"spatialkey {argv[0]}: error: {why}" for argv, why in zip(runs, [
            f"{missing}: no such profile file; check the path",
            f"{bad}, key 'keyframes[0].name': must be a non-empty string, got 1"] * 3, strict=True)], said
    assert [json.loads(line) for line in out.stdout.splitlines() if line.startswith("[")] == [
        [argv[0], 1, []] for argv in runs]
    # Each parsed by its own command's parser: no other command's module was imported.
    assert out.stdout.splitlines()[-1] == "driver.cli.perform driver.cli.play driver.cli.teach"


def test_importing_the_live_loop_leaves_scipy_linalg_and_spatial_unimported():
    # Its math is numpy's: scipy.linalg (with numpy.f2py, which scipy's array API layer pulls
    # in) and scipy.spatial cost a child a third of a second of CPU. (numba's own version
    # check imports the bare scipy package; its first cached kernel, scipy.linalg.)
    assert loaded_after("import driver.live",
                        ("scipy.linalg", "scipy.spatial", "numpy.f2py")) == []


@pytest.mark.parametrize("given, expected", [(None, "1"), ("2", "2")])
def test_commands_run_blas_on_one_thread_unless_the_user_says(given, expected):
    import os

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if given is not None:
        env["OPENBLAS_NUM_THREADS"] = given
    code = ("import os\nfrom driver.cli import main\n"
            "try:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
            "print(os.environ['OPENBLAS_NUM_THREADS'])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env)
    assert out.stdout.splitlines()[-1] == expected, out.stderr

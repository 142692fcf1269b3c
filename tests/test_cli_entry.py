import subprocess
import sys

from driver.cli import build_parser, main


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
    check = ("import sys; from driver.cli import build_parser; build_parser(); "
             "print(sorted(m for m in ('numpy', 'scipy', 'numba') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_warnings_print_as_one_line_naming_the_command(tmp_path, capsys):
    import warnings

    from driver.cli import _warning_printer

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = _warning_printer("play")
        warnings.warn("take.jsonl, line 9: cut off; 8 ticks kept", UserWarning, stacklevel=1)
    err = capsys.readouterr().err
    assert err == "spatialkey play: warning: take.jsonl, line 9: cut off; 8 ticks kept\n"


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


def test_a_stop_that_cuts_an_import_short_is_the_stop_not_a_traceback():
    out = subprocess.run([sys.executable, "-c", _STOPPED_IN_AN_IMPORT], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 128 + 15, out.stderr
    assert out.stderr.strip().splitlines() == ["spatialkey: interrupted (SIGTERM)"], out.stderr

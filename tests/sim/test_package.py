"""The `sim` package imports lazily: running one of its modules does not import it twice."""

from __future__ import annotations

import subprocess
import sys


def _python(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-W", "error", *args], capture_output=True, text=True,
                          timeout=60)


def test_importing_sim_does_not_import_the_server():
    done = _python("-c", "import sys, sim; assert 'sim.server' not in sys.modules; "
                         "assert sim.SimulatedBus.__module__ == 'sim.bus'")
    assert done.returncode == 0, done.stderr


def test_running_sim_server_as_a_module_does_not_warn():
    # Was: "RuntimeWarning: 'sim.server' found in sys.modules after import of package 'sim'".
    done = _python("-m", "sim.server")
    assert done.returncode == 0 and done.stderr == "", done.stderr


def test_unknown_attribute_is_an_attribute_error():
    import sim

    assert not hasattr(sim, "no_such_thing")


def test_python_m_sim_without_its_json_points_a_person_at_sim_serve(capsys):
    # `python -m sim serve --help` used to end in a JSONDecodeError traceback.
    from sim.server import main

    for argv in (["serve", "--help"], [], ["[1, 2]"]):
        assert main(argv) == 2, argv
        assert "spatialkey sim serve --help" in capsys.readouterr().err, argv

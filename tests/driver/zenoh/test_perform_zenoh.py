"""`perform --zenoh` in this process on the simulator, watched by a Zenoh peer of the test's
own over loopback: what it warns about, what it publishes, the e-stops it takes."""

from __future__ import annotations

from tests.cli_run import run_cli
from tests.e2e.conftest import ROOT

FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
KEYS = ROOT / "spatialkey" / "examples" / "figure_keys.json"


def test_perform_warns_of_a_listener_off_loopback_without_tls_or_password(tmp_path):
    # An address of no host here (TEST-NET-1): the listen fails, nothing is ever sent.
    path = tmp_path / "exposed.json5"
    path.write_text('{mode: "peer", listen: {endpoints: ["tcp/192.0.2.1:7447"], '
                    'exit_on_failure: true}, scouting: {multicast: {enabled: false}}}')
    out = run_cli("perform", FIGURE, KEYS, "--sim", "--input", "figure8", "--duration", "0.2",
                  "--status", "off", "--zenoh", path)
    assert out.returncode == 1
    assert ("spatialkey perform: warning: Zenoh listens on tcp/192.0.2.1:7447 with neither "
            "TLS nor a user and password") in out.stderr
    assert f"spatialkey perform: error: {path}: cannot open a Zenoh session" in out.stderr
    assert "Traceback" not in out.stderr

"""The control channel as a user drives it: ``sim serve --control SOCKET`` in a real child
process, ``sim move / inject / state`` (run in this process) and raw JSON Lines on the
socket, the real SDK on the pty."""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler, PortHandler

from tests.cli_run import Ran, run_cli

ROOT = Path(__file__).resolve().parents[2]
TORQUE, PRESENT = 64, 132
TWO_BUSES = """
name = "two"
[buses.left]
protocol = "dynamixel2"
port = "unset-left"
baudrate = 1000000
[buses.right]
protocol = "dynamixel2"
port = "unset-right"
baudrate = 1000000
""" + "".join(f"""
[servos.{bus}_{i}]
bus = "{bus}"
id = {i}
model = "XL430-W250"
zero = 2048
direction = 1
min_deg = -90.0
max_deg = 90.0
max_speed_dps = 200.0
[joints.{bus}_{i}]
axes = "z"
servos = ["{bus}_{i}"]
""" for bus, ids in (("left", (1, 2)), ("right", (1, 3))) for i in ids)


def _cli(*args, check: bool = True) -> Ran:
    """``spatialkey sim ARGS`` run in this process (the server it talks to is a child)."""
    done = run_cli("sim", *args)
    if check:
        assert done.returncode == 0, done.stderr
    return done


def _cli_started(*args) -> subprocess.Popen:
    """``spatialkey sim ARGS`` in a process started now that runs when told: `_run_now`.
    Its answer is about that moment, whatever the process took to start (over a second
    on a loaded machine, longer than the simulated overload takes to latch)."""
    code = ("import sys; import driver.cli, driver.simcontrol; print('ready', flush=True); "
            f"sys.stdin.readline(); sys.exit(driver.cli.main({['sim', *map(str, args)]!r}))")
    started = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               cwd=ROOT)
    assert started.stdout.readline() == "ready\n", started.communicate(timeout=60)
    return started


def _run_now(started: subprocess.Popen) -> str:
    """Tell a `_cli_started` command to run; its output (after the ``ready`` line)."""
    out, err = started.communicate("go\n", timeout=60)
    assert started.returncode == 0, err
    return out


@contextlib.contextmanager
def served(*args):
    """``sim serve ARGS --control SOCKET``: yields (ports by bus name, socket path)."""
    # A short directory: a Unix socket path has room for ~100 bytes only.
    with tempfile.TemporaryDirectory(prefix="skc") as tmp:
        path = Path(tmp) / "c.sock"
        proc = subprocess.Popen([sys.executable, "-m", "driver.cli", "sim", "serve", *args,
                                 "--control", str(path)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, cwd=ROOT)
        try:
            ports = {}
            names = 2 if "two.toml" in " ".join(args) else 1
            while len(ports) < names:
                line = proc.stdout.readline()
                assert line, proc.stderr.read()
                name, port = line.split()
                ports[name] = port
            assert path.is_socket()  # ready before the ports were printed
            yield ports, path
        finally:
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=20)
            assert proc.returncode == 128 + signal.SIGTERM, err  # stopped by SIGTERM, as a shell counts it
            assert "Traceback" not in err
            assert not path.exists()  # removed on exit


def _raw(path: Path, *requests) -> list[dict]:
    """Several requests on one connection, one reply line each."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(10)
        s.connect(str(path))
        s.sendall(b"".join(json.dumps(r).encode() + b"\n" for r in requests))
        data = b""
        while data.count(b"\n") < len(requests):
            data += s.recv(65536)
    return [json.loads(line) for line in data.splitlines()]


def _sdk(port_path: str, baudrate: int = 1_000_000):
    port = PortHandler(port_path)
    assert port.openPort() and port.setBaudRate(baudrate)
    return port, PacketHandler(2.0)


@pytest.mark.slow
def test_factory_bag_through_the_cli_garbles_a_real_ping():
    with served("--protocol", "dynamixel2", "--factory", "--servo", "1:XL430-W250",
                "--servo", "1:XL430-W250", "--servo", "1:XM430-W350") as (ports, sock):
        port, ph = _sdk(ports["bus"], 57_600)
        assert ph.ping(port, 1)[1] == COMM_RX_CORRUPT
        assert ph.broadcastPing(port)[0] == {}
        state = json.loads(_cli("state", sock, "--json").stdout)
        bus = state["buses"]["bus"]
        assert (bus["protocol"], bus["baudrate"], bus["port"]) == ("dynamixel2", 57_600, ports["bus"])
        assert [(s["id"], s["model"], s["baudrate"]) for s in bus["servos"]] == [
            (1, "XL430-W250", 57_600), (1, "XL430-W250", 57_600), (1, "XM430-W350", 57_600)]
        moved = _cli("move", sock, "1", "100", check=False)
        assert moved.returncode == 1
        assert "bus 'bus': 3 simulated servos share id 1" in moved.stderr
        port.closePort()


@pytest.mark.slow
def test_unplug_and_plug_through_the_cli_connect_one_servo_of_a_bag_at_a_time():
    with served("--protocol", "dynamixel2", "--factory", "--servo", "1:XL430-W250",
                "--servo", "1:XM430-W350") as (ports, sock):
        port, ph = _sdk(ports["bus"], 57_600)
        assert ph.ping(port, 1)[1] == COMM_RX_CORRUPT  # both answer: garbled
        _cli("unplug", sock, "all")
        _cli("plug", sock, "bus:@2")
        model, comm, _ = ph.ping(port, 1)
        assert (comm, model) == (0, 1020)  # the XM430-W350 alone answers
        shown = _cli("state", sock).stdout
        assert shown.count("unplugged") == 1, shown
        bad = _cli("plug", sock, "@3", check=False)
        assert bad.returncode == 1 and "no servo in slot 3" in bad.stderr
        port.closePort()


@pytest.mark.slow
def test_a_factory_profile_is_a_bag_of_servos_on_id_1():
    with served(str(ROOT / "hw_profiles" / "dxl_figure.toml"), "--factory") as (ports, sock):
        bus = json.loads(_cli("state", sock, "--json").stdout)["buses"]["body"]
        assert bus["baudrate"] == 57_600
        assert {(s["id"], s["baudrate"], s["return_delay_time"]) for s in bus["servos"]} == {
            (1, 57_600, 250)}
        assert len(bus["servos"]) == 9
        port, ph = _sdk(ports["body"], 57_600)
        assert ph.ping(port, 1)[1] == COMM_RX_CORRUPT
        port.closePort()


@pytest.mark.slow
def test_move_inject_and_state_through_the_cli():
    with served("--protocol", "dynamixel2", "--servo", "1:XL430-W250",
                "--servo", "2:XM430-W350", "--name", "body") as (ports, sock):
        port, ph = _sdk(ports["body"])
        assert _cli("move", sock, "2", "3100").stdout.strip() == "2 present_position 3100"
        assert ph.read4ByteTxRx(port, 2, PRESENT)[0] == 3100
        assert _cli("move", sock, "body:1", "45deg").stdout.strip() == "body:1 present_position 2560"
        assert ph.read4ByteTxRx(port, 1, PRESENT)[0] == 2560
        assert _cli("move", sock, "1", "-30deg").stdout.strip() == "1 present_position 1707"
        # Torque on: the hand pushes against the motor, until the overload shutdown latches
        # (about a second): the state is read at once, by a CLI process started before.
        state = _cli_started("state", sock, "--json")
        assert ph.write1ByteTxRx(port, 2, TORQUE, 1) == (COMM_SUCCESS, 0)
        _cli("move", sock, "2", "3300")
        servo2 = json.loads(_run_now(state))["buses"]["body"]["servos"][1]
        assert servo2["present_position"] == 3300 and servo2["blocked"]
        assert abs(servo2["present_current"]) > 100
        _cli("inject", sock, "1", "absent")
        assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
        _cli("inject", sock, "2", "delay_reply", "delay_s=0.005")
        _cli("inject", sock, "body:1", "overheating")
        table = _cli("state", sock).stdout
        assert "bus body: dynamixel2 at 1000000 bps on " + ports["body"] in table
        assert "absent" in table and "delay_reply 0.005 s" in table and "0x04" in table
        _cli("clear", sock)
        assert ph.ping(port, 1)[:2] == (1060, COMM_SUCCESS)
        assert _cli("peek", sock, "1", "hardware_error_status").stdout.strip() == "4"
        _cli("poke", sock, "1", "led", "1")
        assert ph.read1ByteTxRx(port, 1, 65)[0] == 1
        port.closePort()


def test_bad_requests_get_clear_errors(tmp_path):
    profile = tmp_path / "two.toml"
    profile.write_text(TWO_BUSES)
    with served(str(profile)) as (ports, sock):
        replies = _raw(
            sock,
            {"op": "spin"},
            {"op": "move", "id": 9, "ticks": 10, "bus": "left"},
            {"op": "move", "id": 1, "ticks": 10},
            {"op": "move", "id": 3, "ticks": 1000},
            {"op": "peek", "id": 7, "field": "id"},
            {"op": "move", "id": 2, "ticks": 10, "bus": "middle"},
            {"op": "move", "id": 2, "ticks": 10, "speed": 3},
            {"op": "move", "id": 2},
            {"op": "peek", "id": 2, "field": "present_current"},
            {"op": "inject", "id": 2, "fault": "melt"},
            {"op": "state"},
        )
        errors = [r.get("error") for r in replies]
        assert errors[0] == "unknown op 'spin'; use one of clear, inject, move, peek, plug, poke, state, stats, unplug"
        assert errors[1] == ("bus 'left': no simulated servo with id 9 on this bus; "
                             "its ids: 1, 2")
        assert errors[2].startswith("servo id 1 is on buses 'left', 'right'; say which")
        assert "left:1" in errors[2]
        assert replies[3] == {"ok": True, "result": {"present_position": 1000}}  # only right
        assert errors[4] == "no servo with id 7 on any bus (bus 'left': 1, 2; bus 'right': 1, 3)"
        assert errors[5] == "no bus 'middle'; this simulator serves 'left', 'right'"
        assert errors[6] == "op 'move' takes bus, deg, id, ticks; got speed"
        assert errors[7] == "op 'move' needs ticks or deg (one of them)"
        assert "has no field 'present_current'" in errors[8]
        assert errors[9].startswith("unknown fault 'melt'")
        assert set(replies[10]["result"]["buses"]) == {"left", "right"}
        assert set(ports) == {"left", "right"}
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.connect(str(sock))
            s.sendall(b"not json\n")
            assert "one JSON object per line" in json.loads(s.makefile().readline())["error"]
        done = _cli("move", sock, "left:x", "10", check=False)
        assert done.returncode == 1 and "expected [BUS:]ID" in done.stderr
        done = _cli("move", sock, "1", "ten", check=False)
        assert done.returncode == 1 and "expected integer ticks" in done.stderr


def test_a_client_of_a_socket_nobody_serves_is_told_what_to_start(tmp_path):
    done = _cli("state", tmp_path / "none.sock", check=False)
    assert done.returncode == 1
    assert "cannot connect" in done.stderr and "sim serve ... --control" in done.stderr


@pytest.mark.slow
def test_a_stale_socket_is_replaced_and_a_live_one_refused():
    with tempfile.TemporaryDirectory(prefix="skc") as tmp:
        path = Path(tmp) / "c.sock"
        stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        stale.bind(str(path))
        stale.close()  # the file stays, nobody listens: a simulator that was killed
        args = ("--protocol", "dynamixel2", "--servo", "1:XL430-W250")
        proc = subprocess.Popen([sys.executable, "-m", "driver.cli", "sim", "serve", *args,
                                 "--control", str(path)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, cwd=ROOT)
        try:
            assert proc.stdout.readline()
            assert _raw(path, {"op": "peek", "id": 1, "field": "id"}) == [{"ok": True, "result": 1}]
            second = subprocess.run([sys.executable, "-m", "driver.cli", "sim", "serve", *args,
                                     "--control", str(path)], capture_output=True, text=True,
                                    cwd=ROOT, timeout=60)
            assert second.returncode == 1
            assert "another simulator is listening there" in second.stderr
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=20)


def test_a_busy_control_client_does_not_break_the_wire():
    """A client moving the horn as fast as the socket answers, while the SDK reads it."""
    with served("--protocol", "dynamixel2", "--servo", "1:XL430-W250") as (ports, sock):
        port, ph = _sdk(ports["bus"])
        done, moves = threading.Event(), []

        def hammer():
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.connect(str(sock))
                reader = s.makefile()
                while not done.is_set():
                    ticks = 1000 + 2000 * (len(moves) % 2)
                    s.sendall(json.dumps({"op": "move", "id": 1, "ticks": ticks}).encode() + b"\n")
                    moves.append(json.loads(reader.readline())["result"]["present_position"])

        # The SDK's own reply timeout for one 4-byte READ: its status bytes, 2 x 16 + 2 ms.
        timeout_s = (port.tx_time_per_byte * 15 + 34) / 1000

        def read():
            start = time.perf_counter()
            value, comm, _ = ph.read4ByteTxRx(port, 1, PRESENT)
            if comm == COMM_RX_TIMEOUT:
                # Was the wire late, or this client? The SDK reads, then checks its deadline,
                # and this process (its GIL shared with `hammer`, on a loaded machine) may be
                # off the core between the two. The simulator says when its reply went out.
                stats = _raw(sock, {"op": "stats"})[0]["result"]["buses"]["bus"]
                if start <= stats["last_request_s"] <= stats["last_reply_s"] < start + timeout_s:
                    port.clearPort()
                    return "client late"
            return value, comm

        worker = threading.Thread(target=hammer)
        worker.start()
        try:
            reads = [read() for _ in range(200)]
        finally:
            done.set()
            worker.join(10)
        reads = [r for r in reads if r != "client late"]
        assert len(reads) >= 180 and {r for _, r in reads} == {COMM_SUCCESS}
        assert {p for p, _ in reads} <= {2048, 1000, 3000}
        assert len(moves) > 20 and set(moves) == {1000, 3000}
        port.closePort()


@pytest.mark.parametrize(("args", "message"), [
    (["--factory", "--servo", "1:STS3215@12345", "--protocol", "feetech-sts"],
     "STS3215 cannot run at 12345 baud"),
    (["--protocol", "dynamixel2", "--servo", "1:XL430-W250@fast"], "expected ID:MODEL"),
])
def test_bad_serve_arguments(args, message):
    done = _cli("serve", *args, check=False)
    assert done.returncode == 1 and message in done.stderr


def test_factory_with_a_baud_rate_puts_the_servos_there():
    with served("--protocol", "feetech-sts", "--factory", "--baud", "500000",
                "--servo", "1:STS3215", "--servo", "2:STS3215@1000000") as (_, sock):
        servos = json.loads(_cli("state", sock, "--json").stdout)["buses"]["bus"]["servos"]
        assert [(s["id"], s["baudrate"], s["baud_rate"]) for s in servos] == [
            (1, 500_000, 1), (2, 1_000_000, 0)]

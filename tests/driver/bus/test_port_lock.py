"""One process at a time on a port (`driver.bus.portlock`): a bus whose port another
process holds is refused before a byte reaches the wire, naming that process; the hold
ends with every ending; `scan` and `setup` hold the port across their reopenings.

The other process is a real one (a subprocess), as is the simulator behind the pty."""

from __future__ import annotations

import array
import fcntl
import os
import signal
import subprocess
import sys

import dynamixel_sdk
import pytest

from driver.bringup.scan import scan
from driver.bringup.setup import SetupError, setup_servo
from driver.bus import ServoBus, open_bus, portlock
from driver.bus.portlock import PortBusyError
from driver.bus.sdkport import _timed
from driver.errors import PortError, ServoTimeoutError
from sim import SimulatedBus
from tests.driver.bus.conftest import bus_spec, servo_specs

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
TIOCGEXCL = 0x80045440  # Linux: whether the tty is exclusive (TIOCEXCL)
WAIT_S = 60.0  # a cold interpreter on a loaded machine

# A process holding `port` (argv[1]) the way argv[2] says, until its stdin closes.
HOLDER = """
import sys
port, how = sys.argv[1], sys.argv[2]
if how == "spatialkey":
    from driver.bus import portlock
    held = portlock.acquire(port)
else:  # another pyserial program asking for exclusivity
    import serial
    held = serial.Serial(port, exclusive=True)
print("held", flush=True)
sys.stdin.read()
"""

# One try at taking `port` (argv[1]): "got", or "busy PID".
TAKER = """
import sys
from driver.bus import portlock
try:
    portlock.acquire(sys.argv[1]).release()
except portlock.PortBusyError as exc:
    print("busy", exc.pid)
else:
    print("got")
"""


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=ROOT)


class Holder:
    """A subprocess holding a port until `stop()`."""

    def __init__(self, port: str, how: str = "spatialkey"):
        self.proc = subprocess.Popen([sys.executable, "-c", HOLDER, port, how], env=_env(),
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout.readline() == "held\n"

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stop(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(WAIT_S)

    def __enter__(self) -> Holder:
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(WAIT_S)
        self.proc.stdin.close()
        self.proc.stdout.close()


def other_process_takes(port: str) -> str:
    """What another process gets when it tries to take `port` now: "got" or "busy PID"."""
    return subprocess.run([sys.executable, "-c", TAKER, port], env=_env(), capture_output=True,
                          text=True, timeout=WAIT_S, check=True).stdout.strip()


MODELS = {1: "XL430-W250", 2: "XL430-W250"}


@pytest.fixture
def sim():
    with SimulatedBus("dynamixel2", MODELS) as sim:
        yield sim


def open_figure(sim, models=MODELS):
    return open_bus(bus_spec("dynamixel2", sim.port), servo_specs(models))


@pytest.mark.parametrize("how", ["spatialkey", "pyserial-exclusive"])
def test_a_port_another_process_holds_is_refused_before_a_byte_naming_it(sim, how):
    with Holder(sim.port, how) as holder:
        bus = open_figure(sim)
        with pytest.raises(PortBusyError) as caught:
            bus.connect()
        assert sim.stats()["bytes_in"] == 0  # not one byte reached the servos
        assert caught.value.pid == holder.pid
        assert caught.value.command and "python" in caught.value.command
        message = str(caught.value)
        assert message.startswith(f"bus 'body': port {sim.port} is in use by process "
                                  f"{holder.pid} (")
        assert "Nothing was sent. End that program" in message
        assert not ServoBus.open_buses
        holder.stop()
        with open_figure(sim) as bus:  # the holder gone, the port is free
            assert bus.read_feedback()


def test_a_connected_bus_holds_its_port_and_lets_go_at_close(sim):
    with open_figure(sim):
        assert other_process_takes(sim.port) == f"busy {os.getpid()}"
    assert other_process_takes(sim.port) == "got"


def test_a_connect_that_fails_part_way_lets_go_of_the_port(sim):
    bus = open_figure(sim, {1: "XL430-W250", 7: "XL430-W250"})  # no servo 7 on the bus
    with pytest.raises(ServoTimeoutError, match="servo 7"):
        bus.connect()
    assert other_process_takes(sim.port) == "got"


def test_a_killed_holder_leaves_no_stale_lock(sim):
    with Holder(sim.port) as holder:
        assert other_process_takes(sim.port) == f"busy {holder.pid}"
        os.kill(holder.pid, signal.SIGKILL)
        holder.proc.wait(WAIT_S)
        with open_figure(sim) as bus:
            assert bus.read_feedback()


def test_scan_holds_the_port_from_its_first_rate_to_its_last(sim):
    seen: list[str] = []

    def progress(text: str) -> None:
        seen.append(other_process_takes(sim.port))  # each rate's line is closed by now

    report = scan([sim.port], ["dynamixel2"], [57_600, 1_000_000, 115_200], progress=progress)
    assert sorted(f.id for f in report.found) == [1, 2]
    assert seen == [f"busy {os.getpid()}"] * 3
    assert other_process_takes(sim.port) == "got"


def test_setup_holds_the_port_through_its_search_and_lets_go_when_refused(sim):
    seen: list[str] = []
    # Two servos answer: setup refuses after its search, having written nothing.
    with pytest.raises(SetupError, match="2 servos answer"):
        setup_servo(sim.port, 5, protocol="dynamixel2", baud=1_000_000,
                    progress=lambda text: seen.append(other_process_takes(sim.port)))
    assert seen == [f"busy {os.getpid()}"]
    assert other_process_takes(sim.port) == "got"


def test_scan_and_setup_of_a_port_another_process_holds_are_refused(sim):
    with Holder(sim.port) as holder:
        with pytest.raises(PortBusyError, match=f"in use by process {holder.pid} "):
            scan([sim.port], ["dynamixel2"], [1_000_000])
        with pytest.raises(PortBusyError, match=f"in use by process {holder.pid} "):
            setup_servo(sim.port, 5, protocol="dynamixel2", baud=1_000_000)
        assert sim.stats()["bytes_in"] == 0


def _exclusive(fd: int) -> int:
    flag = array.array("i", [0])
    fcntl.ioctl(fd, TIOCGEXCL, flag)
    return flag[0]


def test_a_real_adapter_is_exclusive_while_open_and_not_after(sim):
    # TIOCEXCL keeps out non-root programs that take no lock; the flag is the tty's, so
    # it must go at close, or this process's own next open (scan's next rate) is refused.
    probe = os.open(sim.port, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        port = _timed(dynamixel_sdk.PortHandler)(sim.port)
        port.exclusive_tty = True  # as open_port sets it for anything but a pty
        assert port.openPort()
        assert _exclusive(probe) == 1
        port.closePort()
        assert _exclusive(probe) == 0
        with open_figure(sim):  # the simulator's pty: the advisory lock alone
            assert _exclusive(probe) == 0
    finally:
        os.close(probe)


def test_holds_in_one_process_are_counted(sim):
    with portlock.hold(sim.port):
        with open_figure(sim):
            pass
        assert other_process_takes(sim.port) == f"busy {os.getpid()}"
    assert other_process_takes(sim.port) == "got"


def test_a_port_that_does_not_exist_is_still_a_port_error(tmp_path):
    missing = str(tmp_path / "ttyUSB9")
    with pytest.raises(PortError, match=r"cannot open port .*ttyUSB9"):
        scan([missing], ["dynamixel2"], [1_000_000])
    with pytest.raises(PortError, match=r"cannot open port .*ttyUSB9"):
        open_bus(bus_spec("dynamixel2", missing), servo_specs(MODELS)).connect()


def test_the_holder_named_is_the_flock_holder_listed_in_proc_locks(tmp_path, sim):
    st = os.stat(sim.port)
    where = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    locks = tmp_path / "locks"
    locks.write_text(f"1: POSIX  ADVISORY  WRITE 1 {where} 0 EOF\n"
                     f"2: FLOCK  ADVISORY  WRITE {os.getpid()} {where} 0 EOF\n"
                     f"2: -> FLOCK  ADVISORY  WRITE 3 {where} 0 EOF\n"
                     "3: FLOCK  ADVISORY  WRITE 4 00:01:1 0 EOF\n")
    pid, command = portlock.holder(sim.port, locks)
    # This very process, named as it was started.
    assert pid == os.getpid() and command.split()[0] == sys.orig_argv[0]
    locks.write_text("3: FLOCK  ADVISORY  WRITE 4 00:01:1 0 EOF\n")
    assert portlock.holder(sim.port, locks) is None

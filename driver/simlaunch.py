"""`--sim`: run a rig profile against simulated buses started in a child process.

`simulated_ports(profile)` starts ``python -m driver.cli sim serve PROFILE``,
reads one ``BUS_NAME PORT_PATH`` line per bus from its stdout, yields the
profile with those ports, and stops the child on exit. With ``control=PATH``
the child also listens on that control socket (`driver.simcontrol`), which is
ready before the port lines are printed, so before the profile is yielded. The driver never
imports `sim`: the simulator is a separate process that the real SDKs talk to
through its ptys, exactly as they would to USB adapters.

The child never outlives us: it is started with ``--parent`` our pid and stops
when we are gone, however we end (SIGKILL included; see
`driver.cli.sim.parent_watch`). On Linux the kernel's notice follows the thread
that started the child, so enter `simulated_ports` in a thread that lives as
long as the simulator is used (the CLI's main thread does).

The child raises its own priority (``--priority auto``: real-time when permitted,
`sim.priority`), as a real servo answers from its own MCU whatever the host is doing;
when it cannot, the one line it says so with is passed on to our stderr.
"""

from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

from driver import signals
from driver.errors import PortError

if TYPE_CHECKING:
    from driver.profile import Profile

def configured_registers(profile: Profile, bus_name: str) -> dict[int, dict[str, int]]:
    """{servo id: {register: value}} a simulated figure's servos hold as `configure` leaves a
    real one: their own position limits are the profile's range. (Every other setting the
    connect check looks at is right at the simulator's power-on values already.)"""
    from driver.protocols import get_protocol

    low, high = get_protocol(profile.bus(bus_name).protocol).limit_registers
    return {s.id: {low: s.tick_limits[0], high: s.tick_limits[1]}
            for s in profile.servos if s.bus == bus_name}


#: How ``sim serve`` starts the line saying it could not raise its priority.
PRIORITY_NOTE = "spatialkey sim: the simulator runs at "
START_TIMEOUT_S = 30.0  # a cold interpreter on a loaded machine can be slow
STOP_TIMEOUT_S = 5.0


@contextlib.contextmanager
def simulated_ports(profile: Profile, timeout_s: float = START_TIMEOUT_S, *,
                    control: str | os.PathLike | None = None,
                    priority: str = "auto") -> Iterator:
    """The profile with every bus's port replaced by a simulator pty, while the
    simulator runs (listening on the control socket `control`, if given) at `priority`
    (``sim serve --priority``)."""
    command = [sys.executable, "-m", "driver.cli", "sim", "serve", str(profile.path),
               "--parent", str(os.getpid()), "--priority", priority]
    if control is not None:
        command += ["--control", os.fspath(control)]
    with tempfile.TemporaryFile() as stderr:
        child = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=stderr,
            # Ctrl-C and a closed terminal reach us, and we stop the child in order (after
            # the torque policy went out through it); if we are killed, `--parent` stops it.
            start_new_session=True,
        )
        try:
            ports = _read_ports(child, {b.name for b in profile.buses}, timeout_s, stderr)
            _relay_priority_note(stderr)
            yield profile.with_ports(ports)
        finally:
            _stop(child)


def _read_ports(child: subprocess.Popen, names: set[str], timeout_s: float, stderr) -> dict:
    ports: dict[str, str] = {}
    deadline = time.monotonic() + timeout_s
    buffer = b""
    fd = child.stdout.fileno()
    while set(ports) != names:
        remaining = deadline - time.monotonic()
        if remaining <= 0 or not select.select([fd], [], [], remaining)[0]:
            raise PortError(f"the simulator did not report its ports within {timeout_s:g} s"
                            f"{_tail(stderr)}")
        chunk = os.read(fd, 4096)
        if not chunk:
            raise PortError(f"the simulator exited (code {child.wait()}) before reporting its "
                            f"ports{_tail(stderr)}")
        buffer += chunk
        *lines, buffer = buffer.split(b"\n")
        for line in lines:
            name, _, port = line.decode(errors="replace").strip().partition(" ")
            if name in names and port:
                ports[name] = port
    return ports


def _relay_priority_note(stderr) -> None:
    """The child says, before its port lines, when it could not raise its priority (the
    user can allow it); that line is for the user, not only for a failure's report."""
    fd = stderr.fileno()
    # pread: the file's offset is shared with the child, which may still be writing.
    text = os.pread(fd, os.fstat(fd).st_size, 0).decode(errors="replace")
    for line in text.splitlines():
        if line.startswith(PRIORITY_NOTE):
            print(line, file=sys.stderr, flush=True)


def _tail(stderr) -> str:
    stderr.seek(0)
    text = stderr.read().decode(errors="replace").strip()
    return f"; it said: {text[-2000:]}" if text else ""


def _stop(child: subprocess.Popen) -> None:
    if child.poll() is None:
        child.terminate()
        try:
            child.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            child.kill()
            signals.reap_killed(child, STOP_TIMEOUT_S)
    child.stdout.close()

"""`SimulatedBus`: start, inspect and stop one simulated servo bus from Python.

The servos run in a child process (`sim.server`) behind a pty; `port` is the
path a vendor SDK's ``PortHandler`` opens. Every method here is a round trip
on the child's control pipe, so peeks see the same state the wire does.

Servos are ``{id: model}``, or ``(id, model[, baudrate])`` pairs when several
share an id or one runs at its own baud rate. Every servo starts with its
factory EEPROM but for its id and its baud rate (its own, else `baudrate`);
``factory=True`` makes `baudrate` default to the factory rate (Dynamixel X
57 600 bps, Feetech STS 1 Mbps) instead of 1 Mbps, so ``[(1, model), ...]``
are servos as they come out of the box.

The server process raises its own scheduling priority (``priority="auto"``: real-time
when permitted, else a negative nice, else normal; ``"normal"`` leaves it alone; see
`sim.priority`); `scheduling` says what it got. With ``"auto"`` this process also keeps the
host's cores awake while the bus runs (`sim.priority.hold_cores_awake`); `cores_awake` says
whether it could.

A figure's buses can share one process (`SimulatedBus.start_together`): each keeps its
own pty, servos and wire clock, and the process serves them all from one loop
(`sim.server.serve`), which on a machine with fewer cores than buses keeps every
request's arrival stamp on time where separate processes took turns for the cores.
`stop` then closes that bus's port, and the last one stops the process.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import subprocess
import sys
import threading
import time
from pathlib import Path

import anycrc

from sim.priority import CHOICES as PRIORITIES
from sim.priority import CoresAwake, Priority, hold_cores_awake, release_cores_awake
from sim.protocols import PROTOCOLS
from sim.server import FAULT_ALIASES, FAULTS, factory_baudrate, servo_specs
from sim.tables import model

_START_TIMEOUT_S = 30.0  # a cold interpreter on a loaded 2-core machine can be slow
_CALL_TIMEOUT_S = 10.0
#: How long `_ServerProcess.stop` waits for a control call in flight on another thread (its
#: reply is normally already in the pipe) before it kills the process to end that call.
_STOP_WAIT_S = 1.0
_EXIT_WAIT_S = 5.0  # for the server to end: once told to stop, once killed, once its pipe closed
# Strong references: a started bus whose object was dropped is still a running process.
_running: set[SimulatedBus] = set()


def running_buses() -> list[SimulatedBus]:
    """Buses started and not yet stopped (the test suite fails any test that leaks one)."""
    return [bus for bus in _running if bus.is_running]


class SimulatedBus:
    server_main = "sim"  # ``python -m <this> CONFIG``: a subclass may serve a BusServer subclass

    def __init__(self, protocol: str, servos, baudrate: int | None = None,
                 name: str = "bus", *, factory: bool = False, priority: str = "auto"):
        if protocol not in PROTOCOLS:
            raise ValueError(f"bus {name!r}: unknown protocol {protocol!r}; "
                             f"use one of {', '.join(PROTOCOLS)}")
        try:
            specs = servo_specs(servos)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"bus {name!r}: {exc}") from None
        if not specs:
            raise ValueError(f"bus {name!r}: no servos; give at least one id → model")
        if baudrate is None and factory:
            # Each servo at its own model's factory rate (Protocol 1.0: AX 1 Mbps, MX 57 600).
            try:
                rates = [own or factory_baudrate(protocol, m) for _, m, own in specs]
            except ValueError as exc:
                raise ValueError(f"bus {name!r}: {exc}") from None
            specs = [(i, m, own or rate) for (i, m, own), rate in zip(specs, rates, strict=True)]
            baudrate = factory_baudrate(protocol, specs[0][1])
        if baudrate is None:
            baudrate = 1_000_000
        if priority not in PRIORITIES:
            raise ValueError(f"bus {name!r}: priority {priority!r}: use one of "
                             f"{', '.join(PRIORITIES)}")
        if not isinstance(baudrate, int) or baudrate <= 0:
            raise ValueError(f"bus {name!r}: baudrate must be a positive integer, got {baudrate!r}")
        for servo_id, model_name, own in specs:
            if not isinstance(servo_id, int) or not 0 <= servo_id <= 252:
                raise ValueError(f"bus {name!r}: servo id {servo_id!r} is not an integer 0..252")
            try:
                model(model_name, protocol).baud_code(own or baudrate)
            except ValueError as exc:
                raise ValueError(f"bus {name!r}, servo {servo_id}: {exc}") from None
        self.protocol = protocol
        self.servos = specs  # (id, model, own baud rate or None), in bus order
        self.baudrate = baudrate
        self.name = name
        self.factory = factory
        self.priority = priority
        self.port: str | None = None
        #: What the server process got (`sim.priority.Priority`), once started.
        self.scheduling: Priority | None = None
        #: Whether the cores are kept awake while it runs (`sim.priority.hold_cores_awake`,
        #: held by this process with ``priority="auto"``), once started.
        self.cores_awake: CoresAwake | None = None
        self._server: _ServerProcess | None = None  # the process serving this bus
        self._index = 0  # this bus's place among the buses that process serves

    def __repr__(self) -> str:
        return (f"SimulatedBus({self.protocol!r}, {self.servos!r}, baudrate={self.baudrate}, "
                f"name={self.name!r}, factory={self.factory}, port={self.port!r})")

    @property
    def is_running(self) -> bool:
        return self._server is not None and self._server.proc.poll() is None

    @property
    def _proc(self) -> subprocess.Popen | None:
        """The server process (shared with the buses started together with this one)."""
        return None if self._server is None else self._server.proc

    @property
    def pid(self) -> int | None:
        """The server process's pid (the same for buses started together), once started."""
        return None if self._server is None else self._server.proc.pid

    def __enter__(self) -> SimulatedBus:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> SimulatedBus:
        if self.is_running:
            return self
        return self.start_together([self])[0]

    @classmethod
    def start_together(cls, buses: list[SimulatedBus]) -> list[SimulatedBus]:
        """Start `buses` (none started yet, all at one priority) in one server process,
        each with its own pty; returns them. A figure's buses on a small machine: see
        the module docstring."""
        if not buses:
            raise ValueError("start_together needs at least one SimulatedBus")
        for bus in buses:
            if bus.is_running:
                raise ValueError(f"bus {bus.name!r} is already running; start_together "
                                 "starts buses that are not")
        kinds = {(type(b).server_main, b.priority) for b in buses}
        if len(kinds) > 1:
            raise ValueError("buses started together share one process, so one server and "
                             f"one priority; got {sorted(kinds)}")
        (server_main, priority), = kinds
        specs = [{"protocol": b.protocol, "baudrate": b.baudrate, "servos": b.servos}
                 for b in buses]
        config = ({**specs[0], "priority": priority} if len(buses) == 1
                  else {"buses": specs, "priority": priority})
        server = _ServerProcess(server_main, config, [b.name for b in buses])
        for k, bus in enumerate(buses):
            bus._server, bus._index = server, k
            _running.add(bus)
        try:
            reply = server.receive(_START_TIMEOUT_S)
            if "error" in reply:
                bad = buses[reply.get("bus", 0)]
                raise ValueError(f"bus {bad.name!r}: {reply['error']}")
        except BaseException:
            server.stop()
            for bus in buses:
                bus._server = None
                _running.discard(bus)
            raise
        ports = reply.get("ports", [reply["port"]])
        scheduling = Priority(**reply["priority"]) if "priority" in reply else None
        awake = hold_cores_awake() if priority == "auto" else None
        server.holds_cores = bool(awake and awake.held)
        for bus, port in zip(buses, ports, strict=True):
            bus.port, bus.scheduling, bus.cores_awake = port, scheduling, awake
        return buses

    def stop(self) -> None:
        """Stop this bus: its server process, or, where it shares one (`start_together`)
        with buses still running, close this bus's port. Safe to call twice or on a bus
        that never started."""
        server, self._server = self._server, None
        _running.discard(self)
        if server is None:
            return
        server.users.discard(self._index)
        if server.users and server.proc.poll() is None:
            try:
                server.call("stop", self._index, _CALL_TIMEOUT_S)
            except (OSError, TimeoutError, RuntimeError):
                server.stop()
            return
        server.stop()

    # --- inspection and faults ---------------------------------------------------------------
    def peek(self, servo_id: int, field: str) -> int:
        return self._call("peek", servo_id=servo_id, field=field)

    def poke(self, servo_id: int, field: str, value: int) -> None:
        self._call("poke", servo_id=servo_id, field=field, value=int(value))

    def hand_move(self, servo_id: int, position_ticks: int) -> None:
        """Back-drive a servo whose torque is off (ValueError if it is on)."""
        self._call("hand_move", servo_id=servo_id, position_ticks=int(position_ticks))

    def move(self, servo_id: int, position_ticks: int | None = None, *,
             angle_deg: float | None = None) -> int:
        """Turn the horn by hand to `position_ticks` (present-position ticks), or `angle_deg`
        from the middle of the encoder's turn, as a person would: freely with torque off;
        with torque on against the motor, which pushes back (load and current rise; the
        overload shutdown fires after the model's overload time) while the hand holds it
        there, until `clear`. Returns the present position."""
        where = ({"position_ticks": int(position_ticks)} if position_ticks is not None
                 else {"angle_deg": angle_deg})
        return self._call("move", servo_id=servo_id, **where)

    def inject(self, fault: str, servo_id: int | None = None, **params) -> None:
        """A fault on one servo, or every servo of the bus (`servo_id` None). ``overload``,
        ``overheating`` and ``input_voltage`` are ``hardware_error`` of that kind (the
        torque goes off only if the servo's Shutdown mask has the bit).
        ``corrupt_request``: the servo receives requests with a bad checksum (Dynamixel
        answers CRC Error, Feetech nothing); ``supply_sag`` (``to_v``, ``volts_per_s``): its
        supply ramps down, and below Min Voltage Limit the input-voltage error rises;
        ``line_noise`` (``bit_error_rate``, whole bus only): bits flip on the wire, both
        ways. `clear_faults` ends them all."""
        if fault not in FAULTS + FAULT_ALIASES:
            raise ValueError(f"unknown fault {fault!r}; use one of "
                             f"{', '.join(FAULTS + FAULT_ALIASES)}")
        self._call("inject", fault=fault, servo_id=servo_id, **params)

    def plug(self, slot: int | None = None) -> None:
        """Plug in the servo in bus order `slot` (1-based, as `state` lists them; None:
        every one): it powers up and answers again. By slot, so that servos sharing an id
        (a bag of factory-fresh servos) can be connected one at a time."""
        self._call("plug", plugged=True, slot=slot)

    def unplug(self, slot: int | None = None) -> None:
        """Unplug the servo in bus order `slot` (None: every one): it hears and says nothing."""
        self._call("plug", plugged=False, slot=slot)

    def clear_faults(self, servo_id: int | None = None) -> None:
        """Clear absent/corrupt/delay/blocked faults and let go of a horn held by `move`. A
        latched hardware error stays: REBOOT (Dynamixel) or a brownout (power cycle) clears it."""
        self._call("clear_faults", servo_id=servo_id)

    clear = clear_faults

    def reset(self) -> None:
        """Make this a fresh bus on the same process and port: every servo as it started
        (factory EEPROM but for id and baud rate, RAM at the defaults, no latched error),
        every fault cleared, nothing queued, every counter zero. Tests share one bus this
        way; ValueError once its port is gone (``vanish_port``)."""
        self._call("reset")

    def ids(self) -> list[int]:
        """Every servo's live ID register, in bus order (an ID write shows here at once)."""
        return self._call("ids")

    def state(self) -> list[dict]:
        """Every servo in bus order: id, model, baud rate, the registers of interest
        (torque, mode, positions, load or current, temperature, limits ...), the latched
        hardware error bits and the faults injected."""
        return self._call("state")

    def stats(self) -> dict:
        """Packets and bytes each way, checksum errors, garbage bytes skipped, the
        simulated wire time in seconds (total, and of the last transaction), how late the
        replies were written, the process's CPU time and its scheduling now."""
        return self._call("stats")

    # --- control pipe ------------------------------------------------------------------------
    def _call(self, op: str, **args):
        if not self.is_running:
            raise RuntimeError(f"simulated bus {self.name!r} is not running; call start() first")
        reply = self._server.call(op, self._index if self._server.shared else None,
                                  _CALL_TIMEOUT_S, **args)
        if "error" in reply:
            kind = {"KeyError": KeyError, "TypeError": TypeError}.get(reply.get("type"), ValueError)
            raise kind(f"bus {self.name!r}: {reply['error']}")
        return reply["ok"]


class _ServerProcess:
    """One ``python -m sim`` child and its control pipe, serving one bus or several."""

    def __init__(self, server_main: str, config: dict, names: list[str]):
        # The server needs the standard library, `sim` and anycrc alone, so it starts
        # without `site` (-S: no .pth files, no editable install's import finder), on a
        # path of this repository and anycrc's folder: it starts on less CPU, and the
        # tests start some 600 servers.
        root = str(Path(__file__).resolve().parent.parent)
        crc = str(Path(anycrc.__file__).resolve().parent.parent)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            p for p in (root, crc, os.environ.get("PYTHONPATH")) if p))
        self.names = names
        self.shared = len(names) > 1
        self.users = set(range(len(names)))  # the buses not stopped yet
        self.proc = subprocess.Popen([sys.executable, "-S", "-m", server_main,
                                      json.dumps(config)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, bufsize=0,
                                     env=env)
        self._pending = b""
        self.holds_cores = False  # this server's share of `sim.priority.hold_cores_awake`
        # One control exchange (a line out, its reply in) at a time, whichever thread asks:
        # two threads' calls would otherwise take each other's replies, and `stop` closing
        # the pipes beneath a call in flight left that call reading a closed descriptor,
        # whose number the next bus's pipe then reuses (it took that bus's start reply).
        self._lock = threading.Lock()

    @property
    def name(self) -> str:
        return ", ".join(repr(n) for n in self.names)

    def call(self, op: str, bus: int | None, timeout_s: float, **args) -> dict:
        message = {"op": op, **args}
        if bus is not None:
            message["bus"] = bus
        with self._lock:
            if self.proc.stdin.closed:
                raise RuntimeError(f"simulated bus {self.name} is stopped")
            self.proc.stdin.write((json.dumps(message) + "\n").encode())
            return self.receive(timeout_s)

    def receive(self, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._pending:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError(f"simulated bus {self.name} did not answer in {timeout_s} s")
            chunk = os.read(fd, 65536)
            if not chunk:
                try:
                    code = self.proc.wait(timeout=_EXIT_WAIT_S)
                except subprocess.TimeoutExpired:  # its wait lock taken (see `stop`)
                    code = "unknown"
                raise RuntimeError(f"simulated bus {self.name} exited (code {code})")
            self._pending += chunk
        line, self._pending = self._pending.split(b"\n", 1)
        return json.loads(line)

    def stop(self) -> None:
        if self.holds_cores:
            self.holds_cores = False
            release_cores_awake()
        proc = self.proc
        locked = self._lock.acquire(timeout=_STOP_WAIT_S)
        if not locked:
            # A call in flight on another thread, its reply not coming: killed, the
            # process's pipe ends, and that call ends on it ("exited").
            proc.kill()
            locked = self._lock.acquire(timeout=_CALL_TIMEOUT_S)
        try:
            if proc.poll() is None:
                try:
                    proc.stdin.write(b'{"op": "stop"}\n')
                    proc.wait(timeout=_EXIT_WAIT_S)
                except (OSError, ValueError, subprocess.TimeoutExpired):
                    proc.kill()
                    # Bounded too: a stop signal raised inside an earlier `poll` of this
                    # process can leave its wait lock taken, and a wait without a timeout
                    # would then never return. Killed, the process is gone either way.
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        proc.wait(timeout=_EXIT_WAIT_S)
            if locked:  # never beneath a call still reading them
                for stream in (proc.stdin, proc.stdout):
                    stream.close()
        finally:
            if locked:
                self._lock.release()

"""Simulator throughput: 20-servo SYNC_WRITE + SYNC_READ cycles per second, and where the time goes.

The client is the real `dynamixel_sdk` through the pty, as a user's loop would drive it:
write 20 goal positions, read 20 present positions, repeat. The baseline is the wire
limit for the same traffic (10 bits per byte at the baud rate, Return Delay Time 0);
``ratio_*`` is the median of `RUNS` runs and ``load_avg_1min`` the machine's load when
the section ran. The section also times a sync read after a quiet line (``idle_read_*``),
runs the stock SDKs as outside clients against ``spatialkey sim serve`` on a machine it
loads itself (`driver.bench._load.machine_load`; ``outside_*``, at ``--priority auto`` and
``normal``), runs a client that flushes its output after each write (`flushing_client`,
``flush_*``), and isolates the simulator's own CPU per cycle (``server_cpu_*``).

What each figure means, and the figures measured, are on the benchmarks page
(docs/benchmarks.md, "sim"); why the simulator is built the way these figures ask, in
docs/design/simulator-timing.md.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import time

from driver.bench._children import kill

NAME = "sim"
TITLE = "Simulated bus: 20-servo sync write + sync read cycles"

SERVO_COUNT = 20
RUNS = 5
GOAL_POSITION, PRESENT_POSITION, RETURN_DELAY_TIME = 116, 132, 9
#: Protocol 2.0 PING of ID 1 and its status (10 + 14 bytes on the wire).
_PING = bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E")
_PONG_BYTES = 14
IDLE_TRIES = 5
IDLES_S = (0.0, 0.1, 1.5, 10.0)
SDK_TIMEOUT_BASE_MS = 2 * 16 + 2  # both SDKs: 2 x LATENCY_TIMER + 2 ms, plus the bytes


def wire_limit_cycles_per_s(baudrate: int, servo_count: int = SERVO_COUNT) -> float:
    write_bytes = 14 + servo_count * (1 + 4)
    read_bytes = (14 + servo_count) + servo_count * (11 + 4)
    return baudrate / (10 * (write_bytes + read_bytes))


@contextlib.contextmanager
def _client(ids, model: str, baudrate: int, priority: str = "auto"):
    """A simulated bus and an SDK client on it, Return Delay Time 0 on every servo."""
    from dynamixel_sdk import PacketHandler, PortHandler

    from sim import SimulatedBus

    with SimulatedBus("dynamixel2", {i: model for i in ids}, baudrate=baudrate,
                      name="bench", priority=priority) as bus:
        port = PortHandler(bus.port)
        if not (port.openPort() and port.setBaudRate(baudrate)):
            raise OSError(f"bench: could not open simulated port {bus.port} at {baudrate} baud")
        ph = PacketHandler(2.0)
        try:
            for i in ids:
                ph.write1ByteTxRx(port, i, RETURN_DELAY_TIME, 0)
            yield bus, port, ph
        finally:
            port.closePort()


def _sync_read_6(reps: int) -> tuple[float, float]:
    """(fastest, median) seconds of a 6-servo sync read at 1 Mbps, client side."""
    from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead

    ids = range(1, 7)
    with _client(ids, "XL430-W250", 1_000_000) as (_, port, ph):
        reader = GroupSyncRead(port, ph, PRESENT_POSITION, 4)
        for i in ids:
            reader.addParam(i)
        times = []
        for _ in range(reps):
            start = time.perf_counter()
            if reader.txRxPacket() == COMM_SUCCESS:
                times.append(time.perf_counter() - start)
    return min(times), statistics.median(times)


def _measure(baudrate: int, duration_s: float, runs: int, priority: str = "auto",
             failures_allowed: float = 0.5) -> list[dict]:
    """`runs` runs of write+read cycles on one bus: per run cycles/s and the per-cycle split."""
    from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite

    ids = range(1, SERVO_COUNT + 1)
    results = []
    with _client(ids, "XM430-W350", baudrate, priority) as (bus, port, ph):
        writer = GroupSyncWrite(port, ph, GOAL_POSITION, 4)
        reader = GroupSyncRead(port, ph, PRESENT_POSITION, 4)
        for i in ids:
            writer.addParam(i, list((2048).to_bytes(4, "little")))
            reader.addParam(i)
        for _ in range(runs):
            before = bus.stats()
            cycles, failures = 0, 0
            cpu0, start = time.process_time(), time.perf_counter()
            while time.perf_counter() - start < duration_s:
                writer.txPacket()
                failures += reader.txRxPacket() != COMM_SUCCESS
                cycles += 1
            elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu0
            after = bus.stats()
            if failures > cycles * failures_allowed:  # some time out on a loaded machine
                raise RuntimeError(f"bench: {failures} of {cycles} sync reads failed at "
                                   f"{baudrate} baud")

            def per_cycle_us(key: str, a=after, b=before, n=cycles) -> float:
                return (a[key] - b[key]) / n * 1e6

            wall_us = elapsed / cycles * 1e6
            wire_us, late_us = per_cycle_us("wire_time_s"), per_cycle_us("end_late_total_s")
            results.append({"cycles_per_s": cycles / elapsed, "wall": wall_us, "wire": wire_us,
                            "server_late": late_us, "line_idle": wall_us - wire_us - late_us,
                            "server_cpu": per_cycle_us("cpu_s"),
                            "client_cpu": cpu / cycles * 1e6, "failed_reads": failures / cycles})
    return results


def pty_handover_us(reps: int, baudrate: int = 4_000_000) -> float:
    """One pty hand-over (µs), median: raw PING round trips less their wire time, halved."""
    import serial

    from sim import SimulatedBus

    wire_s = (len(_PING) + _PONG_BYTES) * 10 / baudrate
    times = []
    with SimulatedBus("dynamixel2", {1: "XL430-W250"}, baudrate=baudrate, name="bench") as bus:
        bus.poke(1, "return_delay_time", 0)
        with serial.Serial(bus.port, baudrate, timeout=1.0) as port:
            for _ in range(reps):
                start = time.perf_counter()
                port.write(_PING)
                if len(port.read(_PONG_BYTES)) == _PONG_BYTES:
                    times.append(time.perf_counter() - start)
    return max(0.0, (statistics.median(times) - wire_s) / 2) * 1e6


def server_cpu_per_cycle_s(cycles: int) -> float:
    import struct

    from sim.protocols import dynamixel2 as dx
    from sim.server import BusServer

    ids = range(1, SERVO_COUNT + 1)
    server = BusServer("dynamixel2", {i: "XM430-W350" for i in ids}, 1_000_000)
    for s in server.servos.values():
        s.set("return_delay_time", 0)
        s.set("torque_enable", 1)

    def sync_write(k: int) -> bytes:  # goals that keep every servo moving
        goals = b"".join(bytes([i]) + struct.pack("<i", 1000 + (k * 37 + i * 101) % 2000)
                         for i in ids)
        return dx.encode(dx.BROADCAST_ID, dx.SYNC_WRITE, struct.pack("<HH", GOAL_POSITION, 4) + goals)

    sync_read = dx.encode(dx.BROADCAST_ID, dx.SYNC_READ,
                          struct.pack("<HH", PRESENT_POSITION, 4) + bytes(ids))
    writes = [sync_write(k) for k in range(16)]
    period_s = 1 / wire_limit_cycles_per_s(1_000_000)
    t0_s = server.clock()  # from the server's own clock: a time before it would not move them
    start = time.process_time()
    for k in range(cycles):
        now_s = t0_s + k * period_s  # simulated time advances one wire cycle per cycle
        server.receive(writes[k % len(writes)], now_s)
        server.receive(sync_read, now_s)
        server.outbox.clear()
    return (time.process_time() - start) / cycles


def _far_goals(ids, k: int) -> bytes:
    import struct

    from sim.protocols import dynamixel2 as dx

    goals = b"".join(bytes([i]) + struct.pack("<i", 1000 + 2000 * (k % 2) + 10 * i) for i in ids)
    return dx.encode(dx.BROADCAST_ID, dx.SYNC_WRITE, struct.pack("<HH", GOAL_POSITION, 4) + goals)


def idle_read_cpu_s(idle_s: float, tries: int = IDLE_TRIES) -> float:
    """The simulator's CPU (s) for a 20-servo sync read `idle_s` after a sync write of far
    goals, in process with its clock injected: the least of `tries` fresh buses."""
    import struct

    from sim.protocols import dynamixel2 as dx
    from sim.server import BusServer

    ids = range(1, SERVO_COUNT + 1)
    read = dx.encode(dx.BROADCAST_ID, dx.SYNC_READ,
                     struct.pack("<HH", PRESENT_POSITION, 4) + bytes(ids))
    best = float("inf")
    for k in range(tries):
        server = BusServer("dynamixel2", {i: "XM430-W350" for i in ids}, 1_000_000,
                           clock=lambda: 0.0)
        for s in server.servos.values():
            s.set("return_delay_time", 0)
            s.set("torque_enable", 1)
        server.receive(_far_goals(ids, k), 0.0)
        start = time.process_time()
        server.receive(read, 0.0002 + idle_s)
        best = min(best, time.process_time() - start)
    return best


def idle_read_wall(pause_s: float, reps: int) -> tuple[list[float], int, float]:
    """Client-side seconds of a 20-servo GroupSyncRead `pause_s` after a GroupSyncWrite of
    far goals, `reps` times, with the SDK's default timeout: (times of the reads that
    answered, failures, that timeout in s)."""
    import dynamixel_sdk.port_handler as sdk_port
    from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite

    ids = range(1, SERVO_COUNT + 1)
    saved, sdk_port.LATENCY_TIMER = sdk_port.LATENCY_TIMER, 16
    times, failures = [], 0
    try:
        with _client(ids, "XM430-W350", 1_000_000) as (bus, port, ph):
            for i in ids:
                bus.poke(i, "torque_enable", 1)
            reader = GroupSyncRead(port, ph, PRESENT_POSITION, 4)
            for i in ids:
                reader.addParam(i)
            for k in range(reps):
                writer = GroupSyncWrite(port, ph, GOAL_POSITION, 4)
                for i in ids:
                    writer.addParam(i, list((1000 + 2000 * (k % 2) + 10 * i).to_bytes(4, "little")))
                writer.txPacket()
                time.sleep(pause_s)
                start = time.perf_counter()
                if reader.txRxPacket() == COMM_SUCCESS:
                    times.append(time.perf_counter() - start)
                else:
                    failures += 1
                    time.sleep(0.1)  # let a late reply drain before the next write
                    port.clearPort()
            timeout_ms = port.tx_time_per_byte * 15 * SERVO_COUNT + SDK_TIMEOUT_BASE_MS
    finally:
        sdk_port.LATENCY_TIMER = saved
    return times, failures, timeout_ms / 1e3


#: The outside clients: protocol, SDK, its PacketHandler's argument, model, Goal Position
#: and Present Position addresses, their size, Return Delay Time's address.
OUTSIDE = {
    "dxl": ("dynamixel2", "dynamixel_sdk", 2.0, "XM430-W350", 116, 132, 4, 9),
    "sts": ("feetech-sts", "scservo_sdk", 0, "STS3215", 42, 56, 2, 7),
}
OUTSIDE_BAUD = 1_000_000
OUTSIDE_PAUSE_S = 0.01  # between cycles: a user's loop at about 60 Hz
OUTSIDE_BLOCKS = 3  # blocks of each priority, interleaved: auto, normal, auto, ...
OUTSIDE_CYCLES = 100  # per block
PRIORITIES = ("auto", "normal")


@contextlib.contextmanager
def _sim_serves(specs):
    """``spatialkey sim serve`` of `SERVO_COUNT` servos for each (protocol, model, priority,
    control socket) of `specs`, as an outside user starts it, all started together: their
    port paths, in order, while they run."""
    import select
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        p for p in (root, os.environ.get("PYTHONPATH")) if p))
    procs = []
    try:
        for protocol, model, priority, control in specs:
            command = [sys.executable, "-m", "driver.cli", "sim", "serve", "--protocol",
                       protocol, "--baud", str(OUTSIDE_BAUD), "--priority", priority,
                       "--control", control,
                       *(f"--servo={i}:{model}" for i in range(1, SERVO_COUNT + 1))]
            procs.append(subprocess.Popen(command, stdin=subprocess.DEVNULL,
                                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                          env=env))
        ports = []
        end_s = time.monotonic() + 60.0
        for proc in procs:
            if not select.select([proc.stdout], [], [], max(0.0, end_s - time.monotonic()))[0]:
                raise RuntimeError("bench: sim serve did not report its port within 60 s")
            line = proc.stdout.readline().decode().split()
            if len(line) != 2:
                raise RuntimeError(f"bench: sim serve exited (code {proc.wait()}) before its port")
            ports.append(line[1])
        yield ports
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                kill(proc)
            proc.stdout.close()


class _Outside:
    """An outside client of one `sim serve`: the SDK's own PortHandler, GroupSyncWrite and
    GroupSyncRead with their default timeouts, nothing of ours on the client side."""

    def __init__(self, sdk_key: str, port_path: str, control: str):
        import importlib

        from driver.simcontrol import SimControl

        protocol, sdk_name, handler_arg, _, goal, present, size, delay = OUTSIDE[sdk_key]
        self.sdk = sdk = importlib.import_module(sdk_name)
        self.port = sdk.PortHandler(port_path)
        if not (self.port.openPort() and self.port.setBaudRate(OUTSIDE_BAUD)):
            raise OSError(f"bench: could not open {port_path}")
        self.ph = sdk.PacketHandler(handler_arg)
        self.goal, self.size = goal, size
        self.ids = range(1, SERVO_COUNT + 1)
        for i in self.ids:  # Return Delay Time 0, as LeRobot sets it; retried, as a user would
            for _ in range(10):
                if self.ph.write1ByteTxRx(self.port, i, delay, 0)[1] == sdk.COMM_SUCCESS:
                    break
        self.reader = sdk.GroupSyncRead(self.port, self.ph, present, size)
        for i in self.ids:
            self.reader.addParam(i)
        self.control = SimControl(control)
        for i in self.ids:  # holding their goals, so every read catches up a motion
            self.control.poke(i, "torque_enable", 1)
        # The SDKs' own reply timeout for this read: the replies' bytes plus 2 x 16 + 2 ms.
        reply_bytes = (11 if protocol == "dynamixel2" else 6) + size
        self.timeout_ms = (self.port.tx_time_per_byte * reply_bytes * SERVO_COUNT
                           + SDK_TIMEOUT_BASE_MS)
        request_bytes = (14 if protocol == "dynamixel2" else 8) + SERVO_COUNT
        self.wire_ms = (request_bytes + reply_bytes * SERVO_COUNT) * 10 / OUTSIDE_BAUD * 1e3
        self.scheduling = self._stats()["scheduling"]

    def _stats(self) -> dict:
        return self.control.request("stats")["buses"]["bus"]

    def cycle(self, k: int) -> dict:
        """One sync write of goals and one sync read of present position, timed."""
        sdk = self.sdk
        writer = sdk.GroupSyncWrite(self.port, self.ph, self.goal, self.size)
        for i in self.ids:
            goal = 1000 + 2000 * (k % 2) + 10 * i if self.size == 4 else 1000 + 100 * (k % 2) + i
            writer.addParam(i, list(goal.to_bytes(self.size, "little")))
        writer.txPacket()
        start = time.perf_counter()
        ok = self.reader.txRxPacket() == sdk.COMM_SUCCESS
        wall_s = time.perf_counter() - start
        waiting = 0 if ok else self.port.getBytesAvailable()
        # The SDK's deadline runs from just after it wrote the request (setPacketTimeout,
        # on its time.time() clock, in ms), moved onto the simulator's monotonic clock.
        sent_s = self.port.packet_start_time / 1e3 - (time.time() - time.perf_counter())
        stats = self._stats()  # answered between transactions: this read's replies are out
        request_s, reply_s = stats["last_request_s"], stats["last_reply_s"]
        seen = (request_s is not None and reply_s is not None and request_s >= start
                and reply_s >= request_s)
        inf = float("inf")
        # From the SDK's write to the simulator's last reply on the pty, against the SDK's
        # deadline; split where the simulator read the request: before it the pty's kernel
        # worker and the simulator's wakeup, after it the wire and the simulator's lateness.
        # Not counted: this client off the core before its write or after the replies.
        written_s = reply_s - sent_s if seen else inf
        before_s = max(0.0, request_s - sent_s) if seen else inf
        own_s = reply_s - request_s if seen else inf
        if not ok:  # a late reply must not answer the next read
            time.sleep(0.05)
            self.port.ser.reset_input_buffer()
        return {"ok": ok, "wall_ms": wall_s * 1e3, "written_ms": written_s * 1e3,
                "request_ms": before_s * 1e3, "own_ms": own_s * 1e3, "waiting": waiting}

    def close(self) -> None:
        self.control.close()
        self.port.closePort()


def outside_clients_loaded(blocks: int, cycles: int, quick: bool = False) -> dict:
    """Both SDKs' outside clients against ``sim serve`` at each priority, interleaved in
    blocks, while `machine_load` loads the machine (started once the simulators run: their
    start is not what is measured): per SDK and priority, the reads, the
    SDK's timeouts (and how many of them had the reply already waiting), the reads whose
    replies the simulator had not all written by the SDK's deadline, and reply times."""
    import tempfile

    from driver.bench._load import machine_load

    figures: dict[str, float] = {}
    load = machine_load(1, hog=False) if quick else machine_load()
    with tempfile.TemporaryDirectory(prefix="skb") as tmp:
        runs = [(sdk_key, priority, os.path.join(tmp, f"{sdk_key}-{priority}.sock"))
                for sdk_key in OUTSIDE for priority in PRIORITIES]
        with _sim_serves([(OUTSIDE[k][0], OUTSIDE[k][3], p, c) for k, p, c in runs]) as ports, \
                load as load_procs:
            figures["loaded_load_procs"] = load_procs
            served = {(k, p): (port, c) for (k, p, c), port in zip(runs, ports, strict=True)}
            for sdk_key in OUTSIDE:
                figures.update(_outside_figures(sdk_key, served, blocks, cycles))
            figures["loaded_load_avg_1min"] = os.getloadavg()[0]
    return figures


def _outside_figures(sdk_key: str, served: dict, blocks: int, cycles: int) -> dict:
    """`outside_clients_loaded`'s figures of one SDK, its clients on the `served`
    simulators ({(sdk_key, priority): (port, control socket)})."""
    figures: dict[str, float] = {}
    with contextlib.ExitStack() as stack:
        clients = {}
        for priority in PRIORITIES:
            clients[priority] = _Outside(sdk_key, *served[sdk_key, priority])
            stack.callback(clients[priority].close)
        rows: dict[str, list[dict]] = {p: [] for p in PRIORITIES}
        for b in range(blocks):
            for priority in PRIORITIES:
                client = clients[priority]
                rows[priority] += [client.cycle(b * cycles + k) for k in range(cycles)]
                time.sleep(OUTSIDE_PAUSE_S)
        for priority, got in rows.items():
            timeout_ms = clients[priority].timeout_ms
            answered = sorted(r["wall_ms"] for r in got if r["ok"])
            written = sorted(r["written_ms"] for r in got)
            key = f"outside_{sdk_key}_{priority}"
            figures.update({
                f"{key}_reads": len(got),
                f"{key}_sdk_timeouts": sum(not r["ok"] for r in got),
                f"{key}_sdk_timeouts_reply_waiting": sum(
                    not r["ok"] and r["waiting"] > 0 for r in got),
                f"{key}_sim_misses": sum(w > timeout_ms for w in written),
                f"{key}_p99_ms": _quantile(answered, 0.99),
                f"{key}_worst_ms": answered[-1] if answered else float("nan"),
                f"{key}_written_p99_ms": _quantile(written, 0.99),
                f"{key}_written_fastest_ms": written[0],
                f"{key}_written_worst_ms": written[-1],
                f"{key}_request_worst_ms": max(r["request_ms"] for r in got),
                f"{key}_own_worst_ms": max(r["own_ms"] for r in got),
                f"{key}_own_fastest_ms": min(r["own_ms"] for r in got),
                f"{key}_realtime": float(clients[priority].scheduling.startswith("SCHED_")),
            })
        figures[f"outside_{sdk_key}_timeout_ms"] = clients["auto"].timeout_ms
        figures[f"outside_{sdk_key}_wire_ms"] = clients["auto"].wire_ms
    return figures


def ratio_4mbps_loaded(runs: int, duration_s: float, quick: bool = False) -> dict:
    """The 4 Mbps cycle rate's ratio to the wire limit while `machine_load` runs, for the
    simulator at each priority, interleaved run by run."""
    from driver.bench._load import machine_load

    limit = wire_limit_cycles_per_s(4_000_000)
    got: dict[str, list[dict]] = {p: [] for p in PRIORITIES}
    with machine_load(1, hog=False) if quick else machine_load():
        for _ in range(runs):
            for priority in PRIORITIES:
                # Loaded, most reads may time out: the figure says so, the run goes on.
                got[priority] += _measure(4_000_000, duration_s, 1, priority, failures_allowed=1.0)
    figures = {}
    for priority, results in got.items():
        results.sort(key=lambda r: r["cycles_per_s"])
        median = results[len(results) // 2]
        figures.update({
            f"ratio_4mbps_loaded_{priority}": median["cycles_per_s"] / limit,
            f"ratio_4mbps_loaded_{priority}_min": results[0]["cycles_per_s"] / limit,
            f"ratio_4mbps_loaded_{priority}_max": results[-1]["cycles_per_s"] / limit,
            f"server_late_us_per_cycle_4mbps_loaded_{priority}": median["server_late"],
            f"line_idle_us_per_cycle_4mbps_loaded_{priority}": median["line_idle"],
        })
    return figures


#: The flushing client: Protocol 1.0 at 1 Mbps, the four servos pypot's users ran.
FLUSH_SERVOS = {1: "AX-12A", 2: "MX-28", 3: "AX-18A", 4: "MX-64"}
FLUSH_ROUNDS = 200
FLUSH_PAUSE_S = 0.005  # between rounds: a user's loop
TORQUE_ENABLE_1 = 24  # Protocol 1.0's Torque Enable
REPLY_GOAL_S = 0.001  # a reply within the servo's Return Delay Time + 1 ms


def flushing_client(rounds: int) -> dict:
    """A client that flushes its port both ways before every packet, as pypot's DxlIO does
    (pyserial's ``reset_input_buffer`` / ``reset_output_buffer``: ``tcflush`` TCIFLUSH and
    TCOFLUSH), against a Protocol 1.0 bus of `FLUSH_SERVOS`: each round a SYNC WRITE of
    Torque Enable (no reply, so the next flush follows at once), then a READ of it from
    servo 1, waited for as pyax12 does (until its bytes are in, up to 100 ms).

    ``lost``: SYNC WRITEs the simulator never received (its packet count); ``wrong``:
    reads that did not see the value written; ``reply_*``: the READ's reply, from the
    client's write to its last byte in the client's port, less the wire and the servo's
    Return Delay Time (what the client sees of the host: both pty hand-overs and its own
    wakeup); ``sim_late_*``: from the simulator's read of the request to its write of the
    reply, less the same (what the simulator adds); ``request_*``: from the client's write
    to the simulator's read of the request (the pty's hand-over in)."""
    import serial

    from sim import SimulatedBus
    from sim.protocols import dynamixel1 as d1

    ids = sorted(FLUSH_SERVOS)
    read = d1.encode(1, d1.READ, bytes([TORQUE_ENABLE_1, 1]))
    reply_bytes = 6 + 1  # header, id, length, error, one byte, checksum
    lost = wrong = 0
    replies_s, sim_late_s, requests_s = [], [], []
    with SimulatedBus("dynamixel1", FLUSH_SERVOS, baudrate=1_000_000, name="flush") as bus:
        rdt_s = 2e-6 * bus.peek(1, "return_delay_time")
        wire_s = (len(read) + reply_bytes) * 10 / 1_000_000
        with serial.Serial(bus.port, 1_000_000, timeout=0.1) as port:
            start_in = bus.stats()["packets_in"]
            for k in range(rounds):
                value = k % 2
                port.reset_input_buffer()
                port.reset_output_buffer()
                port.write(d1.encode(d1.BROADCAST_ID, d1.SYNC_WRITE, bytes(
                    [TORQUE_ENABLE_1, 1, *(b for i in ids for b in (i, value))])))
                port.reset_input_buffer()
                port.reset_output_buffer()
                sent_s = time.perf_counter()
                port.write(read)
                got = b""
                while len(got) < reply_bytes and time.perf_counter() - sent_s < 0.1:
                    got += port.read(port.in_waiting or 1)
                in_s = time.perf_counter()
                stats = bus.stats()
                if len(got) < reply_bytes or got[5] != value:
                    wrong += 1
                if len(got) >= reply_bytes and stats["last_reply_s"] is not None:
                    replies_s.append(in_s - sent_s - wire_s - rdt_s)
                    sim_late_s.append(stats["last_reply_s"] - stats["last_request_s"]
                                      - wire_s - rdt_s)
                    requests_s.append(stats["last_request_s"] - sent_s)
                time.sleep(FLUSH_PAUSE_S)
            received = bus.stats()["packets_in"] - start_in
    lost = 2 * rounds - received  # a READ lost shows as a wrong read too
    replies_s.sort()
    sim_late_s.sort()
    return {"rounds": rounds, "lost": lost, "wrong": wrong,
            "reply_p99_ms": _quantile(replies_s, 0.99) * 1e3,
            "reply_worst_ms": replies_s[-1] * 1e3 if replies_s else float("nan"),
            "sim_late_p99_ms": _quantile(sim_late_s, 0.99) * 1e3,
            "sim_late_worst_ms": sim_late_s[-1] * 1e3 if sim_late_s else float("nan"),
            "request_worst_ms": max(requests_s, default=float("nan")) * 1e3,
            "rdt_ms": rdt_s * 1e3}


def flushing_client_figures(rounds: int, quick: bool = False) -> dict:
    """`flushing_client` on the machine as it is, then under `machine_load`."""
    from driver.bench._load import machine_load

    figures = {f"flush_{k}": v for k, v in flushing_client(rounds).items()}
    with machine_load(1, hog=False) if quick else machine_load() as procs:
        figures["flush_loaded_procs"] = procs
        figures.update({f"flush_loaded_{k}": v for k, v in flushing_client(rounds).items()})
        figures["flush_loaded_load_avg_1min"] = os.getloadavg()[0]
    return figures


def _quantile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return float("nan")
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


def run(quick: bool = False) -> dict:
    duration_s, runs = (0.1, 3) if quick else (0.5, RUNS)
    figures: dict[str, float] = {"load_avg_1min": os.getloadavg()[0]}
    cpu_s = server_cpu_per_cycle_s(50 if quick else 500)
    figures["server_cpu_per_cycle_us"] = cpu_s * 1e6
    for baudrate, label in ((1_000_000, "1mbps"), (4_000_000, "4mbps")):
        results = sorted(_measure(baudrate, duration_s, runs), key=lambda r: r["cycles_per_s"])
        median = results[len(results) // 2]
        limit = wire_limit_cycles_per_s(baudrate)
        figures[f"cycles_per_s_{label}"] = median["cycles_per_s"]
        figures[f"wire_limit_per_s_{label}"] = limit
        figures[f"ratio_{label}"] = median["cycles_per_s"] / limit
        figures[f"ratio_{label}_min"] = results[0]["cycles_per_s"] / limit
        figures[f"ratio_{label}_max"] = results[-1]["cycles_per_s"] / limit
        for part in ("wall", "wire", "server_late", "line_idle", "server_cpu", "client_cpu"):
            figures[f"{part}_us_per_cycle_{label}"] = median[part]
        figures[f"failed_read_share_{label}"] = median["failed_reads"]
        figures[f"server_cpu_share_{label}"] = cpu_s * limit
    figures["pty_handover_us"] = pty_handover_us(30 if quick else 200)
    fastest_s, median_s = _sync_read_6(30 if quick else 200)
    theory_s = ((14 + 6) + 6 * 15) * 10 / 1_000_000
    figures.update(sync_read_6_theory_ms=theory_s * 1e3, sync_read_6_fastest_ms=fastest_s * 1e3,
                   sync_read_6_median_ms=median_s * 1e3)
    for idle_s in IDLES_S:
        figures[f"idle_read_cpu_us_after_{idle_s:g}s"] = idle_read_cpu_s(idle_s) * 1e6
    pause_s, reps = (0.2, 2) if quick else (1.5, 3)
    times, failures, timeout_s = idle_read_wall(pause_s, reps)
    figures.update(
        idle_read_pause_s=pause_s,
        idle_read_wire_ms=((14 + SERVO_COUNT) + SERVO_COUNT * 15) * 10 / 1_000_000 * 1e3,
        idle_read_fastest_ms=min(times, default=float("nan")) * 1e3,
        idle_read_worst_ms=max(times, default=float("nan")) * 1e3,
        idle_read_sdk_timeout_ms=timeout_s * 1e3, idle_read_failures=failures)
    figures["load_avg_1min_end"] = os.getloadavg()[0]
    # Loaded (a quick run: one burner, to check the figures, not the load).
    figures.update(ratio_4mbps_loaded(*((1, 0.2) if quick else (3, 0.5)), quick=quick))
    figures.update(outside_clients_loaded(*((1, 15) if quick else (OUTSIDE_BLOCKS,
                                                                   OUTSIDE_CYCLES)),
                                          quick=quick))
    figures.update(flushing_client_figures(40 if quick else FLUSH_ROUNDS, quick=quick))
    figures["ratio"] = figures["ratio_1mbps"]
    return figures


def headline(f: dict):
    from driver.bench import Headline, at_least, at_most, detail

    rate = Headline(
        f"{SERVO_COUNT}-servo sync write + sync read at 4 Mbps", f["cycles_per_s_4mbps"],
        "cycles/s", baseline=f["wire_limit_per_s_4mbps"], baseline_name="the wire limit",
        ratio=f["ratio_4mbps"], ratio_name="of the wire limit",
        goal=at_least(0.8, on="ratio", source="the simulator keeps up with the wire"),
        details=[
            detail("ratio at 4 Mbps over the runs, min – max",
                   f"{f['ratio_4mbps_min']:.2f} – {f['ratio_4mbps_max']:.2f}"),
            detail("at 1 Mbps: cycles/s, of the wire limit",
                   f"{f['cycles_per_s_1mbps']:,.0f} ({f['ratio_1mbps']:.2f})"),
            detail("a cycle at 4 Mbps: wire / simulator late / line idle",
                   f"{f['wire_us_per_cycle_4mbps']:.0f} / {f['server_late_us_per_cycle_4mbps']:.0f}"
                   f" / {f['line_idle_us_per_cycle_4mbps']:.0f} µs"),
            detail("simulator CPU per cycle (in process)", f["server_cpu_per_cycle_us"], "µs"),
            detail("load average, start / end",
                   f"{f['load_avg_1min']:.1f} / {f['load_avg_1min_end']:.1f}"),
            detail(f"loaded ({f['loaded_load_procs']:.0f} burners, load average "
                   f"{f['loaded_load_avg_1min']:.1f}): ratio at 4 Mbps, --priority auto / normal",
                   f"{f['ratio_4mbps_loaded_auto']:.2f} / {f['ratio_4mbps_loaded_normal']:.2f}"),
        ])
    idle = Headline(
        f"{SERVO_COUNT}-servo reads after {f['idle_read_pause_s']:g} s idle that missed the SDK's "
        "default timeout", f["idle_read_failures"], "",
        goal=at_most(0, source="outside clients' timeouts met"),
        details=[detail("fastest / slowest answered read",
                        f"{f['idle_read_fastest_ms']:.1f} / {f['idle_read_worst_ms']:.1f} ms "
                        f"(timeout {f['idle_read_sdk_timeout_ms']:.0f} ms, wire "
                        f"{f['idle_read_wire_ms']:.1f} ms)")])
    reads = sum(f[f"outside_{k}_auto_reads"] for k in OUTSIDE)

    def per_sdk(k: str, priority: str) -> str:
        key = f"outside_{k}_{priority}"
        return (f"{f[key + '_sim_misses']:.0f} of {f[key + '_reads']:.0f} past the "
                f"{f[f'outside_{k}_timeout_ms']:.0f} ms timeout; SDK timeouts "
                f"{f[key + '_sdk_timeouts']:.0f}; send to last reply written p99 / worst "
                f"{f[key + '_written_p99_ms']:.1f} / {f[key + '_written_worst_ms']:.1f} ms "
                f"(worst until the simulator read the request {f[key + '_request_worst_ms']:.1f}"
                f" ms, from there {f[key + '_own_worst_ms']:.1f} ms, from the SDK's write); "
                f"answered p99 / worst {f[key + '_p99_ms']:.1f} / {f[key + '_worst_ms']:.1f} ms")

    sdks = {"dxl": "dynamixel_sdk", "sts": "scservo_sdk"}
    outside = Headline(
        f"outside clients' {SERVO_COUNT}-servo sync reads answered past the SDK's default "
        "timeout, machine loaded", sum(f[f"outside_{k}_auto_sim_misses"] for k in OUTSIDE),
        f"of {reads:.0f}", goal=at_most(0, source="outside clients' default "
                                               "timeouts met on a loaded machine"),
        details=[
            *(detail(f"{sdks[k]}, --priority auto", per_sdk(k, "auto")) for k in OUTSIDE),
            *(detail(f"{sdks[k]}, --priority normal", per_sdk(k, "normal")) for k in OUTSIDE),
            detail("the load", f"{f['loaded_load_procs']:.0f} burner processes, load average "
                               f"{f['loaded_load_avg_1min']:.1f}"),
        ])
    def flushing(prefix: str) -> str:
        return (f"{f[prefix + 'lost']:.0f} of {2 * f[prefix + 'rounds']:.0f} packets lost, "
                f"{f[prefix + 'wrong']:.0f} reads wrong; reply past RDT + wire, client "
                f"p99 / worst {f[prefix + 'reply_p99_ms']:.2f} / "
                f"{f[prefix + 'reply_worst_ms']:.2f} ms, simulator's own p99 / worst "
                f"{f[prefix + 'sim_late_p99_ms']:.2f} / {f[prefix + 'sim_late_worst_ms']:.2f}"
                f" ms, request's way in worst {f[prefix + 'request_worst_ms']:.2f} ms")

    flush = Headline(
        "a flushing client (pypot's pattern, Protocol 1.0): packets lost to its flush",
        f["flush_lost"], f"of {2 * f['flush_rounds']:.0f} packets",
        goal=at_most(0, source="a flush must not eat a packet"),
        details=[
            detail("machine as found", flushing("flush_")),
            detail(f"loaded ({f['flush_loaded_procs']:.0f} burners, load average "
                   f"{f['flush_loaded_load_avg_1min']:.1f})", flushing("flush_loaded_")),
        ])
    slowest = Headline(
        "slowest reply under load past the servo's Return Delay Time and the wire, "
        "the simulator's own", f["flush_loaded_sim_late_worst_ms"], "ms",
        goal=at_most(REPLY_GOAL_S * 1e3, source="replies within the Return Delay Time + 1 ms"),
        details=[detail("as the client saw it (both pty hand-overs, its own wakeup)",
                        f["flush_loaded_reply_worst_ms"], "ms")])
    return [rate, idle, outside, flush, slowest]

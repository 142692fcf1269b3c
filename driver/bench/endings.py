"""How a performance ends on a stop signal: time to the figure's torque off, and to exit.

`spatialkey perform` runs as a user runs it, in a subprocess, on the shipped
figure (9 Dynamixel servos at 1 Mbps, ``on_fault = "torque_off"``) against a
simulator this section starts, so it can watch the servos from outside. Once
the run has recorded 30 ticks, each stop signal (SIGINT, SIGTERM, SIGHUP) is
sent, and from that moment:

- ``*_torque_off_ms``: until the last servo's Torque Enable reads 0 (the policy
  goes out servo by servo in id order, so the last one off means all are);
  against it ``*_ratio``, that time over the wire time of the policy's own
  traffic (a confirmed 1-byte write per servo: 13 bytes out, an 11-byte status
  back; 10 bits a byte): how much of the stop is the host, not the wire. It
  includes the wait for the tick in progress to end (the flag is checked between
  ticks), at most one 10 ms tick, and how long the watcher's peeks take.
- ``*_exit_ms``: until the process has exited (closing the bus and input, the
  interpreter's shutdown).
- ``sigkill_sim_gone_ms``: ``perform --sim`` killed by SIGKILL: until its
  simulator (``sim serve`` and its bus server) is gone too (`driver.cli.sim`'s
  parent watch).

One run per signal (``--quick``: SIGTERM only, then the SIGKILL check); each run
starts a fresh interpreter, so a busy machine shows in every figure: read them
with ``load_avg_1min``.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from driver.bench._children import descendants, kill, running

NAME = "endings"
TITLE = "Stop signals: perform on SIGINT/SIGTERM/SIGHUP to torque off and to exit; --sim orphans"

ROOT = Path(__file__).resolve().parents[2]
FIGURE = ROOT / "hw_profiles" / "dxl_figure.toml"
READY_S = 120.0
EXIT_S = 30.0
WRITE_BYTES, STATUS_BYTES = 13, 11  # Protocol 2.0 WRITE of 1 byte, and its status reply


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))


def _figure(folder: Path, port: str | None):
    from driver.profile import load_profile

    text = re.sub(r'on_fault = "\w+"', 'on_fault = "torque_off"', FIGURE.read_text())
    text = re.sub(r"stall_timeout_ms = \d+", "stall_timeout_ms = 2000", text)
    if port is not None:
        text = text.replace('port = "/dev/ttyUSB0"', f'port = "{port}"')
    path = folder / "figure.toml"
    path.write_text(text)
    return load_profile(path)


def _keys() -> Path:
    from importlib.resources import files

    return Path(str(files("spatialkey") / "examples" / "figure_keys.json"))


def _wait(ready, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + READY_S
    while not ready():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"bench endings: perform gave no {what} (exit {proc.poll()})")
        time.sleep(0.02)


def _stop_once(folder: Path, signum: int) -> tuple[float, float, float]:
    """(ms to the last servo's torque off, ms to exit, wire ms of the policy)."""
    from sim import SimulatedBus

    profile = _figure(folder, None)
    (bus,) = profile.buses
    last_id = max(s.id for s in profile.servos)
    record = folder / f"run-{signum}.jsonl"
    with SimulatedBus(bus.protocol, {s.id: s.model for s in profile.servos},
                      baudrate=bus.baudrate, name=bus.name) as sim:
        path = _figure(folder, sim.port).path
        proc = subprocess.Popen(
            [sys.executable, "-m", "driver.cli", "perform", str(path), str(_keys()),
             "--input", "figure8", "--record", str(record), "--status", "off"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env=_env())
        try:
            _wait(lambda: record.exists() and len(record.read_text().splitlines()) > 30,
                  proc, "ticks")
            sent = time.monotonic()
            proc.send_signal(signum)
            off_s = None
            while proc.poll() is None and time.monotonic() - sent < EXIT_S:
                if off_s is None and sim.peek(last_id, "torque_enable") == 0:
                    off_s = time.monotonic() - sent
                time.sleep(0.001)
            proc.wait(EXIT_S)
            exit_s = time.monotonic() - sent
        finally:
            if proc.poll() is None:
                kill(proc)
        if off_s is None and sim.peek(last_id, "torque_enable") == 0:
            off_s = exit_s  # went off between the last peek and the exit
    wire_s = len(profile.servos) * (WRITE_BYTES + STATUS_BYTES) * 10 / bus.baudrate
    return (float("nan") if off_s is None else off_s * 1e3), exit_s * 1e3, wire_s * 1e3


def _until_running(proc: subprocess.Popen) -> None:
    """Read `proc`'s output until its first status line (a rate in Hz): the progress lines
    before it (loading, connecting) are passed over."""
    import selectors

    deadline = time.monotonic() + READY_S
    seen: list[str] = []
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while (left := deadline - time.monotonic()) > 0:
            if not sel.select(left):
                continue
            line = proc.stdout.readline()
            if not line:
                break
            if " Hz" in line:
                return
            seen.append(line.strip())
    raise RuntimeError(f"bench endings: perform --sim gave no status line (exit {proc.poll()}; "
                       f"it said: {' / '.join(seen[-3:]) or 'nothing'})")


def _orphan_check(folder: Path) -> float:
    """ms from SIGKILL of ``perform --sim`` until its simulator processes are gone."""
    path = _figure(folder, None).path
    proc = subprocess.Popen(
        [sys.executable, "-m", "driver.cli", "perform", str(path), str(_keys()),
         "--sim", "--input", "figure8", "--status", "plain"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
        env=_env(), text=True)
    sims: set[int] = set()
    try:
        _until_running(proc)
        sims = descendants(proc.pid)
        kill(proc)
        killed = time.monotonic()
        while any(map(running, sims)) and time.monotonic() - killed < EXIT_S:
            time.sleep(0.005)
        return (time.monotonic() - killed) * 1e3
    finally:
        proc.stdout.close()
        for pid in filter(running, sims):
            os.kill(pid, signal.SIGKILL)


def run(quick: bool = False) -> dict:
    signals = [signal.SIGTERM] if quick else [signal.SIGINT, signal.SIGTERM, signal.SIGHUP]
    out: dict = {"load_avg_1min": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        for signum in signals:
            name = signal.Signals(signum).name.lower()
            off_ms, exit_ms, wire_ms = _stop_once(Path(tmp), signum)
            out[f"{name}_torque_off_ms"] = off_ms
            out[f"{name}_exit_ms"] = exit_ms
            out[f"{name}_ratio"] = off_ms / wire_ms
            out["policy_wire_ms"] = wire_ms
        if Path("/proc/self/stat").exists():
            out["sigkill_sim_gone_ms"] = _orphan_check(Path(tmp))
    out["ratio"] = out["sigterm_ratio"]
    return out


def headline(f: dict):
    from driver.bench import Headline, detail

    rows = [detail(f"{sig.upper()}: torque off / exit",
                   f"{f[f'{sig}_torque_off_ms']:.0f} / {f[f'{sig}_exit_ms']:.0f} ms")
            for sig in ("sigint", "sigterm", "sighup") if f"{sig}_torque_off_ms" in f]
    if "sigkill_sim_gone_ms" in f:
        rows.append(detail("perform --sim killed: its simulator gone after",
                           f["sigkill_sim_gone_ms"], "ms"))
    rows.append(detail("load average", f["load_avg_1min"], ""))
    return Headline("SIGTERM → the last servo's torque off", f["sigterm_torque_off_ms"], "ms",
                    baseline=f["policy_wire_ms"], baseline_name="the policy's own wire time",
                    ratio=f["sigterm_ratio"], ratio_name="× the wire time", details=rows)

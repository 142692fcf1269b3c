"""How long this machine's kernel takes to hand a client's write on a pty to the other side.

    .venv/bin/python tools/pty_handover.py [PACKETS]

A pty hands what its client writes to the master's side in a kernel worker, not in the
write; a flush of the client's output (TCOFLUSH) discards what that worker has not handed
over yet (docs/simulator.md, "A client that flushes its output"). No simulator is here:
one process writes a 10-byte packet to the slave, waits a set delay in a busy loop, and
flushes its output, as pypot's `DxlIO` does between a SYNC WRITE and its next packet; a
reader blocked on the master counts what arrived. For each delay it prints the share of
packets the flush discarded, so the shares are the kernel's (and the host's) alone: with
the cores as they are, and with them held out of their sleep states as the simulator
holds them (`sim.priority.hold_cores_awake`, where permitted). Run on a quiet machine,
and beside busy processes to see the load's part. A measurement, not a
test; the figures go in docs/simulator.md with the load they were taken at.
"""

from __future__ import annotations

import os
import sys
import termios
import time
import tty

PACKET = bytes(range(1, 11))
DELAYS_US = (2, 5, 10, 15, 20, 30, 50, 100)


def _reader(master: int, done_w: int) -> None:
    """Count the bytes that arrive until the writer closes the pipe; report on done_w."""
    got = 0
    os.set_blocking(master, True)
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if chunk.endswith(b"\0"):  # the writer's end marker (no packet byte is 0)
            got += len(chunk) - 1
            break
        got += len(chunk)
    os.write(done_w, str(got).encode())
    os._exit(0)


def lost_share(delay_us: float, packets: int) -> float:
    master, slave = os.openpty()
    tty.setraw(slave)
    done_r, done_w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(slave)
        _reader(master, done_w)
    os.close(master)
    time.sleep(0.05)  # the reader is blocked in read
    delay_s = delay_us / 1e6
    for _ in range(packets):
        os.write(slave, PACKET)
        until = time.perf_counter() + delay_s
        while time.perf_counter() < until:
            pass
        termios.tcflush(slave, termios.TCOFLUSH)
        time.sleep(0.0005)  # the gap before the next round, as a reply's wait would be
    time.sleep(0.02)
    os.write(slave, b"\0")
    got = int(os.read(done_r, 64) or b"0")
    os.waitpid(pid, 0)
    for fd in (slave, done_r, done_w):
        os.close(fd)
    return 1 - got / (packets * len(PACKET))


def main() -> int:
    from sim.priority import hold_cores_awake, release_cores_awake

    packets = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    print(f"load {os.getloadavg()[0]:.1f}; {packets} packets a delay; discarded by the flush:")
    print("flush after the write | cores as they are | cores held awake (as the simulator does)")
    for delay_us in DELAYS_US:
        as_they_are = lost_share(delay_us, packets)
        awake = hold_cores_awake()
        try:
            held = lost_share(delay_us, packets) if awake.held else None
        finally:
            if awake.held:
                release_cores_awake()
        held_text = f"{100 * held:6.2f} %" if held is not None else awake.text
        print(f"{delay_us:>5} µs | {100 * as_they_are:6.2f} % | {held_text}")
    print(f"load {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""A loaded machine on demand, so a figure "under load" can be reproduced with one command.

`machine_load()` starts, at normal priority, `CPU_BURNERS_PER_CORE` busy loops per core
and one memory-bandwidth hog (numpy copying `HOG_BYTES` back and forth, which also
evicts the caches the measured processes rely on), and stops them, by their pids, on
the way out, however the block ends. The block starts once each of them runs (it writes
a byte when it does), not after a fixed wait. Two test suites beside a run load this shared
2-core machine to a load average of 4-6; this is that, made repeatable.

Plain child processes (`subprocess`), because the burners must be separate processes
the scheduler weighs like any other, not threads sharing our GIL.
"""

from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import time
from collections.abc import Iterator

from driver.bench._children import kill

CPU_BURNERS_PER_CORE = 2
HOG_BYTES = 64 << 20
_BURN = "import os\nos.write(1, b'.')\nwhile True: pass"
_HOG = ("import os\nimport numpy as np\n"
        f"a = np.ones({HOG_BYTES // 8}); b = np.empty_like(a)\n"
        "np.copyto(b, a); os.write(1, b'.')\n"
        "while True: np.copyto(b, a); np.copyto(a, b)")
START_TIMEOUT_S = 60.0  # for each to be running: generous, for a loaded machine


@contextlib.contextmanager
def machine_load(burners: int | None = None, hog: bool = True) -> Iterator[int]:
    """While the block runs, `burners` (default: `CPU_BURNERS_PER_CORE` per core) CPU
    burners and, with `hog`, one memory hog; yields how many processes that is."""
    count = CPU_BURNERS_PER_CORE * (os.cpu_count() or 1) if burners is None else burners
    procs: list[subprocess.Popen] = []
    try:
        for code in [_BURN] * count + [_HOG] * hog:
            procs.append(subprocess.Popen([sys.executable, "-c", code],
                                          stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                          stderr=subprocess.DEVNULL))
        end_s = time.monotonic() + START_TIMEOUT_S
        for proc in procs:
            assert proc.stdout is not None
            ready = select.select([proc.stdout], [], [], max(0.0, end_s - time.monotonic()))[0]
            if not ready or not proc.stdout.read(1):
                raise RuntimeError(f"bench: a load process did not start within "
                                   f"{START_TIMEOUT_S:g} s (exit code {proc.poll()})")
        yield len(procs)
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            kill(proc)
            if proc.stdout is not None:
                proc.stdout.close()

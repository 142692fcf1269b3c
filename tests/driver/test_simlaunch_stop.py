"""`driver.simlaunch`'s stop of the simulator it started (`perform --sim`'s) ends even when
a stop signal, raised inside an earlier `Popen.poll`, left the child's wait lock taken:
after the kill it waits a bounded time, not for good."""

from __future__ import annotations

import subprocess
import sys
import threading

from driver import simlaunch


def test_stop_ends_even_when_a_stop_signal_left_the_child_wait_lock_taken(monkeypatch):
    monkeypatch.setattr(simlaunch, "STOP_TIMEOUT_S", 0.5)  # the terminate's and the kill's waits
    # A child that ignores SIGTERM, so the stop goes on to the kill.
    child = subprocess.Popen(
        [sys.executable, "-c", "import signal, time; signal.signal(signal.SIGTERM, "
         "signal.SIG_IGN); print('up', flush=True); time.sleep(120)"],
        stdout=subprocess.PIPE)
    try:
        assert child.stdout.readline() == b"up\n"
        assert child._waitpid_lock.acquire(blocking=False)  # as such a signal leaves it
        done = threading.Event()
        threading.Thread(target=lambda: (simlaunch._stop(child), done.set()),
                         daemon=True).start()
        try:
            assert done.wait(60), "the simulator's stop hung on the taken wait lock"
        finally:
            child._waitpid_lock.release()
        assert child.wait(10) == -9  # killed
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()

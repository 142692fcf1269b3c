"""The terminal's keys in a show: space/Enter GO, b back, s stop, e e-stop, q quit."""

import os
import pty

from driver.show.run import ShowKeys


def test_the_terminals_keys_are_the_shows_actions():
    master, slave = pty.openpty()
    try:
        with ShowKeys(slave) as keys:
            assert keys.active
            os.write(master, b" b\rsxq")
            assert keys.actions() == ("go", "back", "go", "stop", "quit")
            assert keys.actions() == ()  # each press once
            os.write(master, b"e")
            assert keys.actions() == ("estop",)
        null = os.open(os.devnull, os.O_RDONLY)
        off = ShowKeys(null)  # off a terminal: reads nothing
        assert not off.active and off.actions() == ()
        os.close(null)
    finally:
        os.close(master)
        os.close(slave)

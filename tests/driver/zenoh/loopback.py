"""Zenoh configs for tests: loopback only, explicit endpoints, multicast scouting off.

Never the shipped default (its fixed port 7447 is for a user's machine, not a shared CI
host): each test picks free ports (`free_port`) and writes its own config."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (bound to port 0, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config(listen: int | None, connect: tuple[int, ...] = (), **extra) -> dict:
    """A peer listening on tcp/127.0.0.1:`listen` (None: a loopback port of its own) and
    connecting to each of `connect`; no multicast scouting; gossip over its links only."""
    return {
        "mode": "peer",
        "listen": {"endpoints": [f"tcp/127.0.0.1:{listen or 0}"]},
        "connect": {"endpoints": [f"tcp/127.0.0.1:{p}" for p in connect],
                    "exit_on_failure": False},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        **extra,
    }


def config_file(folder: Path, name: str, listen: int | None, connect: tuple[int, ...] = (),
                **extra) -> str:
    """`config(...)` written to folder/name.json5; its path."""
    path = Path(folder) / f"{name}.json5"
    path.write_text(json.dumps(config(listen, connect, **extra), indent=2))
    return str(path)


def session(listen: int | None, connect: tuple[int, ...] = ()):
    """An open zenoh session on `config(...)` (the test's own peer)."""
    import zenoh

    return zenoh.open(zenoh.Config.from_json5(json.dumps(config(listen, connect))))


def heard(what, timeout_s: float = 15.0, what_for: str = "the samples") -> None:
    """Until `what()` is true (what a test heard over the loopback has all come), or fail
    naming `what_for`. Generous: a busy machine delays delivery, never loses it."""
    end = time.monotonic() + timeout_s
    while not what():
        assert time.monotonic() < end, f"{what_for} did not come within {timeout_s:g} s"
        time.sleep(0.02)

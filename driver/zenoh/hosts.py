"""Zenoh sessions: the config (`--zenoh [CONFIG]`), what it exposes, one shared session.

`load_config(path)` reads a Zenoh JSON5 config with Zenoh's own parser; without a path,
the shipped `DEFAULT_CONFIG` (loopback only, multicast scouting off). `exposure(config)`
lists what a config opens beyond this machine without protection (a listener on a
non-loopback address with neither TLS nor a user and password; multicast scouting),
for `perform` and the others to warn about. `open_host(path)` opens a session, or hands
out the one already open for that config (refcounted: every user `release`s it), so a
run's publisher, e-stop watch and inputs share one session and one set of links.
`configure(path)` names the config a command's ``--zenoh`` gave, for the inputs opened
after it (`--input zenoh`); without it they use the default.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import re
import threading
from pathlib import Path
from typing import Any

from driver.errors import HostsError

#: The config `--zenoh` without a CONFIG uses.
DEFAULT_CONFIG = Path(__file__).with_name("default.json5")
#: Transports whose links are encrypted and authenticated by certificate.
SECURE_PROTOCOLS = ("tls", "quic")
#: Transports that never leave the machine.
LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")

_lock = threading.Lock()
_open: dict[str, Host] = {}
_configured: list[str | None] = [None]


def configure(path: str | None) -> None:
    """The config the inputs opened from now on use (None: `DEFAULT_CONFIG`)."""
    _configured[0] = path or None


def configured() -> str | None:
    return _configured[0]


def _zerror(exc: Exception) -> str:
    """A ZError's text without the Rust source location it ends with."""
    text = re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(exc).strip())
    return re.sub(r"\s+", " ", text)


def load_config(path: str | Path | None = None):
    """A `zenoh.Config` from the JSON5 file `path` (None: `DEFAULT_CONFIG`); a HostsError
    naming the file and what Zenoh found wrong."""
    import zenoh

    where = Path(path) if path else DEFAULT_CONFIG
    if not where.is_file():
        raise HostsError(f"{where}: no such Zenoh config file; give a JSON5 config "
                         "(docs/hosts.md), or --zenoh alone for this machine only")
    try:
        return zenoh.Config.from_file(str(where))
    except zenoh.ZError as exc:
        raise HostsError(f"{where}: not a Zenoh config: {_zerror(exc)}; see docs/hosts.md "
                         "for one that works") from None


def _get(config, key: str) -> Any:
    import zenoh

    try:
        return json.loads(config.get_json(key))
    except (zenoh.ZError, ValueError):
        return None


def endpoints(config, which: str) -> list[str]:
    """The config's `which` ("listen" or "connect") endpoints for its mode."""
    got = _get(config, f"{which}/endpoints")
    if isinstance(got, dict):  # per mode: {"router": [...], "peer": [...]}
        got = got.get(_get(config, "mode") or "peer", [])
    return [str(e) for e in got or ()]


def is_loopback(endpoint: str) -> bool:
    """True if `endpoint` (``PROTO/ADDR:PORT[#...]``) never leaves this machine."""
    proto, _, rest = endpoint.partition("/")
    if proto in LOCAL_PROTOCOLS:
        return True
    host = rest.split("#", 1)[0].split("?", 1)[0].rpartition(":")[0]
    host = host.removeprefix("[").removesuffix("]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a name: it may resolve anywhere


def exposure(config) -> list[str]:
    """What `config` opens beyond this machine without protection, one sentence each
    (empty: nothing). A listener off loopback is protected by TLS/QUIC or by a user and
    password (``transport/auth/usrpwd``)."""
    out = []
    has_password = bool(_get(config, "transport/auth/usrpwd/user"))
    for endpoint in endpoints(config, "listen"):
        proto = endpoint.partition("/")[0]
        if not is_loopback(endpoint) and proto not in SECURE_PROTOCOLS and not has_password:
            out.append(f"Zenoh listens on {endpoint} with neither TLS nor a user and password: "
                       "anyone on that network can move or stop this figure; use a tls/ "
                       "endpoint or transport/auth/usrpwd (docs/hosts.md)")
    if _get(config, "scouting/multicast/enabled") is not False:
        out.append("Zenoh's multicast scouting is on (it is unless the config sets "
                   "scouting/multicast/enabled to false): this host announces itself to "
                   "the whole network")
    return out


class Host:
    """One open Zenoh session, shared by its users (`open_host`, `release`)."""

    def __init__(self, session, path: str | None, config):
        self.session, self.path, self.config = session, path, config
        self.users = 1
        self.zid = str(session.info.zid())
        self.claimed: set[str] = set()  # keys an input of this process listens on

    @property
    def where(self) -> str:
        listen = ", ".join(e.removesuffix(":0") + (" (a free port)" if e.endswith(":0") else "")
                           for e in endpoints(self.config, "listen"))
        return f"Zenoh {self.zid[:8]}" + (f" on {listen}" if listen else "")

    def release(self) -> None:
        """One user less; the last closes the session."""
        with _lock:
            self.users -= 1
            if self.users > 0:
                return
            _open.pop(self.path or "", None)
        with contextlib.suppress(Exception):  # a session already torn down by its runtime
            self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def open_host(path: str | None = None) -> Host:
    """The session of the config `path` (None: `configured()`, else the default): the one
    already open for it, or a new one."""
    import zenoh

    path = path or configured()
    with _lock:
        host = _open.get(path or "")
        if host is not None:
            host.users += 1
            return host
        config = load_config(path)
        try:
            session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise HostsError(f"{path or DEFAULT_CONFIG}: cannot open a Zenoh session: "
                             f"{_zerror(exc)}; check its listen and connect endpoints "
                             "(a port in use, an address not of this machine)") from None
        host = Host(session, path, config)
        _open[path or ""] = host
        return host

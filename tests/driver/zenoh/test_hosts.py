"""The Zenoh config: the shipped default stays on this machine, what a config exposes,
clear errors for a bad file, and one session shared by a process's users."""

from __future__ import annotations

import json

import pytest

from driver.errors import HostsError
from driver.zenoh import hosts
from tests.driver.zenoh.loopback import config_file, free_port


def test_the_shipped_default_has_scouting_off_and_loopback_endpoints():
    config = hosts.load_config(None)
    assert hosts.DEFAULT_CONFIG.name == "default.json5"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    listen, connect = hosts.endpoints(config, "listen"), hosts.endpoints(config, "connect")
    assert listen and connect
    for endpoint in listen + connect:
        assert endpoint.startswith("tcp/127.0.0.1:"), endpoint
        assert hosts.is_loopback(endpoint)
    assert hosts.exposure(config) == []


def write(tmp_path, text: str) -> str:
    path = tmp_path / "net.json5"
    path.write_text(text)
    return str(path)


def test_a_listener_off_loopback_without_tls_or_password_is_exposed(tmp_path):
    plain = write(tmp_path, '{mode: "peer", listen: {endpoints: ["tcp/0.0.0.0:7447"]}, '
                            'scouting: {multicast: {enabled: false}}}')
    said = hosts.exposure(hosts.load_config(plain))
    assert len(said) == 1 and "tcp/0.0.0.0:7447" in said[0] and "TLS" in said[0]
    tls = write(tmp_path, '{mode: "peer", listen: {endpoints: ["tls/0.0.0.0:7447"]}, '
                          'scouting: {multicast: {enabled: false}}}')
    assert hosts.exposure(hosts.load_config(tls)) == []
    password = write(tmp_path, '{mode: "peer", listen: {endpoints: ["tcp/[::]:7447"]}, '
                               'scouting: {multicast: {enabled: false}}, transport: {auth: '
                               '{usrpwd: {user: "show", password: "s3cret"}}}}')
    assert hosts.exposure(hosts.load_config(password)) == []
    for endpoint in ("tcp/[::1]:7447", "tcp/localhost:7447", "tcp/127.0.0.2:1"):
        assert hosts.is_loopback(endpoint), endpoint
    for endpoint in ("tcp/192.168.1.20:7447", "udp/[::]:7447", "tcp/stage.local:7447"):
        assert not hosts.is_loopback(endpoint), endpoint


def test_multicast_scouting_left_to_zenoh_s_default_is_exposed(tmp_path):
    path = write(tmp_path, '{mode: "peer", listen: {endpoints: ["tcp/127.0.0.1:7447"]}}')
    said = hosts.exposure(hosts.load_config(path))
    assert len(said) == 1 and "multicast scouting is on" in said[0]


def test_a_bad_config_names_the_file_and_what_zenoh_found(tmp_path):
    path = write(tmp_path, '{mode: "peer", bogus: 1}')
    with pytest.raises(HostsError, match=r"net\.json5: not a Zenoh config: .*unknown field "
                                         r"`bogus`") as err:
        hosts.load_config(path)
    assert ".rs:" not in str(err.value)
    with pytest.raises(HostsError, match="no such Zenoh config file"):
        hosts.load_config(tmp_path / "missing.json5")


def test_a_process_s_users_share_one_session_the_last_closes_it(tmp_path):
    path = config_file(tmp_path, "a", free_port())
    first = hosts.open_host(path)
    second = hosts.open_host(path)
    try:
        assert second is first and first.users == 2
        assert first.where.startswith(f"Zenoh {first.zid[:8]} on tcp/127.0.0.1:")
    finally:
        second.release()
        assert not first.session.is_closed()
        first.release()
    assert first.session.is_closed()
    again = hosts.open_host(path)
    try:
        assert again is not first
    finally:
        again.release()

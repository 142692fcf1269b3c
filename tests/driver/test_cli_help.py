"""Every command's --help says what it does: bench lists its sections, each `sim` client
subcommand has a description and says what SOCKET is, reboot names every protocol."""

from __future__ import annotations

import pytest

from driver.bench import sections
from driver.cli import main


def help_text(capsys, *args: str) -> str:
    with pytest.raises(SystemExit) as done:
        main([*args, "--help"])
    assert done.value.code == 0
    return capsys.readouterr().out


def test_bench_help_lists_every_section_with_its_title(capsys):
    text = help_text(capsys, "bench")
    for name, module in sections().items():
        assert f"  {name:<11} {module.TITLE}" in text


@pytest.mark.parametrize("sub", ["move", "inject", "clear", "peek", "poke", "state"])
def test_each_sim_client_has_a_description_and_socket_help(capsys, sub):
    text = help_text(capsys, "sim", sub)
    _usage, rest = text.split("\n\n", 1)
    assert not rest.startswith("positional arguments"), f"sim {sub} has no description"
    assert "control socket" in text.split("positional arguments:", 1)[1]


def test_reboot_help_names_the_protocols_without_reboot(capsys):
    text = " ".join(help_text(capsys, "reboot").split())
    assert "Protocol 1.0 (AX, MX), Feetech STS and Feetech SCS" in text

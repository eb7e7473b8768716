"""``--address``: an unreachable Ray cluster is refused at once, not after Ray's minute of retries."""

from __future__ import annotations

import re
import socket

import pytest
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.cluster import check_reachable
from colonverify.errors import UsageError


def _free_port() -> int:
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there now
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_address_is_a_usage_error():
    port = _free_port()
    for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}"):
        with pytest.raises(UsageError, match=f"^{re.escape(address)}: no Ray cluster reachable"):
            check_reachable(address, timeout=2.0)


def test_the_command_line_names_the_option_before_any_work(tmp_path):
    pytest.importorskip("ray")
    address = f"127.0.0.1:{_free_port()}"
    store = str(tmp_path / "results.sqlite")
    res = CliRunner().invoke(
        app, ["select", "models/pool8", "--executor", "ray", "--address", address, "--store", store]
    )
    assert res.exit_code == 2 and res.stdout == ""
    assert res.stderr.startswith(f"error: --address {address}: no Ray cluster reachable there")
    assert list(tmp_path.iterdir()) == []


def test_a_listening_address_and_ray_s_own_forms_pass():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        check_reachable(f"127.0.0.1:{s.getsockname()[1]}")
    check_reachable("auto")  # Ray resolves it


@pytest.mark.parametrize("command", [["select", "models/pool8", "--store"], ["train", "--seeds", "0", "-o"]])
def test_an_address_without_the_ray_executor_is_refused_by_every_command(tmp_path, command):
    res = CliRunner().invoke(app, [*command, str(tmp_path / "out"), "--address", "127.0.0.1:6379"])
    assert res.exit_code == 2 and res.stdout == ""
    assert res.stderr == "error: --address needs --executor ray\n"
    assert list(tmp_path.iterdir()) == []

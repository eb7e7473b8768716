"""``--address``: an unreachable Ray cluster is refused at once, not after Ray's minute of retries."""

from __future__ import annotations

import socket

import pytest

from colonverify.cluster import check_reachable
from colonverify.errors import UsageError


def test_an_unreachable_address_is_a_usage_error():
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there now
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}"):
        with pytest.raises(UsageError, match=f"--address {address}: no Ray cluster reachable"):
            check_reachable(address, timeout=2.0)


def test_a_listening_address_and_ray_s_own_forms_pass():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        check_reachable(f"127.0.0.1:{s.getsockname()[1]}")
    check_reachable("auto")  # Ray resolves it

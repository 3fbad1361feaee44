"""Nothing in the embedding model reaches the network: the guard is active and every backbone builds under it."""

from __future__ import annotations

import socket

import pytest

from matcher.embedding import BACKBONES, build_backbone

from .conftest import NetworkAccessError


def test_network_guard_refuses_connections() -> None:
    """The autouse guard turns any connection attempt into a test failure."""
    with pytest.raises(NetworkAccessError):
        socket.create_connection(("pypi.org", 443), timeout=1)
    with pytest.raises(NetworkAccessError):
        socket.socket().connect(("127.0.0.1", 9))


@pytest.mark.parametrize("name", sorted(BACKBONES))
def test_build_backbone_offline_builds_every_backbone(name: str) -> None:
    """Every registered backbone builds with its default weights while the network is refused."""
    assert build_backbone(name).spec.name == name

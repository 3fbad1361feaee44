"""Fixtures for the embedding tests: no network, few torch threads, tiny synthetic identities."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import numpy as np
import pytest
import torch

from matcher.embedding import View

from .synthetic import shape_view


class NetworkAccessError(AssertionError):
    """Raised by the guard when code under test tries to open a network connection."""


@pytest.fixture(autouse=True)
def no_network(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail any test that tries to reach the network (nothing may download weights at run time)."""

    def refuse(*args: object, **kwargs: object) -> None:
        raise NetworkAccessError(f"network access attempted: {args!r}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket.socket, "connect_ex", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    monkeypatch.setattr(socket, "getaddrinfo", refuse)


@pytest.fixture(autouse=True, scope="session")
def few_threads() -> Iterator[None]:
    """Keep torch at one thread: the test machine is small and shared."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="session")
def toy_identities() -> dict[str, list[View]]:
    """Two identities ("h", "v") of 10 views each, seeded."""
    rng = np.random.default_rng(7)
    return {kind: [shape_view(kind, rng) for _ in range(10)] for kind in ("h", "v")}

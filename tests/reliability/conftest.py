"""Fixtures of the fault-injection tests: a real ``react-sg serve`` process on its own embedded Postgres."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from lab.fleet.service_process import ServiceProcess, free_port


@pytest.fixture
def service() -> Iterator[ServiceProcess]:
    """A service on a fresh state directory outside pytest's basetemp; stopped (database too) afterwards.

    Not started: a test starts it (and restarts it after each kill -9).
    """
    root = Path(tempfile.mkdtemp(prefix="react-crash-"))
    process = ServiceProcess(root / "state", free_port())
    try:
        yield process
    finally:
        process.stop()
        process.shutdown_database()
        shutil.rmtree(root, ignore_errors=True)

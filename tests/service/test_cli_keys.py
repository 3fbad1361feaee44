"""The ``react-sg`` command line: user errors are one line on stderr and exit code 2, before anything starts."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import httpx
import psutil
import pytest

from lab.fleet.service_process import ServiceProcess
from service import cli
from tests.helpers import free_port


@pytest.mark.parametrize("days", ["0", "-3"])
def test_keys_create_expires_days_below_one_refused_exit_2(
    days: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--expires-days 0`` (once a key that never expired) and negatives are refused; no database starts."""
    state = tmp_path / "state"
    argv = ["keys", "--state-dir", str(state), "create", "--role", "robot", "--name", "spot", "--expires-days", days]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--expires-days must be 1 or more" in err and days in err
    assert not state.exists()


def test_keys_list_beside_running_service_leaves_its_database_running(public_tmp: Path) -> None:
    """``keys list`` in a running service's state dir attaches to its server: never says "stopped", leaves it up."""
    service = ServiceProcess(public_tmp / "state", free_port()).start()
    try:
        postmaster = service.postmaster_pid()
        env = {k: v for k, v in os.environ.items() if not k.startswith("REACT_")}
        env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2])
        argv = ["keys", "--state-dir", str(service.state_dir), "list"]
        result = subprocess.run(
            [sys.executable, "-m", "service.cli", *argv], capture_output=True, text=True, env=env, timeout=300
        )
        assert result.returncode == 0, result.stderr
        assert "stopped" not in result.stderr and "left running" in result.stderr, result.stderr
        assert psutil.pid_exists(postmaster) and service.postmaster_pid() == postmaster
        health = httpx.get(f"{service.url}/health", timeout=10.0)
        assert health.status_code == 200 and health.json()["database"] == "embedded"
    finally:
        service.stop()

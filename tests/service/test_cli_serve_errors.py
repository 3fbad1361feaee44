"""``react-sg serve`` (and the commands that open the store) refuse user errors in one line, before Postgres starts."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def taken_port() -> Iterator[int]:
    """A loopback TCP port something listens on for the duration of the test."""
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        yield listener.getsockname()[1]


def _closed_port() -> int:
    """A loopback port nothing listens on (bound and released)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
    return port


def _react_sg(*argv: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    given = {**os.environ, "PYTHONPATH": str(REPO), **env}
    if "REACT_DATABASE__URL" not in env:
        given.pop("REACT_DATABASE__URL", None)
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *argv], capture_output=True, text=True, env=given, timeout=120
    )


def _assert_one_line(result: subprocess.CompletedProcess[str], *expected: str) -> None:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for text in expected:
        assert text in lines[0], lines[0]


def test_serve_http_port_taken_one_line_exit_2_before_postgres(taken_port: int, tmp_path: Path) -> None:
    """A taken HTTP port is named in one line, exit 2, and no embedded database was created."""
    state = tmp_path / "state"
    result = _react_sg("serve", "--port", str(taken_port), "--state-dir", str(state), env={})
    _assert_one_line(result, f"127.0.0.1:{taken_port}", "already in use", "--port")
    assert not (state / "pgdata").exists()


def test_serve_zenoh_listen_taken_one_line_exit_2_before_postgres(taken_port: int, tmp_path: Path) -> None:
    """A zenoh listen endpoint already taken is named in one line (not forty of ZError), before Postgres starts."""
    state = tmp_path / "state"
    endpoint = f"tcp/127.0.0.1:{taken_port}"
    env = {"REACT_ZENOH__LISTEN": f'["{endpoint}"]'}
    result = _react_sg("serve", "--port", str(_closed_port()), "--state-dir", str(state), env=env)
    _assert_one_line(result, endpoint, "REACT_ZENOH__LISTEN", "already in use")
    assert not (state / "pgdata").exists()


@pytest.mark.parametrize("command", ["serve", "keys", "export"])
def test_cli_database_down_one_line_exit_2_password_hidden(command: str, tmp_path: Path) -> None:
    """A database URL nothing answers on is one line naming it without its password, exit 2."""
    url = f"postgresql://robot:s3cret-pw@127.0.0.1:{_closed_port()}/react"
    state = ["--state-dir", str(tmp_path / "state")]
    argv = {
        "serve": ["serve", *state, "--port", str(_closed_port())],
        "keys": ["keys", *state, "list"],
        "export": ["export", *state, "--map", "m", "--out", str(tmp_path / "m.json")],
    }[command]
    result = _react_sg(*argv, env={"REACT_DATABASE__URL": url})
    _assert_one_line(result, "REACT_DATABASE__URL", "cannot connect", "robot:***@127.0.0.1")
    assert "s3cret-pw" not in result.stderr


@pytest.mark.parametrize("kind", ["a file", "under a file"])
def test_cli_bad_state_dir_one_line_exit_2(kind: str, tmp_path: Path) -> None:
    """A state dir that is a file, or cannot be made, is one line naming it, exit 2, for serve and keys."""
    (tmp_path / "file").write_text("not a directory")
    state = tmp_path / "file" if kind == "a file" else tmp_path / "file" / "state"
    for command in (
        ["serve", "--port", str(_closed_port()), "--state-dir", str(state)],
        ["keys", "--state-dir", str(state), "list"],
    ):
        result = _react_sg(*command, env={})
        _assert_one_line(result, f"state dir '{state}'")


def test_serve_bad_setting_value_one_line_exit_2(tmp_path: Path) -> None:
    """A setting of the wrong type in the environment names the variable and its value in one line, exit 2."""
    result = _react_sg("serve", "--state-dir", str(tmp_path), env={"REACT_PORT": "eighty"})
    _assert_one_line(result, "REACT_PORT='eighty'", "integer")

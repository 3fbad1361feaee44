"""``react-sg`` follows the ecosystem's conventions: --version, global flags anywhere, defaults in help, quiet logs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from service import __version__
from service.cli import build_parser, main


def _react_sg(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=cwd)


def test_cli_version_prints_the_package_version(capsys: pytest.CaptureFixture[str]) -> None:
    """--version prints the program name and version and exits 0."""
    with pytest.raises(SystemExit) as exited:
        main(["--version"])
    assert exited.value.code == 0
    assert capsys.readouterr().out.strip() == f"react-sg {__version__}"


def test_cli_log_level_after_subcommand_wins_and_before_is_kept() -> None:
    """--log-level is taken before or after the subcommand; after it wins, left out keeps the top-level one."""
    parser = build_parser()
    assert parser.parse_args(["keys", "list", "--log-level", "DEBUG"]).log_level == "DEBUG"
    assert parser.parse_args(["--log-level", "ERROR", "keys", "list"]).log_level == "ERROR"
    assert parser.parse_args(["--log-level", "ERROR", "keys", "list", "--log-level", "DEBUG"]).log_level == "DEBUG"


def test_cli_help_shows_option_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    """A subcommand's help ends options that have a default with it."""
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    assert "(default: 5)" in capsys.readouterr().out


def test_cli_keys_list_prints_no_library_chatter(tmp_path: Path) -> None:
    """A command that starts the embedded database and migrates it prints no Alembic INFO or platformdirs warning."""
    result = _react_sg("keys", "--state-dir", str(tmp_path / "state"), "list", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "alembic" not in result.stderr
    assert "XDG_RUNTIME_DIR" not in result.stderr

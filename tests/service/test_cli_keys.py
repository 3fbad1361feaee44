"""The ``react-sg`` command line: user errors are one line on stderr and exit code 2, before anything starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from service import cli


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

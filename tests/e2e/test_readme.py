"""The README runs as written: its Quick start and HTTP API blocks, in a fresh state directory on free ports."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from lab.fleet.service_process import free_port

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"


def bash_blocks(section: str, text: str | None = None) -> list[str]:
    """The ```bash blocks of one ``## section`` of the README, in order."""
    text = README.read_text() if text is None else text
    start = text.index(f"\n## {section}\n")
    end = text.find("\n## ", start + 1)
    body = text[start : end if end != -1 else len(text)]
    return re.findall(r"```bash\n(.*?)```", body, flags=re.DOTALL)


def promised_lines(script: str) -> list[str]:
    """What the README says its commands print: every ``#> text`` line."""
    return [line[3:].strip() for line in script.splitlines() if line.startswith("#> ")]


def _wait_for_group_exit(pgid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.2)
    return False


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_readme_quick_start_and_http_examples_run_as_written(tmp_path: Path) -> None:
    """Quick start and HTTP API blocks run unchanged but for the state dir and ports; every #> line is printed."""
    script = "\n".join(bash_blocks("Quick start") + bash_blocks("HTTP API"))
    expected = promised_lines(script)
    assert len(expected) >= 3, "the Quick start promises its counts with #> lines"
    state, http_port, zenoh_port = tmp_path / "var", free_port(), free_port()
    # The only edits: a fresh state directory and free ports instead of ./var, 8000 and 7447.
    script = (
        script.replace("var/", f"{state}/")
        .replace("127.0.0.1:8000", f"127.0.0.1:{http_port}")
        .replace("127.0.0.1:7447", f"127.0.0.1:{zenoh_port}")
    )
    env = {
        **os.environ,
        "REACT_STATE_DIR": str(state),
        "REACT_PORT": str(http_port),
        "REACT_ZENOH__LISTEN": json.dumps([f"tcp/127.0.0.1:{zenoh_port}"]),
    }
    log = tmp_path / "output.log"
    # Output to a file, not a pipe: `make run &` outlives the script and would hold a pipe open for good.
    with log.open("w") as out:
        process = subprocess.Popen(
            ["bash", "-c", "set -euo pipefail\n" + script],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        process.wait(timeout=1800)
    finally:
        # `make run &` is still serving: stop it gracefully (a non-interactive shell's background jobs ignore
        # SIGINT) and wait until it and its database are gone.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGTERM)
        if not _wait_for_group_exit(process.pid, 120):
            os.killpg(process.pid, signal.SIGKILL)
    output = log.read_text(errors="replace")
    assert process.returncode == 0, output[-4000:]
    lines = output.splitlines()
    position = 0
    for promise in expected:
        found = next((i for i in range(position, len(lines)) if promise in lines[i]), None)
        assert found is not None, f"the README promises {promise!r}; the output was:\n{output[-4000:]}"
        position = found + 1


def test_readme_blocks_parse_sections_and_promises() -> None:
    """The block and promise extraction reads sections and #> lines as the README test relies on."""
    text = "# T\n\n## A\n\n```bash\necho 1\n#> 1\n```\n\n```sh\nskip\n```\n\n## B\n\n```bash\necho 2\n```\n"
    assert bash_blocks("A", text) == ["echo 1\n#> 1\n"]
    assert bash_blocks("B", text) == ["echo 2\n"]
    assert promised_lines(bash_blocks("A", text)[0]) == ["1"]

"""``import matcher`` stays pure: no torch, database, network, web or pydantic modules get loaded."""

from __future__ import annotations

import subprocess
import sys


def test_import_matcher_loads_no_heavy_or_service_modules() -> None:
    """A fresh interpreter importing matcher has none of the forbidden packages in sys.modules."""
    forbidden = ["torch", "sqlalchemy", "zenoh", "fastapi", "pydantic", "matplotlib", "networkx", "yaml"]
    code = (
        "import sys, matcher, matcher.evaluation, matcher.greedy, matcher.travel, matcher.ground_truth\n"
        f"print(','.join(m for m in {forbidden!r} if m in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert result.stdout.strip() == ""

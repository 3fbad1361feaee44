"""The service never imports the lab: no simulator (pybullet) and no paper evaluation in its import graph."""

from __future__ import annotations

import subprocess
import sys


def test_import_service_app_loads_no_lab_or_simulator() -> None:
    """A fresh interpreter importing the service, its app and its CLI module has no pybullet or lab modules."""
    code = (
        "import sys, service, service.app, service.cli, service.stream, service.training\n"
        "print(','.join(sorted(m for m in sys.modules if m == 'pybullet' or m == 'lab' or m.startswith('lab.'))))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert result.stdout.strip() == ""

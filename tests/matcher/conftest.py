"""Matcher test setup: make the shared scene helpers (``matcher_scenes``) importable.

The suite runs with ``--import-mode=importlib``, which leaves ``sys.path`` alone, and this directory cannot
be a package: its name would shadow the real ``matcher`` package. So the helpers' directory goes on the path.
"""

from __future__ import annotations

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

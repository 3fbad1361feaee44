"""``import matcher`` stays torch-free; torch arrives only with ``import matcher.embedding``."""

from __future__ import annotations

import subprocess
import sys


def test_import_matcher_does_not_load_torch_or_embedding() -> None:
    """A fresh interpreter importing matcher has neither torch nor matcher.embedding in sys.modules."""
    code = "import sys, matcher; print('torch' in sys.modules, 'matcher.embedding' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]

"""The helpers every test folder shares: free ports, the tiny generated scene, upload tarballs.

One definition each (the tarball and the port helpers live in :mod:`lab.fleet`, which the benchmarks use too,
since a benchmark never imports ``tests``). Import from here in tests.
"""

from __future__ import annotations

from lab.fleet.service_process import free_port
from lab.fleet.sessions import tar_folder, tarball

#: A small generated room (7 objects, 6 × 5 m) that renders in seconds: the scene of most image tests.
TINY_SCENE = "generated:objects=7,size=6x5,seed=5"

__all__ = ["TINY_SCENE", "free_port", "tar_folder", "tarball"]

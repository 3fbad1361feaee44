"""The web viewer: static files served by the service itself at ``/`` (plain ES modules, no build step).

The page holds no data and no secrets, so it is served without a key; every API call it makes carries the
token the person typed in (kept in the tab's ``sessionStorage`` only).

The 3D tab imports three.js through the page's import map from ``/vendor/three``: the package that
``package.json`` pins, installed into ``node_modules/three`` by ``scripts/ensure-three.sh`` (``make``). No CDN:
a robot network often has no internet. Without it the service runs all the same and the tab says how to
install it.
"""

from __future__ import annotations

import logging
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

logger = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).parent / "static"
#: Where ``npm ci`` in the repository root puts three.js.
THREE_DIR = Path(__file__).resolve().parents[1] / "node_modules" / "three"


def install(app: FastAPI, *, three_dir: Path = THREE_DIR) -> None:
    """Serve the viewer's page at ``/``, its scripts and styles under ``/static``, three.js under ``/vendor``."""

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        # no-cache: a browser revalidates after an upgrade instead of running an old script against a new API.
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    # Only the module build and the examples' modules (OrbitControls): not the package's other files.
    for part in ("build", "examples/jsm"):
        directory = three_dir / part
        if directory.is_dir():
            app.mount(f"/vendor/three/{part}", StaticFiles(directory=directory), name=f"three-{part}")
        else:
            logger.info("three.js not found at %s: the viewer's 3D tab is off (run 'npm ci')", directory)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

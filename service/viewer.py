"""The web viewer: static files served by the service itself at ``/`` (plain ES modules, no build step).

The page holds no data and no secrets, so it is served without a key; every API call it makes carries the
token the person typed in (kept in the tab's ``sessionStorage`` only).
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

STATIC_DIR = Path(__file__).parent / "static"


def install(app: FastAPI) -> None:
    """Serve the viewer's page at ``/`` and its scripts and styles under ``/static``."""

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        # no-cache: a browser revalidates after an upgrade instead of running an old script against a new API.
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

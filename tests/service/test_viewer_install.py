"""The viewer's files: three.js served from node_modules when it is there, the page served without it."""

from __future__ import annotations

import json
from pathlib import Path

from fastapi import FastAPI
from fastapi.testclient import TestClient

from service import viewer


def test_viewer_install_without_three_serves_the_page_and_404s_three(tmp_path: Path) -> None:
    """A missing node_modules/three leaves the page and its scripts served, and three.js a plain 404."""
    app = FastAPI()
    viewer.install(app, three_dir=tmp_path / "node_modules" / "three")
    with TestClient(app) as client:
        assert client.get("/").status_code == 200
        assert client.get("/static/scene3d.js").status_code == 200
        assert client.get("/vendor/three/build/three.module.js").status_code == 404


def test_viewer_install_with_three_serves_only_its_modules(tmp_path: Path) -> None:
    """With three installed, its module build and example modules are served, and nothing else of the package."""
    three = tmp_path / "three"
    (three / "build").mkdir(parents=True)
    (three / "examples" / "jsm" / "controls").mkdir(parents=True)
    (three / "build" / "three.module.js").write_text("export const REVISION = 'test';\n")
    (three / "examples" / "jsm" / "controls" / "OrbitControls.js").write_text("export class OrbitControls {}\n")
    (three / "package.json").write_text("{}")
    app = FastAPI()
    viewer.install(app, three_dir=three)
    with TestClient(app) as client:
        module = client.get("/vendor/three/build/three.module.js")
        assert module.status_code == 200 and "javascript" in module.headers["content-type"]
        assert client.get("/vendor/three/examples/jsm/controls/OrbitControls.js").status_code == 200
        assert client.get("/vendor/three/package.json").status_code == 404


def test_viewer_index_imports_three_from_the_service_only() -> None:
    """The page's import map points three.js at the service's own /vendor path, never at a CDN."""
    page = (viewer.STATIC_DIR / "index.html").read_text()
    assert '"three": "./vendor/three/build/three.module.js"' in page
    assert "http://" not in page and "https://" not in page


def test_viewer_three_pin_exact_and_locked() -> None:
    """package.json pins three.js to one exact version, and package-lock.json locks that version with a digest."""
    root = Path(__file__).resolve().parents[2]
    wanted = json.loads((root / "package.json").read_text())["dependencies"]["three"]
    assert wanted[0].isdigit() and all(part.isdigit() for part in wanted.split("."))  # no ^, ~ or range
    locked = json.loads((root / "package-lock.json").read_text())["packages"]["node_modules/three"]
    assert locked["version"] == wanted and locked["integrity"].startswith("sha512-")


def test_viewer_three_dir_setting_reaches_the_app(tmp_path: Path) -> None:
    """REACT_VIEWER_THREE_DIR (the Docker image's three.js, outside any checkout) is where the app serves three from."""
    from service.app import create_app
    from service.settings import Settings

    three = tmp_path / "three"
    (three / "build").mkdir(parents=True)
    (three / "build" / "three.module.js").write_text("export const REVISION = 'image';\n")
    app = create_app(Settings(state_dir=tmp_path / "var", viewer_three_dir=three))
    client = TestClient(app)  # no lifespan: the routes are mounted at creation, no database is started
    assert client.get("/vendor/three/build/three.module.js").text == "export const REVISION = 'image';\n"

"""Fixtures of the browser tests: a real service on a loopback port, seeded with two sessions of a replica scene,
and Debian's Chromium driven headless by Playwright."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn

from lab.sim.robot import RobotSettings, render_session
from lab.sim.scenes import scene_from_name
from service.app import create_app
from service.settings import AuthSettings, DatabaseSettings, Settings, ZenohSettings
from tests.helpers import tarball

CHROMIUM = Path("/usr/bin/chromium")
# Flags for a quiet, offline, container-friendly browser: nothing may reach the network or a GPU.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
SCENE = "coffee_room"
MAP = "coffee-room"
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


def set_move_threshold(page: Any, metres: float) -> None:
    """Type a "moved >" threshold into the page, as a person would, and wait until the changes panel uses it."""
    page.fill("#move-threshold", str(metres))
    page.dispatch_event("#move-threshold", "change")
    page.wait_for_selector(f"#panel-changes [data-count=moved] .label:has-text('{metres:.2f} m')")


def free_port() -> int:
    """A TCP port on loopback that was free a moment ago (for the zenoh endpoint of a live test)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServiceThread:
    """``create_app(settings)`` served by uvicorn in a thread, on a socket bound before it starts (no port race)."""

    def __init__(self, settings: Settings) -> None:
        self.socket = socket.socket()
        self.socket.bind(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.socket.getsockname()[1]}"
        config = uvicorn.Config(create_app(settings), log_level="warning", lifespan="on")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.socket]}, daemon=True)

    def __enter__(self) -> ServiceThread:
        self.thread.start()
        deadline = time.monotonic() + 120
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise AssertionError("the service did not start")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=60)
        self.socket.close()


@dataclass(frozen=True)
class Seeded:
    """A running service and the map its two sessions were uploaded to."""

    url: str
    map_name: str
    database_url: str
    change_sets: list[dict[str, Any]]

    def get(self, path: str, **params: Any) -> Any:
        """GET a JSON resource of the seeded service (auth is off)."""
        response = httpx.get(f"{self.url}{path}", params=params, timeout=30)
        assert response.status_code == 200, response.text
        return response.json()


def settings_for(database_url: str, state_dir: Path, *, auth: bool, zenoh_listen: str | None = None) -> Settings:
    """HTTP-only settings (zenoh off, so parallel suites never fight over its port), or zenoh on one endpoint."""
    zenoh = ZenohSettings(enabled=False)
    if zenoh_listen is not None:
        zenoh = ZenohSettings(listen=[zenoh_listen], end_wait_s=5.0)
    return Settings(
        database=DatabaseSettings(url=database_url),
        auth=AuthSettings(enabled=auth),
        zenoh=zenoh,
        state_dir=state_dir,
        torch_threads=2,
    )


@pytest.fixture(scope="session")
def seeded(create_database: Callable[[str], str], tmp_path_factory: pytest.TempPathFactory) -> Iterator[Seeded]:
    """The service with auth off, and two rendered sessions of the replica scene uploaded to one map."""
    spec = scene_from_name(SCENE, sessions=2)
    # Six views per object keep the upload (embedding) quick and still give a stable median embedding.
    robot = RobotSettings(stop_spacing=1.5, max_views_per_object=6)
    rendered = [render_session(spec, i, robot) for i in range(2)]
    tmp = tmp_path_factory.mktemp("viewer-dumps")
    database_url = create_database("react_viewer")
    with ServiceThread(settings_for(database_url, tmp / "state", auth=False)) as service:
        change_sets = []
        for session in rendered:
            response = httpx.post(
                f"{service.url}/maps/{MAP}/sessions",
                content=tarball(session.session),
                headers={"content-type": "application/gzip"},
                timeout=300,
            )
            assert response.status_code == 201, response.text
            change_sets.append(response.json())
        yield Seeded(url=service.url, map_name=MAP, database_url=database_url, change_sets=change_sets)


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    """Headless Debian Chromium (never a downloaded browser build)."""
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: run scripts/ensure-chromium.sh (as root) to install Debian's chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


#: The smallest screen the viewer's layout is made for (a laptop; docs/viewer-*.png are taken at it).
SMALL_SCREEN = {"width": 1280, "height": 720}


@pytest.fixture
def viewport() -> dict[str, int]:
    """The tab's size; a test module overrides it to try another."""
    return {"width": 1500, "height": 900}


@pytest.fixture
def page(browser: Any, viewport: dict[str, int]) -> Iterator[Any]:
    """A fresh tab (own sessionStorage) whose script errors fail the test."""
    ARTIFACTS.mkdir(exist_ok=True)
    context = browser.new_context(viewport=viewport)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.set_default_timeout(15_000)
    yield page
    context.close()
    assert not errors, f"script errors on the page: {errors}"

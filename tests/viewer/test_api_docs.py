"""``/docs`` and ``/redoc`` render with the network blocked: their scripts and styles come from the service."""

from __future__ import annotations

from typing import Any
from urllib.parse import urlsplit

from tests.viewer.conftest import Seeded


def _block_the_network(page: Any, service_url: str) -> list[str]:
    """Abort every request that does not go to the service; returns the list of what was refused."""
    ours = urlsplit(service_url).netloc
    refused: list[str] = []

    def route(request_route: Any) -> None:
        url = request_route.request.url
        if urlsplit(url).netloc == ours:
            request_route.continue_()
        else:
            refused.append(url)
            request_route.abort()

    page.route("**/*", route)
    return refused


def test_swagger_docs_network_blocked_render_every_operation(page: Any, seeded: Seeded) -> None:
    """Swagger UI at /docs shows the API title and its operations with only the service reachable."""
    refused = _block_the_network(page, seeded.url)
    page.goto(f"{seeded.url}/docs")
    page.wait_for_selector(".swagger-ui .info .title")
    assert "REACT scene-graph service" in page.inner_text(".swagger-ui .info .title")
    page.wait_for_selector(".opblock")
    assert page.locator(".opblock").count() >= 20
    assert refused == []


def test_redoc_network_blocked_renders_the_api(page: Any, seeded: Seeded) -> None:
    """ReDoc at /redoc renders the API's title and operations with only the service reachable."""
    refused = _block_the_network(page, seeded.url)
    page.goto(f"{seeded.url}/redoc")
    page.wait_for_selector("h1:has-text('REACT scene-graph service')")
    page.wait_for_selector("[data-section-id^='tag/']")
    # ReDoc's own "built with" badge is an image on its vendor's CDN; it is the one thing left out offline.
    assert [url for url in refused if not url.endswith("/redoc/logo-mini.svg")] == []

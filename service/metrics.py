"""Prometheus metrics of one app instance, on its own registry (no module-level global state).

``/metrics`` serves the text format; a middleware times every request by route template, so cardinality
stays bounded however many objects are asked about.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable

from fastapi import APIRouter, FastAPI, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Histogram, generate_latest


class Metrics:
    """The service's instruments."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "react_http_requests_total", "HTTP requests answered", ["method", "route", "status"], registry=self.registry
        )
        self.latency = Histogram(
            "react_http_request_seconds",
            "HTTP request latency",
            ["method", "route"],
            buckets=(0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 10),
            registry=self.registry,
        )
        self.sessions_applied = Counter(
            "react_sessions_applied_total", "sessions matched and applied", registry=self.registry
        )
        self.messages_rejected = Counter(
            "react_messages_rejected_total", "inbound messages refused as invalid", ["channel"], registry=self.registry
        )


def install(app: FastAPI) -> Metrics:
    """Attach the instruments, the timing middleware and the ``/metrics`` route to ``app``."""
    metrics = Metrics()
    app.state.metrics = metrics

    @app.middleware("http")
    async def time_requests(request: Request, call_next: Callable[[Request], Awaitable[Response]]) -> Response:
        start = time.perf_counter()
        response = await call_next(request)
        route = request.scope.get("route")
        template = getattr(route, "path", "unmatched")
        metrics.latency.labels(request.method, template).observe(time.perf_counter() - start)
        metrics.requests.labels(request.method, template, str(response.status_code)).inc()
        return response

    router = APIRouter(tags=["health"])

    @router.get("/metrics", operation_id="get_metrics", response_class=Response)
    def get_metrics() -> Response:
        """Prometheus text exposition of the service's metrics."""
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    app.include_router(router)
    return metrics

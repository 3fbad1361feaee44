"""Prometheus metrics of one app instance, on its own registry (no module-level global state).

``/metrics`` serves the text format; a middleware times every request by route template, so cardinality
stays bounded however many objects are asked about.
"""

from __future__ import annotations

import time

from fastapi import APIRouter, FastAPI, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Histogram, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send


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
        # Sessions streamed over zenoh count in react_stream_sessions_applied_total (service/stream/stats.py).
        self.sessions_applied = Counter(
            "react_sessions_applied_total", "sessions uploaded over HTTP, matched and applied", registry=self.registry
        )


class TimeRequests:
    """Pure ASGI middleware timing each HTTP request by its route template.

    Plain ASGI rather than ``BaseHTTPMiddleware``, which runs every request through an extra task and stream
    and costs milliseconds on a small machine.
    """

    def __init__(self, app: ASGIApp, *, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def send_with_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_with_status)
        finally:
            # The router stores the matched route in the scope; unmatched paths share one label.
            template = getattr(scope.get("route"), "path", "unmatched")
            method = str(scope.get("method", ""))
            self.metrics.latency.labels(method, template).observe(time.perf_counter() - start)
            self.metrics.requests.labels(method, template, str(status)).inc()


def install(app: FastAPI) -> Metrics:
    """Attach the instruments, the timing middleware and the ``/metrics`` route to ``app``."""
    metrics = Metrics()
    app.state.metrics = metrics
    app.add_middleware(TimeRequests, metrics=metrics)

    router = APIRouter(tags=["health"])

    @router.get("/metrics", operation_id="get_metrics", response_class=Response)
    def get_metrics() -> Response:
        """Prometheus text exposition of the service's metrics."""
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    app.include_router(router)
    return metrics

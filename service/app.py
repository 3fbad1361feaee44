"""``create_app(settings)``: the FastAPI application, with everything it needs built in its lifespan."""

from __future__ import annotations

import gc
from collections.abc import AsyncIterator
from contextlib import ExitStack, asynccontextmanager

from fastapi import Depends, FastAPI
from fastapi_offline import FastAPIOffline

from react_sg_client.wire import Keys
from service import __version__, boundary, guard, live, metrics, problems, stream, viewer
from service.api import (
    evaluations,
    events,
    graphs,
    health,
    labels,
    maps,
    objects,
    retention,
    sessions,
    training,
)
from service.auth import authorize, ensure_admin_key
from service.resources import Resources
from service.settings import Settings


def create_app(settings: Settings) -> FastAPI:
    """The API application; the database opens when the app starts and closes when it stops."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.resources = resources = Resources.open(settings)
        if settings.auth.enabled:
            ensure_admin_key(resources.sessions, settings.state_dir)
        try:
            # Robots stream over zenoh while the HTTP API serves; the worker stops before the database closes.
            with (
                stream.open_worker(
                    settings.zenoh,
                    resources.ingestor,
                    resources.sessions,
                    auth=settings.auth.enabled,
                    registry=app.state.metrics.registry,
                ) as worker,
                ExitStack() as feeding,
            ):
                app.state.stream = worker
                if worker is not None:
                    # The viewer's live feed hears the worker's change sets and events (service/live.py).
                    feeding.enter_context(live.relay(worker.session, Keys(worker.settings.prefix), app.state.feed))
                # Start-up left hundreds of thousands of long-lived objects (torch, the app, SQLAlchemy's caches); a
                # full collection walks them all, and no request is answered meanwhile. Nothing of it is
                # garbage, so take it out of the collector's view (CPython's advice for forking servers too).
                gc.collect()
                gc.freeze()
                yield
        finally:
            await app.state.resources.aclose()

    # /docs and /redoc with Swagger UI and ReDoc served by the service itself: a robot network often has no
    # internet, and FastAPI's default pages load their scripts from a CDN.
    app = FastAPIOffline(
        title="REACT scene-graph service",
        version=__version__,
        summary="Persistent 3D scene graphs that stay true as objects move.",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.feed = live.MapFeed()
    problems.install(app)
    boundary.install(app)
    secured = [
        maps.router,
        sessions.router,
        objects.router,
        graphs.router,
        training.router,
        labels.router,
        evaluations.router,
        events.router,
        retention.router,
    ]
    # Authenticate and cap the body before any route reads it (inside the timing, so refusals are counted too).
    app.add_middleware(guard.RequestGuard, secured=secured)
    metrics.install(app)
    app.include_router(health.router)
    for router in secured:
        app.include_router(router, dependencies=[Depends(authorize)])
    # The viewer's page is public (it holds no data); what it fetches goes through the secured routers above.
    viewer.install(app, three_dir=settings.viewer_three_dir or viewer.THREE_DIR)
    return app

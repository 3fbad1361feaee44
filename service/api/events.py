"""``/maps/{map}/events``: the map's live feed as server-sent events (``text/event-stream``), for the viewer.

Events: ``ready`` once subscribed (nothing published before it is missed by this stream), ``changes`` (a
provisional or final change set of a session streamed over zenoh, as counts), ``events`` (the object events of
an applied session), ``applied`` (a session uploaded over HTTP and applied) and ``resync`` (the reader fell
behind: reload everything). A comment line every ``KEEPALIVE_S`` keeps proxies from closing an idle stream;
with auth on, the key is checked again then, so a revoked key stops its stream within that time.

A stream ends by itself after ``MAX_STREAM_S`` (``event: closed``) and the reader subscribes again: uvicorn's
graceful shutdown waits for every open response, so an endless stream would hold up a service's stop for as
long as a viewer stays open. The viewer reloads the session list on each ``ready`` after the first, so what
was published in the moment between two streams is not missed.

Authenticated like every read (``service.guard`` and ``service.auth.authorize``), scoped to the one map in the
path. The route opens no database session of its own for the stream's life: a stream may stay open for hours.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from graph_store import maps
from graph_store.errors import NotFoundError
from service import auth
from service.live import FeedMessage, MapFeed
from service.resources import Resources

router = APIRouter(prefix="/maps/{map_name}", tags=["events"])

#: Seconds between keep-alive comments (and, with auth on, re-checks of the key).
KEEPALIVE_S = 10.0
#: Seconds a stream lasts before the reader is told to subscribe again (what a service's stop may wait for).
MAX_STREAM_S = 30.0
#: Open streams of one map at most (each holds a task and a queue); more get 503 until some end.
MAX_STREAMS_PER_MAP = 200


def _map_exists(resources: Resources, name: str) -> bool:
    with resources.sessions.begin() as db:
        return maps.find_map_by_name(db, name=name) is not None


@router.get(
    "/events",
    operation_id="stream_map_events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}, "description": "server-sent events"}},
)
async def stream_map_events(map_name: str, request: Request) -> StreamingResponse:
    """The map's changes as they happen: provisional and final change sets, object events, uploads."""
    resources: Resources = request.app.state.resources
    if not await run_in_threadpool(_map_exists, resources, map_name):
        raise NotFoundError(f"map {map_name!r} does not exist")
    feed: MapFeed = request.app.state.feed
    if feed.subscribers(map_name) >= MAX_STREAMS_PER_MAP:
        raise HTTPException(
            status_code=503,
            detail=f"map {map_name!r} already has {MAX_STREAMS_PER_MAP} open event streams; try again later",
            headers={"Retry-After": str(int(MAX_STREAM_S))},
        )
    token = request.headers.get("authorization", "").partition(" ")[2].strip()
    checks_key = request.app.state.settings.auth.enabled

    async def body() -> AsyncIterator[bytes]:
        with feed.subscribe(map_name) as queue:
            yield FeedMessage("ready", {"map": map_name}).encode()
            loop = asyncio.get_running_loop()
            ends_at = loop.time() + MAX_STREAM_S
            while True:
                left = ends_at - loop.time()
                if left <= 0:
                    yield FeedMessage("closed", {"reason": "subscribe again", "retry": True}).encode()
                    return
                try:
                    message = await asyncio.wait_for(queue.get(), min(KEEPALIVE_S, left))
                except TimeoutError:
                    if loop.time() >= ends_at:
                        continue
                    if checks_key and await run_in_threadpool(auth.authenticate, resources.sessions, token) is None:
                        refused = {"reason": "the API key is no longer valid", "retry": False}
                        yield FeedMessage("closed", refused).encode()
                        return
                    yield b": keep-alive\n\n"
                    continue
                yield message.encode()
                if message.event == "resync":
                    return  # the reader reloads and subscribes again

    # no-cache and no proxy buffering: each event must reach the browser when it happens.
    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    return StreamingResponse(body(), media_type="text/event-stream", headers=headers)

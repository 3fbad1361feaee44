"""The first thing every request meets: who is calling, and how much body they may send, before any body is read.

FastAPI reads and parses a route's body before it runs the route's dependencies, so an auth dependency alone
lets anyone without a key make the service read, hold and parse whatever they send (a large JSON body took
seconds and gigabytes to get its 401). This pure ASGI middleware runs first: it finds the route, authenticates a
secured one from its headers alone (401 before one body byte is read), then lets the body through only up
to the route's limit (413 as soon as the declared length or the bytes received pass it). The route's own
dependencies (``service.auth.authorize``) then check role and map scope with the key found here.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from fastapi import APIRouter
from fastapi.routing import APIRoute
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service import auth
from service.api import evaluations
from service.problems import problem
from service.settings import Settings

#: Where the key found here is left for ``service.auth.principal`` (``request.state.api_key``).
STATE_KEY = "api_key"
#: Requests that carry no body need no limit: let them through untouched (the where-is hot path).
BODILESS = frozenset({"GET", "HEAD", "OPTIONS", "DELETE"})
#: Routes whose body is not JSON, with their own limit: operation id → (limit, the setting that sets it).
_OWN_LIMITS: dict[str, Callable[[Settings], tuple[int, str]]] = {
    "upload_session": lambda s: (s.max_upload_bytes, "REACT_MAX_UPLOAD_BYTES"),
    "put_evaluation_plot": lambda s: (evaluations.MAX_PLOT_BYTES, "the evaluation plot's limit"),
}


def body_limit(settings: Settings, operation_id: str | None) -> tuple[int, str]:
    """The most body bytes the operation accepts, and the setting that says so."""
    own = _OWN_LIMITS.get(operation_id or "")
    return own(settings) if own is not None else (settings.max_json_bytes, "REACT_MAX_JSON_BYTES")


class BodyTooLarge(HTTPException):
    """413: the body passed the route's limit while it was being received."""

    def __init__(self, limit: int, setting: str) -> None:
        super().__init__(status_code=413, detail=f"request body exceeds the limit of {limit} bytes ({setting})")


class RequestGuard:
    """ASGI middleware: authenticate secured routes from headers, then cap the body at the route's limit.

    ``secured`` are the routers mounted behind ``service.auth.authorize``: a request for one of their routes
    needs a key here already. Anything else (``/health``, the viewer's page, a 404) passes unauthenticated, its
    body capped all the same.
    """

    def __init__(self, app: ASGIApp, *, secured: Sequence[APIRouter]) -> None:
        self.app = app
        self._secured = [
            (route.path_regex, _methods(route), route.operation_id)
            for router in secured
            for route in router.routes
            if isinstance(route, APIRoute)
        ]

    def _secured_operation(self, scope: Scope) -> tuple[bool, str | None]:
        """(whether the request is for a secured route, that route's operation id)."""
        path, method = scope["path"], scope["method"]
        for regex, methods, operation_id in self._secured:
            if method in methods and regex.match(path):
                return True, operation_id
        return False, None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        settings: Settings = scope["app"].state.settings
        if not settings.auth.enabled and not _may_have_body(scope):
            await self.app(scope, receive, send)
            return
        secured, operation_id = self._secured_operation(scope)
        if settings.auth.enabled and secured:
            refusal, key = await self._authenticate(scope)
            if refusal is not None:
                await refusal(scope, receive, send)
                return
            scope.setdefault("state", {})[STATE_KEY] = key
        limit, setting = body_limit(settings, operation_id)
        declared = _declared_length(scope)
        if declared is not None and declared > limit:
            await problem(413, f"request body of {declared} bytes exceeds the limit of {limit} bytes ({setting})")(
                scope, receive, send
            )
            return
        await self.app(scope, _capped(receive, limit, setting), send)

    @staticmethod
    async def _authenticate(scope: Scope) -> tuple[Any, Any]:
        """(a 401 response or None, the key): the bearer token looked up, no body read."""
        headers = dict(scope["headers"])
        scheme, _, token = headers.get(b"authorization", b"").decode("latin-1").partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            return _unauthorized("an API key is required: send 'Authorization: Bearer <token>'"), None
        sessions = scope["app"].state.resources.sessions
        key = await run_in_threadpool(auth.authenticate, sessions, token.strip())
        if key is None:
            return _unauthorized("the API key is unknown, revoked or expired"), None
        return None, key


def _unauthorized(detail: str) -> Any:
    return problem(401, detail, headers={"WWW-Authenticate": "Bearer"})


def _methods(route: APIRoute) -> set[str]:
    methods = set(route.methods or ())
    return methods | {"HEAD"} if "GET" in methods else methods


def _may_have_body(scope: Scope) -> bool:
    if scope["method"] not in BODILESS:
        return True
    return any(name in (b"content-length", b"transfer-encoding") for name, _ in scope["headers"])


def _declared_length(scope: Scope) -> int | None:
    """The Content-Length header as a number; None when absent or unreadable (then the stream is counted)."""
    for name, value in scope["headers"]:
        if name == b"content-length":
            text = value.decode("latin-1").strip()
            return int(text) if text.isdigit() else None
    return None


def _capped(receive: Receive, limit: int, setting: str) -> Receive:
    """``receive`` that raises :class:`BodyTooLarge` once more than ``limit`` body bytes have arrived."""
    received = 0

    async def capped() -> Message:
        nonlocal received
        message = await receive()
        if message["type"] == "http.request":
            received += len(message.get("body", b""))
            if received > limit:
                raise BodyTooLarge(limit, setting)
        return message

    return capped

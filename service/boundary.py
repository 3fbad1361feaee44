"""Checks at the HTTP boundary that no single route can make for itself: URLs whose text no store can hold.

PostgreSQL refuses NUL characters in text, so a ``%00`` anywhere in a path or query parameter (a map name, a
label filter) would otherwise fail inside a query and surface as a 500. Bodies are checked by their schemas
(``react_sg_client.schemas.Strict``).
"""

from __future__ import annotations

from urllib.parse import unquote_plus

from fastapi import FastAPI
from starlette.types import ASGIApp, Receive, Scope, Send

from service.problems import problem


class RefuseNulInUrl:
    """ASGI middleware: a request whose decoded path or query holds a NUL character gets a 422 problem."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            path = str(scope.get("path", ""))
            query = unquote_plus(bytes(scope.get("query_string", b"")).decode("latin-1"))
            if "\x00" in path or "\x00" in query:
                where = "path" if "\x00" in path else "query"
                detail = f"the URL {where} holds a NUL character (%00), which no name or value may contain"
                response = problem(422, detail)
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)


def install(app: FastAPI) -> None:
    """Add the URL checks in front of every route."""
    app.add_middleware(RefuseNulInUrl)

"""RFC 9457 problem details for every error the API returns.

Store and matcher errors map to 404 / 410 (dropped by retention) / 409 / 422; anything unexpected is logged with
its traceback and answered with a generic 500 that leaks nothing.
"""

from __future__ import annotations

import logging
from http import HTTPStatus
from typing import Any

import psycopg
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DBAPIError
from starlette.exceptions import HTTPException

from graph_store.errors import ConflictError, GoneError, InvalidDataError, NotFoundError, StoreError
from matcher.errors import MatcherError
from react_sg_client.wire import shown_input

logger = logging.getLogger(__name__)

PROBLEM_JSON = "application/problem+json"


class TooLarge(Exception):
    """413: a request asks for more than a limit allows; the message names the limit's setting."""


def problem(
    status: int, detail: str, *, title: str | None = None, headers: dict[str, str] | None = None, **extra: Any
) -> JSONResponse:
    """A problem-details response."""
    body = {
        "type": "about:blank",
        "title": title or HTTPStatus(status).phrase,
        "status": status,
        "detail": detail,
        **extra,
    }
    return JSONResponse(body, status_code=status, media_type=PROBLEM_JSON, headers=headers)


_STATUS_OF: tuple[tuple[type[Exception], int], ...] = (
    (NotFoundError, 404),
    (GoneError, 410),
    (ConflictError, 409),
    (InvalidDataError, 422),
    (MatcherError, 422),
    (TooLarge, 413),
)


async def _known_error(request: Request, exc: Exception) -> JSONResponse:
    for kind, status in _STATUS_OF:
        if isinstance(exc, kind):
            return problem(status, str(exc))
    return await _unexpected_error(request, exc)


async def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [
        {"field": ".".join(str(p) for p in e.get("loc", ())), "message": e.get("msg", ""), "input": _safe(e)}
        for e in exc.errors()
    ]
    details = exc.errors()
    if not details:
        return problem(422, "?: invalid", errors=errors)
    first = details[0]
    detail = f"{errors[0]['field']}: {errors[0]['message']}"
    if first.get("type") != "missing":  # a missing field's input is the object around it: nothing to quote
        detail += f" (got {shown_input(first.get('input'))})"
    return problem(422, detail, errors=errors)


def _safe(error: Any) -> Any:
    value = error.get("input")
    return value if isinstance(value, str | int | float | bool) or value is None else repr(value)[:200]


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, HTTPException)
    return problem(exc.status_code, str(exc.detail), headers=dict(exc.headers or {}))


async def _database_error(request: Request, exc: Exception) -> JSONResponse:
    # A lost connection (the database stopped or was killed) is an outage, not a bug: 503, so clients retry.
    if isinstance(exc, DBAPIError) and (exc.connection_invalidated or _connection_lost(exc)):
        logger.error("database unavailable on %s %s: %s", request.method, request.url.path, type(exc.orig).__name__)
        return problem(503, "the database is unavailable; retry later (see /health)", headers={"Retry-After": "5"})
    return await _unexpected_error(request, exc)


def _connection_lost(exc: DBAPIError) -> bool:
    return isinstance(exc.orig, psycopg.OperationalError | psycopg.InterfaceError)


async def _unexpected_error(request: Request, exc: Exception) -> JSONResponse:
    logger.exception("unexpected error on %s %s", request.method, request.url.path, exc_info=exc)
    return problem(500, "the service hit an unexpected error; it has been logged")


def install(app: FastAPI) -> None:
    """Route every error through problem details."""
    app.add_exception_handler(StoreError, _known_error)
    app.add_exception_handler(MatcherError, _known_error)
    app.add_exception_handler(TooLarge, _known_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(HTTPException, _http_error)
    app.add_exception_handler(DBAPIError, _database_error)
    app.add_exception_handler(Exception, _unexpected_error)

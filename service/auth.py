"""Who is calling, and may they: bearer API keys with roles reader < robot < admin, scoped to maps.

Reads need a reader key; writes (POST, PUT, PATCH, DELETE, but not the POST of a search) a robot or admin
key; a key scoped to a map works only on that map, and a robot key writes only its own robot's sessions.
Missing or bad tokens get 401, insufficient ones 403, both as problem details. With ``auth.enabled`` off (a lab
bench, the tests) every caller is an unscoped admin. The zenoh side applies the same rules
(``service/stream/auth.py``).
"""

from __future__ import annotations

import logging
import os
import tempfile
import uuid
from pathlib import Path
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from graph_store import keys, maps
from graph_store.keys import ApiKeyInfo
from graph_store.models import Role

logger = logging.getLogger(__name__)

RANK = {Role.READER: 0, Role.ROBOT: 1, Role.ADMIN: 2}
READ_METHODS = {"GET", "HEAD", "OPTIONS"}
#: POST routes that only read (their query is a body: a vector is too long for a URL); a reader key may call them.
READ_OPERATIONS = {"search_objects"}
ADMIN_TOKEN_FILE = "admin.token"


class Forbidden(HTTPException):
    """403 with a reason."""

    def __init__(self, detail: str) -> None:
        super().__init__(status_code=403, detail=detail)


def _unauthorized(detail: str) -> HTTPException:
    return HTTPException(status_code=401, detail=detail, headers={"WWW-Authenticate": "Bearer"})


def ensure_admin_key(sessions: sessionmaker[Session], state_dir: Path) -> Path | None:
    """On the first start, create an admin key and write its token to ``state_dir/admin.token`` (mode 0600).

    The file is written before the key commits, so a token that could not be written leaves no key behind
    (the next start tries again). See :func:`write_secret_file` for how.
    """
    state_dir.mkdir(parents=True, exist_ok=True)
    path = state_dir / ADMIN_TOKEN_FILE
    with sessions.begin() as db:
        if keys.has_admin_key(db):
            return None
        _, token = keys.add_api_key(db, name="first-admin", role=Role.ADMIN)
        write_secret_file(path, token + "\n")
    logger.warning("created the first admin API key; its token is in %s (read it with: cat %s)", path, path)
    return path


def write_secret_file(path: Path, text: str) -> None:
    """Replace ``path`` with a file holding ``text`` that only its owner can read (0600), atomically.

    The text goes to a new file created 0600 in the same directory, which is then renamed over ``path``: a
    reader sees the old file or the new one, never a part, and a file that was 0644 before is replaced, not
    rewritten in place keeping its mode. A symlink at ``path`` is refused (PermissionError): following it would
    write the secret wherever it points.
    """
    if path.is_symlink():
        raise PermissionError(f"{path} is a symbolic link: refusing to write a secret through it (remove it)")
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")  # created 0600
    try:
        with os.fdopen(descriptor, "w") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)  # a rename never follows a symlink at the target
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)  # the rename itself survives a crash
    finally:
        os.close(directory)


def authenticate(sessions: sessionmaker[Session], token: str) -> ApiKeyInfo | None:
    """The live key behind ``token`` (None: unknown, revoked or expired); blocking, run it in a worker thread."""
    with sessions.begin() as db:
        return keys.authenticate(db, token=token)


def _find_map_id(sessions: sessionmaker[Session], name: str) -> uuid.UUID | None:
    with sessions.begin() as db:
        found = maps.find_map_by_name(db, name=name)
    return None if found is None else found.id


# The two checks below run before every secured route. They are ``async`` so that FastAPI runs them on the
# event loop, and only their database work goes to a worker thread: a plain ``def`` dependency is a hop to a
# worker thread each, which with auth off is all they would cost ("where is" at 200/s, benchmarks/api_load.py).


async def principal(request: Request) -> ApiKeyInfo | None:
    """The key behind the request's bearer token; None when auth is off."""
    settings = request.app.state.settings
    if not settings.auth.enabled:
        return None
    # service.guard authenticated the request from its headers before its body was read.
    found: ApiKeyInfo | None = getattr(request.state, "api_key", None)
    if found is not None:
        return found
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token:
        raise _unauthorized("an API key is required: send 'Authorization: Bearer <token>'")
    key = await run_in_threadpool(authenticate, request.app.state.resources.sessions, token.strip())
    if key is None:
        raise _unauthorized("the API key is unknown, revoked or expired")
    return key


PrincipalDep = Annotated[ApiKeyInfo | None, Depends(principal)]


async def authorize(request: Request, key: PrincipalDep) -> ApiKeyInfo | None:
    """Router-level check: role by HTTP method, map scope by the ``map_name`` path parameter."""
    if key is None:
        return None
    operation = getattr(request.scope.get("route"), "operation_id", None)
    reads = request.method in READ_METHODS or operation in READ_OPERATIONS
    needed = Role.READER if reads else Role.ROBOT
    if RANK[key.role] < RANK[needed]:
        raise Forbidden(f"a {key.role.value} key may not {request.method} here; it needs the {needed.value} role")
    map_name = request.path_params.get("map_name")
    if map_name is not None and key.map_id is not None:
        found = await run_in_threadpool(_find_map_id, request.app.state.resources.sessions, map_name)
        if found != key.map_id:
            raise Forbidden(f"this key is scoped to map {key.map_name!r}, not {map_name!r}")
    return key


def require_admin(key: Annotated[ApiKeyInfo | None, Depends(authorize)]) -> None:
    """Admin-only routes (creating maps and keys)."""
    if key is not None and key.role is not Role.ADMIN:
        raise Forbidden(f"this needs an admin key, not a {key.role.value} key")


def check_robot(key: ApiKeyInfo | None, robot: str) -> None:
    """A robot key writes only its own robot's sessions."""
    if key is not None and key.role is Role.ROBOT and key.robot is not None and key.robot != robot:
        raise Forbidden(f"this key belongs to robot {key.robot!r} and may not write sessions of {robot!r}")


AuthorizedDep = Annotated[ApiKeyInfo | None, Depends(authorize)]

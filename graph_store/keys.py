"""API keys: created with a random secret that is shown once and stored only as a hash.

A token reads ``rsg_<prefix>_<secret>``. The prefix finds the row; the secret is compared by its SHA-256 in
constant time. Tokens carry 256 bits of randomness, so a fast hash is enough: there is nothing to brute-force
that a slow hash would protect (passwords are what need scrypt or argon2).
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from graph_store.errors import NotFoundError
from graph_store.maps import ensure_robot
from graph_store.models import ApiKey, Map, Robot, Role

TOKEN_PREFIX = "rsg"


@dataclass(frozen=True)
class ApiKeyInfo:
    """An API key without its secret; ``map_name`` None means every map, ``robot`` None any robot."""

    id: uuid.UUID
    name: str
    prefix: str
    role: Role
    map_id: uuid.UUID | None
    map_name: str | None
    robot: str | None
    created_at: datetime
    expires_at: datetime | None
    revoked_at: datetime | None

    def usable(self, now: datetime) -> bool:
        """Neither revoked nor expired at ``now``."""
        return self.revoked_at is None and (self.expires_at is None or self.expires_at > now)


_PREFIX_RE = re.compile(r"[0-9a-f]{1,32}")


def _digest(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def _info(session: Session, row: ApiKey) -> ApiKeyInfo:
    map_name = session.scalars(select(Map.name).where(Map.id == row.map_id)).first() if row.map_id else None
    robot = session.scalars(select(Robot.name).where(Robot.id == row.robot_id)).first() if row.robot_id else None
    return ApiKeyInfo(
        id=row.id,
        name=row.name,
        prefix=row.prefix,
        role=row.role,
        map_id=row.map_id,
        map_name=map_name,
        robot=robot,
        created_at=row.created_at,
        expires_at=row.expires_at,
        revoked_at=row.revoked_at,
    )


def add_api_key(
    session: Session,
    *,
    name: str,
    role: Role,
    map_id: uuid.UUID | None = None,
    robot: str | None = None,
    expires_at: datetime | None = None,
) -> tuple[ApiKeyInfo, str]:
    """Create a key; returns it and its token, which is not stored and cannot be shown again."""
    if map_id is not None and session.get(Map, map_id) is None:
        raise NotFoundError(f"map {map_id} does not exist")
    prefix = secrets.token_hex(6)
    secret = secrets.token_urlsafe(32)
    row = ApiKey(
        name=name,
        prefix=prefix,
        secret_hash=_digest(secret),
        role=role,
        map_id=map_id,
        robot_id=ensure_robot(session, name=robot) if robot else None,
        expires_at=expires_at,
    )
    session.add(row)
    session.flush()
    session.refresh(row)
    return _info(session, row), f"{TOKEN_PREFIX}_{prefix}_{secret}"


def authenticate(session: Session, *, token: str, now: datetime | None = None) -> ApiKeyInfo | None:
    """The usable key a token belongs to, or None (unknown, wrong secret, revoked or expired)."""
    parts = token.split("_", 2)
    # Only the shape add_api_key mints can match; anything else (NUL, non-ASCII) must not reach the database.
    if len(parts) != 3 or parts[0] != TOKEN_PREFIX or not _PREFIX_RE.fullmatch(parts[1]) or not parts[2].isascii():
        return None
    row = session.scalars(select(ApiKey).where(ApiKey.prefix == parts[1])).one_or_none()
    if row is None or not hmac.compare_digest(row.secret_hash, _digest(parts[2])):
        return None
    info = _info(session, row)
    return info if info.usable(now or datetime.now(UTC)) else None


def list_api_keys(session: Session) -> list[ApiKeyInfo]:
    """Every key, newest first (secrets are never available)."""
    return [_info(session, row) for row in session.scalars(select(ApiKey).order_by(ApiKey.created_at.desc()))]


def revoke_api_key(session: Session, *, prefix: str) -> ApiKeyInfo:
    """Revoke the key with this prefix; it is refused from now on."""
    row = session.scalars(select(ApiKey).where(ApiKey.prefix == prefix)).one_or_none()
    if row is None:
        raise NotFoundError(f"no API key has prefix {prefix!r}")
    if row.revoked_at is None:
        row.revoked_at = func.now()
        session.flush()
        session.refresh(row)
    return _info(session, row)


def has_admin_key(session: Session) -> bool:
    """Whether a usable admin key exists (the first start creates one when none does)."""
    now = datetime.now(UTC)
    rows = session.scalars(select(ApiKey).where(ApiKey.role == Role.ADMIN, ApiKey.revoked_at.is_(None)))
    return any(row.expires_at is None or row.expires_at > now for row in rows)

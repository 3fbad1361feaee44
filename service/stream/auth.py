"""Who sent a zenoh message, and may they: the stream worker's side of the API keys in ``service/auth.py``.

Every inbound message carries its sender's token (``clients/react_sg_client/wire.py``). A session message (open, frame,
snapshot, end) needs a robot or admin key whose map scope includes the session's map; a robot key bound to a
robot writes only that robot's sessions. A where query needs at least a reader key with the map in scope. No
usable key (missing, unknown, revoked, expired) is ``unauthorized``; a key without the right is ``forbidden``.

Frames arrive many per second, so a token's key is looked up at most once per ``ttl_s`` (default 5 s): a
revoked key keeps working for at most that long after its revocation commits. Expiry is checked on every
message against the cached key's ``expires_at``, so an expired key stops at once. Unknown tokens are cached
too (a flood of bad tokens costs one lookup each per window), and the cache holds at most ``max_entries``.
"""

from __future__ import annotations

import collections
import hashlib
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime

from sqlalchemy.orm import Session, sessionmaker

from graph_store import keys
from graph_store.keys import ApiKeyInfo
from graph_store.models import Role
from react_sg_client.wire import ErrorCode, WireError
from service.auth import RANK


class TokenCache:
    """Thread-safe ``token -> ApiKeyInfo | None`` with a time to live; keyed by the token's SHA-256."""

    def __init__(
        self,
        db: sessionmaker[Session],
        *,
        ttl_s: float = 5.0,
        max_entries: int = 4096,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._db = db
        self._ttl_s = ttl_s
        self._max_entries = max_entries
        self._clock = clock
        self._entries: collections.OrderedDict[str, tuple[float, ApiKeyInfo | None]] = collections.OrderedDict()
        self._lock = threading.Lock()
        self.lookups = 0

    def key(self, token: str) -> ApiKeyInfo | None:
        """The usable key of ``token`` now, or None; from the database at most once per ``ttl_s``."""
        digest = hashlib.sha256(token.encode()).hexdigest()
        now = self._clock()
        with self._lock:
            cached = self._entries.get(digest)
        if cached is None or now - cached[0] >= self._ttl_s:
            with self._db.begin() as db:
                found = keys.authenticate(db, token=token)
            with self._lock:
                self.lookups += 1
                self._entries[digest] = (now, found)
                self._entries.move_to_end(digest)
                while len(self._entries) > self._max_entries:
                    self._entries.popitem(last=False)
        else:
            found = cached[1]
        return found if found is not None and found.usable(datetime.now(UTC)) else None


class StreamAuth:
    """The checks of the stream worker; raise :class:`WireError` ``unauthorized`` or ``forbidden``."""

    def __init__(self, db: sessionmaker[Session], *, ttl_s: float = 5.0) -> None:
        self.cache = TokenCache(db, ttl_s=ttl_s)

    def _key(self, token: str | None) -> ApiKeyInfo:
        if not token:
            raise WireError("an API key is required: send it in the message's token field", ErrorCode.UNAUTHORIZED)
        key = self.cache.key(token)
        if key is None:
            raise WireError("the API key is unknown, revoked or expired", ErrorCode.UNAUTHORIZED)
        return key

    @staticmethod
    def _check_map(key: ApiKeyInfo, map_name: str) -> None:
        if key.map_id is not None and key.map_name != map_name:
            raise WireError(f"this key is scoped to map {key.map_name!r}, not {map_name!r}", ErrorCode.FORBIDDEN)

    def session_writer(self, token: str | None, *, map_name: str, robot: str) -> ApiKeyInfo:
        """The key may write robot ``robot``'s sessions on ``map_name``."""
        key = self._key(token)
        if RANK[key.role] < RANK[Role.ROBOT]:
            raise WireError(
                f"a {key.role.value} key may not write sessions; it needs the robot role", ErrorCode.FORBIDDEN
            )
        self._check_map(key, map_name)
        if key.role is Role.ROBOT and key.robot is not None and key.robot != robot:
            raise WireError(
                f"this key belongs to robot {key.robot!r} and may not write sessions of {robot!r}",
                ErrorCode.FORBIDDEN,
            )
        return key

    def reader(self, token: str | None, *, map_name: str) -> ApiKeyInfo:
        """The key may read ``map_name``."""
        key = self._key(token)
        self._check_map(key, map_name)
        return key

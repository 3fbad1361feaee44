"""What every job of the zenoh worker shares: settings, keys, counters, the sender checks, and the way out.

:class:`StreamContext` publishes (always with congestion control BLOCK unless told otherwise: change sets and
events must reach their subscribers), refuses (log, count, keep as a warning of the session, publish on its
change-set key) and reports unexpected failures under an incident id, never with the exception's text.
"""

from __future__ import annotations

import contextlib
import logging
import uuid
from dataclasses import dataclass, field

import zenoh
from sqlalchemy.orm import Session, sessionmaker

from graph_store.errors import ConflictError, InvalidDataError, NotFoundError, StoreError
from react_sg_client.wire import ErrorCode, ErrorReply, Keys, SessionKey, WireError, encode
from service.ingest import Ingestor
from service.settings import ZenohSettings
from service.stream.auth import StreamAuth
from service.stream.sessions import SessionBoard
from service.stream.stats import StreamStats

logger = logging.getLogger(__name__)

#: Refusals that are never published on a session's change-set key: their sender may not be its robot.
_AUTH_CODES = frozenset({ErrorCode.UNAUTHORIZED, ErrorCode.FORBIDDEN})


def store_error_code(exc: StoreError) -> ErrorCode:
    """The wire's code for a store's refusal."""
    if isinstance(exc, ConflictError):
        return ErrorCode.SESSION_CLOSED
    if isinstance(exc, NotFoundError):
        return ErrorCode.NOT_FOUND
    if isinstance(exc, InvalidDataError):
        return ErrorCode.INVALID_MESSAGE
    return ErrorCode.INTERNAL


@dataclass
class StreamContext:
    """The parts the worker's jobs share; ``session`` is the zenoh session while the worker runs."""

    ingestor: Ingestor
    db: sessionmaker[Session]
    settings: ZenohSettings
    keys: Keys
    board: SessionBoard
    #: None: auth is off (a lab bench, tests) and every message is trusted.
    auth: StreamAuth | None
    stats: StreamStats = field(default_factory=StreamStats)
    session: zenoh.Session | None = None

    def put(
        self, key: str, payload: bytes, congestion: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK
    ) -> None:
        """Publish ``payload`` on ``key``."""
        assert self.session is not None, "the worker is not running"
        self.session.put(key, payload, congestion_control=congestion)

    def internal(self, what: str) -> str:
        """Log the exception being handled with a new incident id; returns the detail to answer (the id only).

        The exception's text stays in the log: a driver's message may quote SQL, table names or paths.
        """
        incident = uuid.uuid4().hex[:12]
        logger.exception("zenoh worker: incident %s: unexpected error %s", incident, what)
        self.stats.count("refused", ErrorCode.INTERNAL)
        return f"internal error (incident {incident}); the service's log has the details"

    def refuse(
        self,
        key: str,
        where: SessionKey | None,
        code: ErrorCode,
        detail: str,
        *,
        counted: bool = True,
        publish: bool = True,
        congestion: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
    ) -> ErrorReply:
        """Log, count and remember a refusal; publish it on the session's change-set key when there is one.

        Auth refusals are neither remembered nor published: whoever sent them may not be the session's robot,
        and a stranger must not make the service talk on a robot's keys (a query's refusal goes to its querier).
        ``counted=False``: the caller counted it already (an internal error); ``publish=False``: log and count only.
        """
        logger.warning("refused %s: %s: %s", key, code.value, detail)
        if counted:
            self.stats.count("refused", code)
        reply = ErrorReply(code=code, detail=detail, key=key)
        if where is not None and publish and code not in _AUTH_CODES:
            state = self.board.known(where)
            if state is not None:
                state.warnings.append(f"{key}: {code.value}: {detail}")
            with contextlib.suppress(WireError):
                self.put(self.keys.changes(where.map, where.robot, where.session), encode(reply), congestion)
        return reply

    def refuse_exception(self, key: str, where: SessionKey | None, what: str) -> ErrorReply:
        """Refuse for the exception being handled: a wire or store refusal as it is, anything else ``internal``."""
        try:
            raise
        except WireError as exc:
            return self.refuse(key, where, exc.code, str(exc))
        except StoreError as exc:
            return self.refuse(key, where, store_error_code(exc), str(exc))
        except Exception:
            detail = self.internal(what)
            return self.refuse(key, where, ErrorCode.INTERNAL, detail, counted=False)

    def check_writer(self, where: SessionKey, token: str | None) -> None:
        """Raise WireError unauthorized / forbidden unless ``token`` may write this session (auth on)."""
        if self.auth is not None:
            self.auth.session_writer(token, map_name=where.map, robot=where.robot)

    def check_reader(self, map_name: str, token: str | None) -> None:
        """Raise WireError unauthorized / forbidden unless ``token`` may read the map (auth on)."""
        if self.auth is not None:
            self.auth.reader(token, map_name=map_name)

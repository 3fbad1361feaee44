"""What this process knows of the sessions robots stream, beyond the database: the session board.

The intake, the provisional runs and the ends share it. Each open session has a :class:`SessionState` (its id,
the frames stored so far, the latest snapshot stored and handled, the refusals kept as warnings). The board
counts every message of a session from its arrival (before the gate) until it is handled (``pending``), by its
sender, keeps the sessions whose stored object layer wants a provisional run (``dirty``, latest snapshot only), and
wakes whoever waits on progress (an end waiting for what its robot announced, the provisional thread waiting for
work).

With auth on, an end waits only for the messages of its session's *vouched* senders: tokens that passed the
writer check of that session (at the gate, or the end's own). Anyone on the zenoh network can put on a robot's
keys with a token made up; those puts are refused at the gate, and while they wait for it they must not hold the
robot's end (nor, since ends are answered one at a time, every other robot's). A sender stops being vouched for
a session once the gate refuses one of its puts there as unauthorized or forbidden (its key revoked, expired or
changed): a leaked key that is revoked no longer holds the end.

The board forgets a session once it is applied (its state, its vouched senders): a process that streams for
months keeps only the sessions that are open. A message or end for an applied session is answered from the store.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from graph_store import maps, sessions
from graph_store.models import SessionStatus
from graph_store.records import SessionInfo
from react_sg_client.errors import InvalidSessionError
from react_sg_client.session import CoveredRegion as SessionRegion
from react_sg_client.wire import ErrorCode, SessionKey, SessionOpen, WireError
from service.convert import region_json
from service.ingest import Ingestor

_MAX_WARNINGS = 20
SessionName = tuple[str, str, str]
#: Who sent a message: the SHA-256 of its token (the board keeps no secrets), or None (no token, or unread).
Sender = str | None


def session_name(where: SessionKey) -> SessionName:
    """map × robot × session: what names a streamed session (a session id is only its robot's own name)."""
    return (where.map, where.robot, where.session)


def sender_of(token: str | None) -> Sender:
    """The board's name for the sender of ``token``."""
    return None if token is None else hashlib.sha256(token.encode()).hexdigest()


@dataclass
class SessionState:
    """An open session as this process tracks it: progress for the end barrier, refusals for its answer."""

    id: uuid.UUID
    map_id: uuid.UUID
    frames: set[str] = field(default_factory=set)
    frames_refused: int = 0
    snapshot_stored: int = 0
    snapshot_handled: int = 0
    closed: bool = False
    warnings: collections.deque[str] = field(default_factory=lambda: collections.deque(maxlen=_MAX_WARNINGS))
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)


class SessionBoard:
    """The sessions of this process, their progress, and the condition every job waits on."""

    def __init__(
        self, ingestor: Ingestor, db: sessionmaker[Session], *, end_wait_s: float, vouched_only: bool = False
    ) -> None:
        """``vouched_only`` (auth on): an end waits only for messages of senders vouched for its session."""
        self._ingestor = ingestor
        self._db = db
        self._end_wait_s = end_wait_s
        self._vouched_only = vouched_only
        self._states: dict[SessionName, SessionState] = {}
        self._states_lock = threading.Lock()
        #: Woken when a session's progress moves (end barrier) or a provisional run is wanted.
        self.progress = threading.Condition()
        #: Sessions whose latest stored layer wants a provisional run, with that snapshot (under ``progress``).
        self.dirty: dict[uuid.UUID, tuple[SessionKey, int]] = {}
        # Arrived messages per session not yet handled (waiting for the gate, queued in a lane or being stored),
        # under ``progress``: an end waits while its session has some, however long the gate or storing takes
        # (the first open of a map waits for the embedding model, say). Counted by sender: see ``vouch``.
        self._pending: collections.Counter[tuple[SessionName, Sender]] = collections.Counter()
        # The senders whose token passed the writer check of each session (under ``progress``). Only a session's
        # writers add to this, so it holds the open sessions of real robots (an applied one is dropped), never a
        # stranger's.
        self._vouched: dict[SessionName, set[Sender]] = {}
        # Arrived messages per session (every sender), and ends being answered per session (under ``progress``):
        # a session's vouched senders are forgotten once it has neither and is not open here.
        self._pending_sessions: collections.Counter[SessionName] = collections.Counter()
        self._ending: collections.Counter[SessionName] = collections.Counter()
        # How many sessions were forgotten: a state read from the database while one was is read again.
        self._forgotten = 0
        self.stopping = threading.Event()

    def known(self, where: SessionKey) -> SessionState | None:
        """The session's state if this process has seen it (open or closed), without asking the database."""
        with self._states_lock:
            return self._states.get(session_name(where))

    def state(self, where: SessionKey, *, open_message: SessionOpen | None = None) -> SessionState | None:
        """The session's state, from memory or the database (opening it with ``open_message``); None: applied.

        Raises WireError ``unknown_session`` when the session was never opened.
        """
        name = session_name(where)
        while True:
            with self._states_lock:
                found = self._states.get(name)
                forgotten = self._forgotten
            if found is not None:
                return None if found.closed else found
            info = self._open(open_message) if open_message is not None else self._stored(where)
            if info is None:
                raise WireError(
                    f"session {where.session!r} of robot {where.robot!r} on map {where.map!r} was never opened: "
                    f"put a SessionOpen on .../open first",
                    ErrorCode.UNKNOWN_SESSION,
                )
            if info.status is SessionStatus.APPLIED:
                return None  # not kept: an applied session is answered from the store
            state = SessionState(
                id=info.id,
                map_id=info.map_id,
                snapshot_stored=info.snapshot_sequence,
                snapshot_handled=info.snapshot_sequence,
            )
            # Frames and the snapshot stored before this process started (a restart) count toward the end
            # barrier, so the robot need not resend them.
            with self._db.begin() as db:
                state.frames = sessions.list_frame_ids(db, session_id=info.id)
            with self._states_lock:
                if self._forgotten != forgotten:
                    continue  # a session was applied and forgotten meanwhile: this one may be it, read it again
                state = self._states.setdefault(name, state)
            return None if state.closed else state

    def _stored(self, where: SessionKey) -> SessionInfo | None:
        with self._db.begin() as db:
            map_info = maps.find_map_by_name(db, name=where.map)
            if map_info is None:
                return None
            return sessions.find_session(db, map_id=map_info.id, robot=where.robot, external_id=where.session)

    def find_id(self, where: SessionKey) -> uuid.UUID | None:
        """The session's id, from memory or the store; None: never opened."""
        with self._states_lock:
            found = self._states.get(session_name(where))
        if found is not None:
            return found.id
        info = self._stored(where)
        return None if info is None else info.id

    def forget(self, where: SessionKey) -> None:
        """The session is applied: drop what this process kept of it (an end again is answered from the store)."""
        name = session_name(where)
        with self._states_lock:
            self._states.pop(name, None)
            self._forgotten += 1
        with self.progress:
            self._forget_vouched(name)

    def tracked(self) -> set[SessionName]:
        """The sessions the board keeps something of: a state, vouched senders, messages or ends in progress."""
        with self._states_lock:
            names = set(self._states)
        with self.progress:
            return names | set(self._vouched) | set(self._pending_sessions) | set(self._ending)

    def _forget_vouched(self, name: SessionName) -> None:
        """Drop the session's vouched senders unless something still needs them (call under ``progress``)."""
        if self._pending_sessions[name] or self._ending[name]:
            return
        self._pending_sessions.pop(name, None)
        self._ending.pop(name, None)
        with self._states_lock:
            open_here = name in self._states
        if not open_here:
            self._vouched.pop(name, None)

    def _open(self, message: SessionOpen) -> SessionInfo:
        region = None
        if message.covered_region is not None:
            try:
                region = [
                    entry
                    for polygon in message.covered_region
                    for entry in region_json(SessionRegion(np.asarray(polygon, dtype=np.float64))) or []
                ]
            except InvalidSessionError as exc:
                raise WireError(f"SessionOpen.covered_region: {exc}") from None
        return self._ingestor.open_session(
            map_name=message.map,
            robot=message.robot,
            external_id=message.session,
            started_at=message.started_at,
            with_images=message.with_images,
            covered_region=region,
            parameters=message.parameters.model_dump(exclude_none=True),
        )

    def arrived(self, name: SessionName, sender: Sender = None) -> None:
        """One more message of the session is on its way: waiting for the gate, queued in a lane, or being stored.

        ``sender``: as read on arrival, before any check (see :func:`sender_of`); it counts once vouched for.
        """
        with self.progress:
            self._pending[(name, sender)] += 1
            self._pending_sessions[name] += 1

    def settle(self, name: SessionName, sender: Sender = None) -> None:
        """One arrived message of the session is handled, refused or dropped (``sender`` as it arrived)."""
        with self.progress:
            entry = (name, sender)
            self._pending[entry] -= 1
            if self._pending[entry] <= 0:
                del self._pending[entry]
            self._pending_sessions[name] -= 1
            if self._pending_sessions[name] <= 0:
                # A late put of an applied session (or a stranger's) may have vouched for it again.
                self._forget_vouched(name)
            self.progress.notify_all()

    def vouch(self, name: SessionName, sender: Sender) -> None:
        """``sender`` passed the writer check of the session: its messages, queued or to come, hold its end."""
        with self.progress:
            vouched = self._vouched.setdefault(name, set())
            if sender not in vouched:
                vouched.add(sender)
                self.progress.notify_all()

    def vouched(self, name: SessionName, sender: Sender) -> bool:
        """Whether ``sender`` has passed the writer check of the session (and not failed one since)."""
        with self.progress:
            return sender in self._vouched.get(name, ())

    def unvouch(self, name: SessionName, sender: Sender) -> None:
        """``sender`` failed the writer check of the session (revoked, expired): its messages no longer hold it."""
        with self.progress:
            vouched = self._vouched.get(name)
            if vouched is not None and sender in vouched:
                vouched.discard(sender)
                self.progress.notify_all()

    @contextlib.contextmanager
    def ending(self, where: SessionKey) -> Iterator[None]:
        """While an end of the session is answered (its vouched senders are kept meanwhile)."""
        name = session_name(where)
        with self.progress:
            self._ending[name] += 1
        try:
            yield
        finally:
            with self.progress:
                self._ending[name] -= 1
                self._forget_vouched(name)

    def _waiting(self, name: SessionName) -> bool:
        """Whether messages the session's end waits for are pending (call under ``progress``)."""
        if not self._vouched_only:
            return self._pending_sessions[name] > 0
        return any((name, sender) in self._pending for sender in self._vouched.get(name, ()))

    def notify(self) -> None:
        """Wake every waiter: something moved."""
        with self.progress:
            self.progress.notify_all()

    def wait_idle(self, where: SessionKey, ready: Callable[[], bool], *, locked: bool) -> bool:
        """Wait until ``ready()``; False once the session has been idle for ``end_wait_s``.

        Idle: none of the session's messages waits for the gate, is queued in a lane or is being stored (with
        auth on, none of a vouched sender's). While some do, the wait goes on however long they take (a map's
        first open waits for the embedding model, a busy database is slow): they are what the end waits for.
        ``locked``: ``ready`` reads only memory and may run under the lock (else it may query the database, and
        runs outside it, once per wake-up).
        """
        name = session_name(where)
        idle_since = time.monotonic()
        while True:
            if not locked and ready():
                return True
            with self.progress:
                if locked and ready():
                    return True
                now = time.monotonic()
                if self._waiting(name):
                    idle_since = now
                left = self._end_wait_s - (now - idle_since)
                if left <= 0 or self.stopping.is_set():
                    return False
                self.progress.wait(min(left, 0.2))

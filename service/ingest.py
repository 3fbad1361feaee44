"""The session use cases: store a session's parts, embed, the provisional change set, apply.

A whole session (an HTTP upload, a dump on disk, or a stream that has ended) takes three transactions, each
short: store what arrived (so nothing is lost), embed the views, then match and apply under the map's lock,
taken once. The answer is made from the in-memory result (:mod:`service.change_sets`), and so are the map's
events (:mod:`service.events`), handed to :attr:`Ingestor.events` once the apply has committed. A session
that was already applied answers with its stored change set, so a resent upload is harmless.
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session, sessionmaker

from graph_store import maps, sessions
from graph_store.errors import ConflictError
from graph_store.models import SessionStatus
from graph_store.records import (
    EdgeRecord,
    FrameRecord,
    MapInfo,
    ModelInfo,
    ObservationRecord,
    SceneNodeRecord,
    SessionInfo,
)
from matcher import ChangeSet, MatchParameters
from react_sg_client.schemas import ChangeSetRead
from react_sg_client.session import SessionData
from react_sg_client.wire import MapEvents
from service.change_sets import computed_change_set, stored_change_set
from service.convert import frame_pixels, frame_record, graph_records, observation_records, region_json
from service.events import MapEventHub, map_events
from service.matching import SessionResult, ViewEmbeddingsCache, apply_session, compute_change_set
from service.views import ViewEmbedder

logger = logging.getLogger(__name__)

#: Open sessions whose provisional change set is kept (robots stream a few sessions at a time).
PROVISIONAL_CACHE_SIZE = 64


@dataclass(frozen=True)
class IngestOutcome:
    """The session's id, whether this call applied it (False: it had been applied before), its change set, and
    (applied now only) the matcher's result and the map events it made."""

    session_id: uuid.UUID
    applied_now: bool
    change_set: ChangeSetRead
    result: SessionResult | None = None
    events: MapEvents | None = None


class Ingestor:
    """Turns arriving session data into applied change sets."""

    def __init__(
        self,
        db: sessionmaker[Session],
        embedder: ViewEmbedder,
        *,
        default_visual_threshold: float,
        matching: MatchParameters | None = None,
        min_move_distance: float = 0.1,
        default_retention_sessions: int | None = None,
    ) -> None:
        self._db = db
        self._embedder = embedder
        self._default_gamma = default_visual_threshold
        self._default_retention = default_retention_sessions
        # Method and cues of sessions that do not choose their own (γ comes from each map).
        self._matching = matching or MatchParameters()
        # Provisional change sets by session, with the stored state they were computed from (LRU order).
        self._provisional: OrderedDict[uuid.UUID, tuple[tuple[Any, ...], ChangeSet]] = OrderedDict()
        self._provisional_locks: dict[uuid.UUID, threading.Lock] = {}
        self._provisional_guard = threading.Lock()
        # The view embeddings of sessions matched while open (read again only when the store's have changed).
        self._views = ViewEmbeddingsCache()
        self._min_move_distance = min_move_distance
        #: Every applied session's map events, whichever transport brought the session.
        self.events = MapEventHub()

    @property
    def default_visual_threshold(self) -> float:
        """γ given to maps created without one."""
        return self._default_gamma

    @property
    def default_retention_sessions(self) -> int | None:
        """Retention policy given to new maps (None: keep every frame)."""
        return self._default_retention

    def register_model(self, db: Session) -> ModelInfo:
        """The stored row of this process's embedding model (loads the model on first use)."""
        return self._embedder.register(db)

    def ensure_map(self, db: Session, name: str, *, with_images: bool) -> MapInfo:
        """The map called ``name``, created with this process's model when it has never been seen."""
        found = maps.find_map_by_name(db, name=name)
        if found is not None:
            return found
        model_id = self._embedder.register(db).id if with_images else None
        return maps.ensure_map(
            db,
            name=name,
            visual_threshold=self._default_gamma,
            embedding_model_id=model_id,
            retention_sessions=self._default_retention,
        )

    def open_session(
        self,
        *,
        map_name: str,
        robot: str,
        external_id: str,
        started_at: datetime | None = None,
        with_images: bool = True,
        covered_region: list[Any] | None = None,
        parameters: Mapping[str, Any] | None = None,
    ) -> SessionInfo:
        """The robot's session ``external_id`` on ``map_name``, opened (and the map created) if new.

        Idempotent: a robot that resends its opening message gets the same session back, in whatever state.
        """
        with self._db.begin() as db:
            map_info = self.ensure_map(db, map_name, with_images=with_images)
            info = sessions.find_session(db, map_id=map_info.id, robot=robot, external_id=external_id)
            if info is None:
                info = sessions.ensure_session(
                    db,
                    map_id=map_info.id,
                    robot=robot,
                    external_id=external_id,
                    started_at=started_at,
                    covered_region=covered_region,
                    parameters=parameters,
                )
            return info

    def add_frames(self, session_id: uuid.UUID, frames: Sequence[FrameRecord]) -> int:
        """Persist frames as they arrive (a frame already stored is skipped); returns how many were new."""
        with self._db.begin() as db:
            return sessions.add_frames(db, session_id=session_id, frames=frames)

    def replace_layers(
        self,
        session_id: uuid.UUID,
        observations: Sequence[ObservationRecord],
        nodes: Sequence[SceneNodeRecord] = (),
        edges: Sequence[EdgeRecord] = (),
        *,
        snapshot_sequence: int | None = None,
    ) -> bool:
        """Persist the session's latest object layer and upper layers (unchanged views keep their embeddings).

        With ``snapshot_sequence`` (a zenoh snapshot's), the sequence is stored with the layer in its transaction,
        and a snapshot not above the stored one changes nothing: returns False.
        """
        with self._db.begin() as db:
            if snapshot_sequence is not None and not sessions.advance_snapshot_sequence(
                db, session_id=session_id, sequence=snapshot_sequence
            ):
                return False
            sessions.replace_observations(db, session_id=session_id, observations=observations)
            sessions.replace_graph(db, session_id=session_id, nodes=nodes, edges=edges)
        return True

    def store(self, data: SessionData, *, parameters: Mapping[str, Any] | None = None) -> uuid.UUID:
        """Persist everything of a whole session (idempotent; an applied session is left as it is).

        ``parameters`` override the map's matching parameters for this session (e.g. ``max_travel_distance``).
        """
        return self._store(data, parameters).id

    def _store(self, data: SessionData, parameters: Mapping[str, Any] | None) -> SessionInfo:
        info = self.open_session(
            map_name=data.map_name,
            robot=data.robot,
            external_id=data.session_id,
            started_at=data.started_at,
            with_images=bool(data.frames),
            covered_region=region_json(data.covered_region),
            parameters=parameters,
        )
        if info.status is SessionStatus.OPEN:
            # One transaction, so a whole upload lands completely or not at all; the session's lock makes two
            # copies of one upload (a resend to another replica) store one after the other.
            with self._db.begin() as db:
                info = sessions.lock_session(db, session_id=info.id)
                if info.status is not SessionStatus.OPEN:
                    return info
                sessions.add_frames(db, session_id=info.id, frames=[frame_record(f) for f in data.frames])
                sessions.replace_observations(db, session_id=info.id, observations=observation_records(data))
                nodes, edges = graph_records(data)
                sessions.replace_graph(db, session_id=info.id, nodes=nodes, edges=edges)
        return info

    def provisional(self, session_id: uuid.UUID) -> ChangeSet:
        """Embed what is pending and match the open session against the map, writing no change set.

        Cached by the stored state matching reads (:func:`graph_store.sessions.get_match_state`): asking again
        while neither the session nor its map changed costs one query, not a re-embed and a re-match, and
        callers asking about one session at once wait for one computation.
        """
        with self._provisional_guard:
            lock = self._provisional_locks.setdefault(session_id, threading.Lock())
        with lock:
            with self._db.begin() as db:
                state = sessions.get_match_state(db, session_id=session_id)
            cached = self._provisional.get(session_id)
            if cached is not None and cached[0] == state:
                return cached[1]
            self.embed(session_id)
            with self._db.begin() as db:
                # The state read before the match: a write landing in between makes the entry stale, never wrong.
                state = sessions.get_match_state(db, session_id=session_id)
                change_set = compute_change_set(
                    db, session_id=session_id, defaults=self._matching, views_cache=self._views
                )
            logger.debug("session %s: provisional change set computed", session_id)
            with self._provisional_guard:
                self._provisional[session_id] = (state, change_set)
                self._provisional.move_to_end(session_id)
                while len(self._provisional) > PROVISIONAL_CACHE_SIZE:
                    evicted, _ = self._provisional.popitem(last=False)
                    self._provisional_locks.pop(evicted, None)
            return change_set

    def change_set(self, session: SessionInfo) -> ChangeSetRead:
        """The session's change set: the applied one, or a provisional one while it is open."""
        if session.sequence is not None:
            with self._db.begin() as db:
                return stored_change_set(db, session.id)
        return computed_change_set(session.id, self.provisional(session.id))

    def embed(
        self,
        session_id: uuid.UUID,
        *,
        map_id: uuid.UUID | None = None,
        progress: Callable[[int, int], None] | None = None,
        frames: Mapping[str, NDArray[np.uint8]] | None = None,
    ) -> int | None:
        """Embed the session's pending views with its map's model; returns that model's id (None: no model).

        ``map_id``: the session's map, when the caller knows it. ``progress(done, total)`` follows the views as
        they are embedded (the CLI's progress bar). ``frames``: pixels of stored frames the caller still holds,
        by external id (:meth:`ViewEmbedder.embed_session`).
        """
        with self._db.begin() as db:
            if map_id is None:
                map_id = sessions.get_session(db, session_id=session_id).map_id
            model = maps.get_map(db, map_id=map_id).embedding_model
            if model is None:
                return None
            count = self._embedder.embed_session(
                db, session_id=session_id, model=model, progress=progress, frames=frames
            )
            if count:  # finishing a session embedded before (its progress shown) has nothing left to say
                logger.info("session %s: embedded %d views", session_id, count)
            return model.id

    def finish(self, session_id: uuid.UUID) -> IngestOutcome:
        """Embed what is pending, then match and apply the session (once, however many callers finish it at once)."""
        with self._db.begin() as db:
            info = sessions.get_session(db, session_id=session_id)
        return self._finish(info)

    def _finish(self, info: SessionInfo, frames: Mapping[str, NDArray[np.uint8]] | None = None) -> IngestOutcome:
        session_id = info.id
        if info.status is SessionStatus.APPLIED:
            return self._applied_before(session_id)
        try:
            model_id = self.embed(session_id, map_id=info.map_id, frames=frames)
        except ConflictError:
            # Another caller finishing the same session (a resend racing the first upload) applied it while this
            # one embedded: the session is done, and this caller answers its change set as well.
            with self._db.begin() as db:
                if sessions.get_session(db, session_id=session_id).status is SessionStatus.APPLIED:
                    return self._applied_before(session_id)
            raise
        with self._db.begin() as db:
            result = apply_session(
                db, session_id=session_id, model_id=model_id, defaults=self._matching, map_id=info.map_id
            )
        self._views.forget(session_id)
        if result is None:
            return self._applied_before(session_id)
        logger.info(
            "session %s applied: %d matched, %d absent, %d new",
            session_id,
            len(result.change_set.matched),
            len(result.change_set.absent),
            len(result.change_set.new),
        )
        events = map_events(result, min_move_distance=self._min_move_distance)
        self.events.publish(events)
        return IngestOutcome(
            session_id=session_id,
            applied_now=True,
            change_set=computed_change_set(session_id, result.change_set, result.applied),
            result=result,
            events=events,
        )

    def _applied_before(self, session_id: uuid.UUID) -> IngestOutcome:
        with self._db.begin() as db:
            change_set = stored_change_set(db, session_id)
        return IngestOutcome(session_id=session_id, applied_now=False, change_set=change_set)

    def ingest(self, data: SessionData, *, parameters: Mapping[str, Any] | None = None) -> IngestOutcome:
        """Store, embed, match and apply a whole session (``parameters``: see :meth:`store`).

        The views are embedded from the frames in ``data``, as stored, not from the store read back and decoded.
        """
        return self._finish(self._store(data, parameters), frames=frame_pixels(data))

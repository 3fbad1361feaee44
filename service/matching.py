"""Running REACT on a stored session: a provisional change set while it is open, the final one when it ends."""

from __future__ import annotations

import dataclasses
import threading
import uuid
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from graph_store import changes, maps, sessions
from graph_store.models import Provenance, SessionStatus
from graph_store.records import AppliedChangeSet, AttributeWrite, MapInfo, ObservationRecord, SessionGraph, SessionInfo
from matcher import ChangeSet, MapState, MatchParameters, match_session
from service.convert import matcher_observations, matcher_region, places_graph


@dataclass(frozen=True)
class SessionResult:
    """A session's change set and what applying it created, with what it was matched against.

    ``before`` is the map as the matcher saw it (under the map's lock, so exactly what the session changed) and
    ``observations`` the session's object layer by symbol: what the events of the session are made of.
    """

    session: SessionInfo
    map_name: str
    change_set: ChangeSet
    applied: AppliedChangeSet
    before: MapState
    observations: Mapping[str, ObservationRecord]

    @property
    def session_id(self) -> uuid.UUID:
        """The session's id."""
        return self.session.id


#: Open sessions whose view embeddings :class:`ViewEmbeddingsCache` keeps (a 1,000-view session of 1,280
#: dimensions holds 5 MB; robots stream a few sessions at a time).
VIEW_CACHE_SESSIONS = 8

#: Session parameters a robot may override (react_sg_client.wire.SessionParameters); everything else is the default.
SESSION_PARAMETERS = (
    "visual_threshold",
    "max_travel_distance",
    "planar",
    "method",
    "unmatched_cost",
    "size_tolerance",
    "novelty_ratio",
)


def session_parameters(
    map_info: MapInfo, info: SessionInfo, defaults: MatchParameters | None = None
) -> MatchParameters:
    """The map's γ and maximum travel distance on ``defaults`` (the service's matching settings), overridden by
    what the session was opened with."""
    given: dict[str, Any] = {
        "visual_threshold": map_info.visual_threshold,
        "max_travel_distance": map_info.max_travel_distance,
    }
    given.update({k: v for k, v in info.parameters.items() if k in SESSION_PARAMETERS})
    return dataclasses.replace(defaults or MatchParameters(), **given)


def parameters_for(db: Session, session_id: uuid.UUID, defaults: MatchParameters | None = None) -> MatchParameters:
    """:func:`session_parameters` of a stored session."""
    info = sessions.get_session(db, session_id=session_id)
    return session_parameters(maps.get_map(db, map_id=info.map_id), info, defaults)


def recorded_parameters(params: MatchParameters) -> dict[str, Any]:
    """The parameters a change set was computed with, as its row stores them (JSON)."""
    return {
        "visual_threshold": params.visual_threshold,
        "max_travel_distance": params.max_travel_distance,
        "planar": params.planar,
        "method": params.method.value,
        "unmatched_cost": params.unmatched_cost,
        "unmatched_cost_by_class": [list(entry) for entry in params.unmatched_cost_by_class],
        "unmatched_cost_large": params.unmatched_cost_large,
        "large_extent": params.large_extent,
        "size_tolerance": params.size_tolerance,
        "novelty_ratio": params.novelty_ratio,
        "whitening": params.whitening,
        "calibrated_threshold": params.calibrated_threshold,
        "in_place_radius": params.in_place_radius,
        "in_place_factor": params.in_place_factor,
        "in_place_size_tolerance": params.in_place_size_tolerance,
        "rematch_factor": params.rematch_factor,
    }


@dataclass(frozen=True)
class _Match:
    """One run of the matcher on a stored session: its result and what it ran on."""

    change_set: ChangeSet
    before: MapState
    graph: SessionGraph


class ViewEmbeddingsCache:
    """The view embeddings of the last few sessions matched while open, kept while the store says they are unchanged.

    An open session is matched again on every snapshot, mostly with the views it had: one query of their
    fingerprint (:func:`graph_store.sessions.get_view_embeddings_state`) replaces reading every vector again.
    Entries are read-only arrays, so no caller can change what the next one is given.
    """

    def __init__(self, size: int = VIEW_CACHE_SESSIONS) -> None:
        self._size = size
        self._entries: OrderedDict[uuid.UUID, tuple[tuple[int, str], dict[str, NDArray[Any]]]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, db: Session, session_id: uuid.UUID) -> dict[str, NDArray[Any]]:
        """:func:`graph_store.sessions.list_view_embeddings` of the session, as stored now."""
        state = sessions.get_view_embeddings_state(db, session_id=session_id)
        with self._lock:
            entry = self._entries.get(session_id)
            if entry is not None and entry[0] == state:
                self._entries.move_to_end(session_id)
                return entry[1]
        views = sessions.list_view_embeddings(db, session_id=session_id)
        for stack in views.values():
            stack.flags.writeable = False
        # The fingerprint read before the vectors: a write landing in between makes the entry stale, never wrong.
        with self._lock:
            self._entries[session_id] = (state, views)
            self._entries.move_to_end(session_id)
            while len(self._entries) > self._size:
                self._entries.popitem(last=False)
        return views

    def forget(self, session_id: uuid.UUID) -> None:
        """Drop the session's entry (it was applied: it will not be matched open again)."""
        with self._lock:
            self._entries.pop(session_id, None)


def _match(
    db: Session, info: SessionInfo, params: MatchParameters, views_cache: ViewEmbeddingsCache | None = None
) -> _Match:
    """Match the session, as stored now, against the map as it stands now (nothing is written)."""
    # The matcher needs node embeddings only; loading every view's vector here cost more than the match.
    graph = sessions.get_session_graph(db, session_id=info.id, with_views=False)
    # View embeddings only when a cue will read them (their vectors alone, no masks or frames).
    wants_views = params.novelty_ratio_in_use() is not None or params.whitening_in_use() is not None
    views = None
    if wants_views:
        views = (
            sessions.list_view_embeddings(db, session_id=info.id)
            if views_cache is None
            else views_cache.get(db, info.id)
        )
    before = changes.get_map_state(db, map_id=info.map_id)
    change_set = match_session(
        matcher_observations(graph.observations, views),
        before,
        params,
        covered_region=matcher_region(info.covered_region),
        travel=places_graph(graph),
    )
    return _Match(change_set=change_set, before=before, graph=graph)


def compute_change_set(
    db: Session,
    *,
    session_id: uuid.UUID,
    defaults: MatchParameters | None = None,
    views_cache: ViewEmbeddingsCache | None = None,
) -> ChangeSet:
    """Match the session, as stored now, against the map as it stands now (nothing is written).

    ``views_cache`` keeps the session's view embeddings between calls (an open session's snapshots).
    """
    info = sessions.get_session(db, session_id=session_id)
    params = session_parameters(maps.get_map(db, map_id=info.map_id), info, defaults)
    return _match(db, info, params, views_cache).change_set


def _measured_attributes(observations: Sequence[ObservationRecord]) -> list[AttributeWrite]:
    """Attributes robots sent with observations: numeric lists become vectors, everything else JSON."""
    writes = []
    for observation in observations:
        for key, value in observation.attributes.items():
            is_vector = isinstance(value, list) and value and all(isinstance(v, int | float) for v in value)
            writes.append(
                AttributeWrite(
                    key=key,
                    value=None if is_vector else value,
                    vector=np.asarray(value, dtype=np.float32) if is_vector else None,
                    provenance=Provenance.MEASURED,
                    observation_symbol=observation.symbol,
                )
            )
    return writes


def apply_session(
    db: Session,
    *,
    session_id: uuid.UUID,
    model_id: int | None,
    defaults: MatchParameters | None = None,
    map_id: uuid.UUID | None = None,
) -> SessionResult | None:
    """Match and apply an open session in the caller's transaction, holding its map's lock throughout.

    Sessions of one map are thereby applied one at a time, each against the state the previous one left, even
    across service replicas. None: the session had been applied already (by another caller finishing it, a
    resent upload, or another replica), which is seen only once the lock is held. ``map_id``: the session's map,
    when the caller knows it.
    """
    if map_id is None:
        map_id = sessions.get_session(db, session_id=session_id).map_id
    maps.lock_map(db, map_id=map_id)
    info = sessions.get_session(db, session_id=session_id)
    if info.status is SessionStatus.APPLIED:
        return None
    map_info = maps.get_map(db, map_id=map_id)
    params = session_parameters(map_info, info, defaults)
    match = _match(db, info, params)
    applied = changes.apply_change_set(
        db,
        session_id=session_id,
        change_set=match.change_set,
        embedding_model_id=model_id,
        attributes=_measured_attributes(match.graph.observations),
        parameters=recorded_parameters(params),
    )
    return SessionResult(
        session=info,
        map_name=map_info.name,
        change_set=match.change_set,
        applied=applied,
        before=match.before,
        observations={o.symbol: o for o in match.graph.observations},
    )

"""Running REACT on a stored session: a provisional change set while it is open, the final one when it ends."""

from __future__ import annotations

import dataclasses
import uuid
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from graph_store import changes, maps, sessions
from graph_store.models import Provenance
from graph_store.records import AppliedChangeSet, AttributeWrite
from matcher import ChangeSet, MatchParameters, match_session
from service.convert import matcher_observations, matcher_region, places_graph


@dataclass(frozen=True)
class SessionResult:
    """A session's change set, and what applying it created (None while provisional)."""

    session_id: uuid.UUID
    change_set: ChangeSet
    applied: AppliedChangeSet | None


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


def parameters_for(db: Session, session_id: uuid.UUID, defaults: MatchParameters | None = None) -> MatchParameters:
    """The map's γ and maximum travel distance on ``defaults`` (the service's matching settings), overridden by
    what the session was opened with."""
    info = sessions.get_session(db, session_id=session_id)
    map_info = maps.get_map(db, map_id=info.map_id)
    given: dict[str, Any] = {
        "visual_threshold": map_info.visual_threshold,
        "max_travel_distance": map_info.max_travel_distance,
    }
    given.update({k: v for k, v in info.parameters.items() if k in SESSION_PARAMETERS})
    return dataclasses.replace(defaults or MatchParameters(), **given)


def recorded_parameters(params: MatchParameters) -> dict[str, Any]:
    """The parameters a change set was computed with, as its row stores them (JSON)."""
    return {
        "visual_threshold": params.visual_threshold,
        "max_travel_distance": params.max_travel_distance,
        "planar": params.planar,
        "method": params.method.value,
        "unmatched_cost": params.unmatched_cost,
        "unmatched_cost_by_class": [list(entry) for entry in params.unmatched_cost_by_class],
        "size_tolerance": params.size_tolerance,
        "novelty_ratio": params.novelty_ratio,
        "whitening": params.whitening,
        "calibrated_threshold": params.calibrated_threshold,
    }


def compute_change_set(db: Session, *, session_id: uuid.UUID, defaults: MatchParameters | None = None) -> ChangeSet:
    """Match the session, as stored now, against the map as it stands now (nothing is written)."""
    info = sessions.get_session(db, session_id=session_id)
    # The matcher needs node embeddings only; loading every view's vector here cost more than the match.
    graph = sessions.get_session_graph(db, session_id=session_id, with_views=False)
    params = parameters_for(db, session_id, defaults)
    # View embeddings only when a cue will read them (their vectors alone, no masks or frames).
    wants_views = params.novelty_ratio_in_use() is not None or params.whitening_in_use() is not None
    views = sessions.list_view_embeddings(db, session_id=session_id) if wants_views else None
    return match_session(
        matcher_observations(graph.observations, views),
        changes.get_map_state(db, map_id=info.map_id),
        params,
        covered_region=matcher_region(info.covered_region),
        travel=places_graph(graph),
    )


def _measured_attributes(db: Session, session_id: uuid.UUID) -> list[AttributeWrite]:
    """Attributes robots sent with observations: numeric lists become vectors, everything else JSON."""
    writes = []
    for observation in sessions.list_observations(db, session_id=session_id):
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
    db: Session, *, session_id: uuid.UUID, model_id: int | None, defaults: MatchParameters | None = None
) -> SessionResult:
    """Match and apply an open session in the caller's transaction, holding its map's lock throughout.

    Sessions of one map are thereby applied one at a time, each against the state the previous one left, even
    across service replicas.
    """
    info = sessions.get_session(db, session_id=session_id)
    maps.lock_map(db, map_id=info.map_id)
    change_set = compute_change_set(db, session_id=session_id, defaults=defaults)
    params = parameters_for(db, session_id, defaults)
    applied = changes.apply_change_set(
        db,
        session_id=session_id,
        change_set=change_set,
        embedding_model_id=model_id,
        attributes=_measured_attributes(db, session_id),
        parameters=recorded_parameters(params),
    )
    return SessionResult(session_id=session_id, change_set=change_set, applied=applied)

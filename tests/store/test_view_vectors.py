"""What node medians are taken of: the embedded views' vectors of named observations, and node embeddings stored
in one batch."""

from __future__ import annotations

import uuid

import numpy as np
from sqlalchemy.orm import Session

from graph_store import maps, sessions
from graph_store.records import FrameRecord, ObservationRecord, ViewRecord


def _session(db: Session, views_per_symbol: dict[str, int]) -> tuple[uuid.UUID, int]:
    """An open session of a 4-d map whose observations have the given numbers of views, none embedded."""
    model = maps.ensure_embedding_model(db, name="test-model", version="v4", dim=4)
    lab = maps.ensure_map(db, name=f"vec-{uuid.uuid4().hex[:6]}", visual_threshold=0.5, embedding_model_id=model.id)
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    frames = [
        FrameRecord(external_id=str(f), width=8, height=1, media_type="image/png", image=b"png") for f in range(4)
    ]
    sessions.add_frames(db, session_id=info.id, frames=frames)
    layer = [
        ObservationRecord(
            symbol=symbol,
            semantic_label="chair",
            position=(float(k), 0.0, 0.0),
            views=tuple(ViewRecord(frame_external_id=str(f), mask_box=(0, 0, 8, 1), mask=b"\xff") for f in range(n)),
        )
        for k, (symbol, n) in enumerate(views_per_symbol.items())
    ]
    sessions.replace_observations(db, session_id=info.id, observations=layer)
    return info.id, model.id


def test_list_view_vectors_named_symbols_in_view_order_unembedded_left_out(db: Session) -> None:
    """Only the named observations' embedded views come back, in view order; one with none is left out."""
    session_id, model_id = _session(db, {"O(1)": 3, "O(2)": 1, "O(3)": 1})
    pending = sessions.list_views_to_embed(db, session_id=session_id, model_id=model_id)
    by_symbol: dict[str, list[int]] = {}
    for view in pending:
        by_symbol.setdefault(view.observation_symbol, []).append(view.view_id)
    first, _, third = sorted(by_symbol["O(1)"])
    # Values a half-precision store keeps exactly, so the comparison below is bit for bit either way.
    vectors = {
        first: np.array([0.5, 1.0, -2.0, 4.0], np.float32),
        third: np.array([8.0, -0.25, 0.0, 1.5], np.float32),
        by_symbol["O(2)"][0]: np.ones(4, np.float32),
    }
    sessions.set_view_embeddings(db, model_id=model_id, embeddings=vectors)
    read = sessions.list_view_vectors(db, session_id=session_id, symbols={"O(1)", "O(3)"})
    assert list(read) == ["O(1)"] and read["O(1)"].dtype == np.float32
    assert np.array_equal(read["O(1)"], np.stack([vectors[first], vectors[third]]))
    assert sessions.list_view_vectors(db, session_id=session_id, symbols=set()) == {}


def test_set_observation_embeddings_many_observations_each_its_own_vector(db: Session) -> None:
    """Node embeddings of several observations stored in one batch land on their own observation, dimension set."""
    session_id, _ = _session(db, {"O(1)": 1, "O(2)": 1, "O(3)": 1})
    given = {"O(1)": np.full(4, 1.0, np.float32), "O(3)": np.full(4, 3.0, np.float32)}
    sessions.set_observation_embeddings(db, session_id=session_id, embeddings=given)
    stored = {o.symbol: o.embedding for o in sessions.list_observations(db, session_id=session_id)}
    assert stored["O(2)"] is None
    assert np.array_equal(stored["O(1)"], given["O(1)"]) and np.array_equal(stored["O(3)"], given["O(3)"])
    assert sessions.list_unembedded_symbols(db, session_id=session_id) == ["O(2)"]

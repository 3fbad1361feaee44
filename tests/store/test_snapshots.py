"""Online snapshots of an object layer: what a resent layer keeps (view rows, node embeddings) and what it drops."""

from __future__ import annotations

import uuid

import numpy as np
import pytest
from sqlalchemy.orm import Session

from graph_store import maps, sessions, vectors
from graph_store.errors import InvalidDataError
from graph_store.records import FrameRecord, ObservationRecord, ViewRecord


def _layer(mask: bytes, view_embedding: np.ndarray | None = None) -> list[ObservationRecord]:
    view = ViewRecord(frame_external_id="0", mask_box=(0, 0, 8, 1), mask=mask, embedding=view_embedding)
    return [ObservationRecord(symbol="O(1)", semantic_label="chair", position=(1.0, 0.0, 0.0), views=(view,))]


def _open(db: Session) -> uuid.UUID:
    model = maps.ensure_embedding_model(db, name="test-model", version="v4", dim=4)
    lab = maps.ensure_map(db, name=f"snap-{uuid.uuid4().hex[:6]}", visual_threshold=0.5, embedding_model_id=model.id)
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    frame = FrameRecord(external_id="0", width=8, height=1, media_type="image/png", image=b"png")
    sessions.add_frames(db, session_id=info.id, frames=[frame])
    return info.id


def test_replace_observations_unchanged_views_keep_node_embedding(db: Session) -> None:
    """Resending a layer with the same views keeps the view embeddings and the node embedding derived from them."""
    session_id = _open(db)
    vector = np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32)
    sessions.replace_observations(db, session_id=session_id, observations=_layer(b"\xff", vector))
    sessions.set_observation_embeddings(db, session_id=session_id, embeddings={"O(1)": vector})
    assert sessions.list_unembedded_symbols(db, session_id=session_id) == []

    sessions.replace_observations(db, session_id=session_id, observations=_layer(b"\xff"))
    (observation,) = sessions.list_observations(db, session_id=session_id, with_views=True)
    assert observation.embedding is not None and np.allclose(observation.embedding, vector)
    assert observation.views[0].embedding is not None and np.allclose(observation.views[0].embedding, vector)


def test_replace_observations_changed_view_clears_node_embedding(db: Session) -> None:
    """A view whose mask changed is a new view: its node embedding is dropped until its views are embedded again."""
    session_id = _open(db)
    vector = np.array([0.0, 1.0, 0.0, 0.0], dtype=np.float32)
    sessions.replace_observations(db, session_id=session_id, observations=_layer(b"\xff", vector))
    sessions.set_observation_embeddings(db, session_id=session_id, embeddings={"O(1)": vector})

    sessions.replace_observations(db, session_id=session_id, observations=_layer(b"\x0f"))
    assert sessions.list_unembedded_symbols(db, session_id=session_id) == ["O(1)"]
    (observation,) = sessions.list_observations(db, session_id=session_id, with_views=True, symbols=["O(1)"])
    assert observation.embedding is None and observation.views[0].embedding is None
    assert sessions.list_observations(db, session_id=session_id, symbols=["O(2)"]) == []


def _three_views(db: Session) -> tuple[uuid.UUID, int]:
    """An open session whose one observation O(1) has three views, none embedded; and the model's id."""
    session_id = _open(db)
    model_id = maps.ensure_embedding_model(db, name="test-model", version="v4", dim=4).id
    extra = [FrameRecord(external_id=f, width=8, height=1, media_type="image/png", image=b"png") for f in "12"]
    sessions.add_frames(db, session_id=session_id, frames=extra)
    views = tuple(ViewRecord(frame_external_id=f, mask_box=(0, 0, 8, 1), mask=b"\xff", embedding=None) for f in "012")
    layer = [ObservationRecord(symbol="O(1)", semantic_label="chair", position=(1.0, 0.0, 0.0), views=views)]
    sessions.replace_observations(db, session_id=session_id, observations=layer)
    return session_id, model_id


def test_set_view_embeddings_many_views_stored_and_missing_view_skipped(db: Session) -> None:
    """Every pending view gets its vector and the model in one batch; an id no longer stored is skipped."""
    session_id, model_id = _three_views(db)
    pending = sessions.list_views_to_embed(db, session_id=session_id, model_id=model_id)
    assert len(pending) == 3
    vectors = {v.view_id: np.full(4, float(k), dtype=np.float32) for k, v in enumerate(pending)}
    missing = max(vectors) + 1000
    sessions.set_view_embeddings(db, model_id=model_id, embeddings={**vectors, missing: np.ones(4, np.float32)})
    assert sessions.list_views_to_embed(db, session_id=session_id, model_id=model_id) == []
    (observation,) = sessions.list_observations(db, session_id=session_id, with_views=True)
    stored = sorted(float(v.embedding[0]) for v in observation.views if v.embedding is not None)
    assert stored == [0.0, 1.0, 2.0]


def test_list_view_embeddings_binary_read_is_bit_exact(db: Session) -> None:
    """View vectors read in pgvector's binary form come back as the half-precision values stored, in view order."""
    session_id, model_id = _three_views(db)
    pending = sessions.list_views_to_embed(db, session_id=session_id, model_id=model_id)
    rng = np.random.default_rng(3)
    views = {v.view_id: (rng.normal(size=4) * 10.0 ** rng.integers(-6, 3, 4)).astype(np.float32) for v in pending}
    sessions.set_view_embeddings(db, model_id=model_id, embeddings=views)
    sessions.set_observation_embeddings(db, session_id=session_id, embeddings={"O(1)": np.ones(4, np.float32)})
    read = sessions.list_view_embeddings(db, session_id=session_id)
    assert list(read) == ["O(1)"] and read["O(1)"].dtype == np.float32
    assert np.array_equal(read["O(1)"], np.stack([vectors.as_stored_view(views[k]) for k in sorted(views)]))
    (observation,) = sessions.list_observations(db, session_id=session_id, with_views=True)
    assert np.array_equal(np.stack([v.embedding for v in observation.views]), read["O(1)"])


def test_set_view_embeddings_beyond_half_range_refused_naming_view_and_value(db: Session) -> None:
    """A view value beyond ±65,504 (half precision's largest) is refused naming the view, index and value."""
    session_id, model_id = _three_views(db)
    first = sessions.list_views_to_embed(db, session_id=session_id, model_id=model_id)[0].view_id
    wide = np.array([0.5, -70000.0, 1.0, 65504.0], dtype=np.float32)
    with pytest.raises(InvalidDataError, match=rf"view {first} embedding has value -70000 at index 1: .*±65504"):
        sessions.set_view_embeddings(db, model_id=model_id, embeddings={first: wide})
    edge = np.array([65504.0, -65504.0, 0.0, 1.0], dtype=np.float32)
    sessions.set_view_embeddings(db, model_id=model_id, embeddings={first: edge})
    (observation,) = sessions.list_observations(db, session_id=session_id, with_views=True)
    assert any(v.embedding is not None and np.array_equal(v.embedding, edge) for v in observation.views)


def test_replace_observations_view_beyond_half_range_refused_naming_observation(db: Session) -> None:
    """A resent layer whose view embedding holds 1e5 is refused naming the observation before any insert."""
    session_id, _ = _three_views(db)
    views = (ViewRecord(frame_external_id="0", mask_box=(0, 0, 8, 1), mask=b"\xff", embedding=np.full(4, 1e5)),)
    layer = [ObservationRecord(symbol="O(2)", semantic_label="chair", position=(2.0, 0.0, 0.0), views=views)]
    with pytest.raises(InvalidDataError, match=r"observation O\(2\) view embedding has value 100000 at index 0"):
        sessions.replace_observations(db, session_id=session_id, observations=layer)

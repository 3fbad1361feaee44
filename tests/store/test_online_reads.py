"""What an online snapshot reads on every cycle: the view embeddings' fingerprint, and vectors in binary form."""

from __future__ import annotations

import dataclasses
import uuid

import numpy as np
from pgvector.sqlalchemy import HALFVEC
from sqlalchemy import bindparam, text
from sqlalchemy.orm import Session

from graph_store import maps, sessions
from graph_store.records import FrameRecord, ObservationRecord, ViewRecord
from graph_store.vectors import from_binary

DIM = 4


def _session(db: Session, frames: str = "012") -> tuple[uuid.UUID, int]:
    """An open session on a fresh map of a 4-d model, with frames named by the characters of ``frames``."""
    model = maps.ensure_embedding_model(db, name="test-model", version="v4", dim=DIM)
    lab = maps.ensure_map(db, name=f"online-{uuid.uuid4().hex[:6]}", visual_threshold=0.5, embedding_model_id=model.id)
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    records = [FrameRecord(external_id=f, width=8, height=1, media_type="image/png", image=b"png") for f in frames]
    sessions.add_frames(db, session_id=info.id, frames=records)
    return info.id, model.id


def _layer(frames: str) -> list[ObservationRecord]:
    views = tuple(ViewRecord(frame_external_id=f, mask_box=(0, 0, 8, 1), mask=b"\xff") for f in frames)
    return [ObservationRecord(symbol="O(1)", semantic_label="chair", position=(1.0, 0.0, 0.0), views=views)]


def _embed(db: Session, session_id: uuid.UUID, model_id: int, offset: float) -> dict[int, np.ndarray]:
    """Give every view of the session a vector (``offset`` + its rank), in a transaction of its own."""
    with db.begin_nested():
        # Every view: no model has id 0, so none counts as embedded by it.
        ids = sorted(v.view_id for v in sessions.list_views_to_embed(db, session_id=session_id, model_id=0))
        vectors = {i: np.full(DIM, offset + k, dtype=np.float32) for k, i in enumerate(ids)}
        sessions.set_view_embeddings(db, model_id=model_id, embeddings=vectors)
        sessions.set_observation_embeddings(db, session_id=session_id, embeddings={"O(1)": np.ones(DIM, np.float32)})
    return vectors


def test_get_view_embeddings_state_resent_layer_unchanged_rewrite_changed(db: Session) -> None:
    """The fingerprint stays while a snapshot resends the same views, and moves when a view is embedded again."""
    session_id, model_id = _session(db)
    with db.begin_nested():
        sessions.replace_observations(db, session_id=session_id, observations=_layer("012"))
    empty = sessions.get_view_embeddings_state(db, session_id=session_id)
    assert empty[0] == 0
    _embed(db, session_id, model_id, 0.0)
    embedded = sessions.get_view_embeddings_state(db, session_id=session_id)
    assert embedded[0] == 3 and embedded != empty

    with db.begin_nested():
        sessions.replace_observations(db, session_id=session_id, observations=_layer("012"))
    assert sessions.get_view_embeddings_state(db, session_id=session_id) == embedded

    _embed(db, session_id, model_id, 10.0)  # the same views, the same count and ids, other vectors
    rewritten = sessions.get_view_embeddings_state(db, session_id=session_id)
    assert rewritten[0] == 3 and rewritten != embedded


def test_get_view_embeddings_state_view_dropped_or_replaced_changes(db: Session) -> None:
    """A snapshot that drops a view, or replaces one with a new mask, changes the fingerprint."""
    session_id, model_id = _session(db)
    with db.begin_nested():
        sessions.replace_observations(db, session_id=session_id, observations=_layer("012"))
    _embed(db, session_id, model_id, 0.0)
    before = sessions.get_view_embeddings_state(db, session_id=session_id)

    with db.begin_nested():
        sessions.replace_observations(db, session_id=session_id, observations=_layer("01"))
    # Its views changed, so the node lost its embedding; the embedding step gives it back.
    assert sessions.get_view_embeddings_state(db, session_id=session_id)[0] == 0
    with db.begin_nested():
        sessions.set_observation_embeddings(db, session_id=session_id, embeddings={"O(1)": np.ones(DIM, np.float32)})
    dropped = sessions.get_view_embeddings_state(db, session_id=session_id)
    assert dropped[0] == 2 and dropped != before

    (kept,) = _layer("0")
    other_mask = ViewRecord(frame_external_id="1", mask_box=(0, 0, 8, 1), mask=b"\x0f")
    layer = [dataclasses.replace(kept, views=(*kept.views, other_mask))]
    with db.begin_nested():
        sessions.replace_observations(db, session_id=session_id, observations=layer)
    _embed(db, session_id, model_id, 0.0)
    replaced = sessions.get_view_embeddings_state(db, session_id=session_id)
    assert replaced[0] == 2 and replaced not in (before, dropped)


def test_list_observations_node_embedding_binary_read_is_bit_exact(db: Session) -> None:
    """Node embeddings read in pgvector's binary form are the float32 values stored."""
    session_id, _ = _session(db)
    sessions.replace_observations(db, session_id=session_id, observations=_layer("0"))
    rng = np.random.default_rng(4)
    vector = (rng.normal(size=DIM) * 10.0 ** rng.integers(-6, 3, DIM)).astype(np.float32)
    sessions.set_observation_embeddings(db, session_id=session_id, embeddings={"O(1)": vector})
    (observation,) = sessions.list_observations(db, session_id=session_id)
    assert observation.embedding is not None and observation.embedding.dtype == np.float32
    assert np.array_equal(observation.embedding, vector)


def test_replace_observations_resent_view_with_vector_rewritten_in_place(db: Session) -> None:
    """A resent view with the same mask and a vector of its own keeps its row and takes the new vector."""
    session_id, model_id = _session(db)
    with db.begin_nested():
        sessions.replace_observations(db, session_id=session_id, observations=_layer("01"))
    ids = sorted(_embed(db, session_id, model_id, 0.0))
    vector = np.array([0.5, -1.5, 2.0, 4.0], dtype=np.float32)
    (kept,) = _layer("01")
    resent = dataclasses.replace(kept, views=(dataclasses.replace(kept.views[0], embedding=vector), kept.views[1]))
    with db.begin_nested():
        sessions.replace_observations(db, session_id=session_id, observations=[resent])
    assert sorted(v.view_id for v in sessions.list_views_to_embed(db, session_id=session_id, model_id=0)) == ids
    (observation,) = sessions.list_observations(db, session_id=session_id, with_views=True)
    first, second = (v.embedding for v in observation.views)
    assert first is not None and np.array_equal(first, vector)
    assert second is not None and np.array_equal(second, np.full(DIM, 1.0, dtype=np.float32))


def test_get_match_state_embeddings_rewritten_in_place_changes(db: Session) -> None:
    """Views or a node embedded again at the same dimension (a retrained model of the same size) change the state."""
    session_id, model_id = _session(db)
    retrained = maps.ensure_embedding_model(db, name="test-model", version="v4-retrained", dim=DIM)
    with db.begin_nested():
        sessions.replace_observations(db, session_id=session_id, observations=_layer("012"))
    _embed(db, session_id, model_id, 0.0)
    embedded = sessions.get_match_state(db, session_id=session_id)
    with db.begin_nested():
        sessions.replace_observations(db, session_id=session_id, observations=_layer("012"))
    assert sessions.get_match_state(db, session_id=session_id) == embedded  # a resent layer writes nothing

    with db.begin_nested():  # the views alone, by another model of the same dimension: same ids, counts, dims
        ids = [v.view_id for v in sessions.list_views_to_embed(db, session_id=session_id, model_id=retrained.id)]
        vectors = {i: np.full(DIM, 7.0 + k, dtype=np.float32) for k, i in enumerate(ids)}
        sessions.set_view_embeddings(db, model_id=retrained.id, embeddings=vectors)
    views_again = sessions.get_match_state(db, session_id=session_id)
    assert views_again != embedded

    with db.begin_nested():  # the node alone, its vector rewritten at the same dimension
        sessions.set_observation_embeddings(db, session_id=session_id, embeddings={"O(1)": np.zeros(DIM, np.float32)})
    assert sessions.get_match_state(db, session_id=session_id) not in (embedded, views_again)


def test_set_view_embeddings_binary_bind_stores_what_text_stored(db: Session) -> None:
    """Views and nodes written in binary hold bit for bit what pgvector's text binding stores for the same vectors."""
    session_id, model_id = _session(db)
    with db.begin_nested():
        sessions.replace_observations(db, session_id=session_id, observations=_layer("01"))
    first, second = sorted(v.view_id for v in sessions.list_views_to_embed(db, session_id=session_id, model_id=0))
    # Values that round to half precision at a tie, subnormal, and near its largest: the rounding must agree.
    vector = np.array([0.1, 1.0 + 2.0**-11, 6.0e-8, -65504.0], dtype=np.float32)
    with db.begin_nested():
        sessions.set_view_embeddings(db, model_id=model_id, embeddings={first: vector})
        sessions.set_observation_embeddings(db, session_id=session_id, embeddings={"O(1)": vector})
        db.execute(  # the text path: pgvector's SQLAlchemy types bind the vectors as text
            text("UPDATE view SET embedding = :v WHERE id = :id").bindparams(bindparam("v", type_=HALFVEC())),
            {"v": vector, "id": second},
        )
    sent = dict(
        db.execute(
            text("SELECT id, halfvec_send(embedding) FROM view WHERE id IN (:a, :b)"), {"a": first, "b": second}
        ).all()
    )
    assert bytes(sent[first]) == bytes(sent[second])
    assert np.array_equal(from_binary(bytes(sent[first])), vector.astype(np.float16).astype(np.float32))
    (node,) = sessions.list_observations(db, session_id=session_id)
    assert np.asarray(node.embedding, dtype=np.float32).tobytes() == vector.tobytes()

"""The view embeddings an open session's provisional change sets reuse between snapshots (service.matching)."""

from __future__ import annotations

import uuid

import numpy as np
from sqlalchemy.orm import Session

from graph_store import maps, sessions
from graph_store.records import FrameRecord, ObservationRecord, ViewRecord
from service.matching import ViewEmbeddingsCache, compute_change_set
from service.settings import MatchingSettings

DIM = 8
VIEWS = 8  # per node: enough for whitening to run (matcher.whitening.MIN_MEDIAN_VIEWS)


def _open_session(db: Session) -> tuple[uuid.UUID, int]:
    """An open session of four chairs with eight views each, on a map of an 8-d model; and the model's id."""
    model = maps.ensure_embedding_model(db, name="test-model", version="v8", dim=DIM)
    lab = maps.ensure_map(db, name=f"prov-{uuid.uuid4().hex[:6]}", visual_threshold=0.5, embedding_model_id=model.id)
    info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    frames = [
        FrameRecord(external_id=str(f), width=8, height=1, media_type="image/png", image=b"png") for f in range(VIEWS)
    ]
    sessions.add_frames(db, session_id=info.id, frames=frames)
    views = tuple(ViewRecord(frame_external_id=str(f), mask_box=(0, 0, 8, 1), mask=b"\xff") for f in range(VIEWS))
    layer = [
        ObservationRecord(symbol=f"O({k})", semantic_label="chair", position=(2.0 * k, 0.0, 0.0), views=views)
        for k in range(4)
    ]
    with db.begin_nested():
        sessions.replace_observations(db, session_id=info.id, observations=layer)
    return info.id, model.id


def _embed(db: Session, session_id: uuid.UUID, model_id: int, seed: int) -> None:
    """Every view a vector drawn from ``seed``, and each node the median of its views, in a transaction of its own."""
    rng = np.random.default_rng(seed)
    with db.begin_nested():
        # Every view: no model has id 0, so none counts as embedded by it.
        pending = sessions.list_views_to_embed(db, session_id=session_id, model_id=0)
        vectors = {v.view_id: rng.normal(size=DIM).astype(np.float32) for v in pending}
        sessions.set_view_embeddings(db, model_id=model_id, embeddings=vectors)
        medians = {
            symbol: np.median(np.stack([vectors[v.view_id] for v in pending if v.observation_symbol == symbol]), axis=0)
            for symbol in {v.observation_symbol for v in pending}
        }
        sessions.set_observation_embeddings(db, session_id=session_id, embeddings=medians)


def test_view_embeddings_cache_unchanged_views_read_once(db: Session) -> None:
    """Asked again while the stored views are unchanged, the cache answers with what it read, read-only."""
    session_id, model_id = _open_session(db)
    _embed(db, session_id, model_id, seed=1)
    cache = ViewEmbeddingsCache()
    first = cache.get(db, session_id)
    assert cache.get(db, session_id) is first
    fresh = sessions.list_view_embeddings(db, session_id=session_id)
    assert sorted(first) == sorted(fresh) and all(np.array_equal(first[s], fresh[s]) for s in fresh)
    assert not first["O(0)"].flags.writeable


def test_compute_change_set_views_rewritten_in_place_cache_reads_them_again(db: Session) -> None:
    """Views embedded again (same rows, other vectors) give the change set of the new vectors, cache or not."""
    session_id, model_id = _open_session(db)
    _embed(db, session_id, model_id, seed=1)
    defaults = MatchingSettings().parameters()
    cache = ViewEmbeddingsCache()
    before = compute_change_set(db, session_id=session_id, defaults=defaults, views_cache=cache)
    assert before.visual_scale is not None  # whitening ran: the views were read

    _embed(db, session_id, model_id, seed=2)
    cached = compute_change_set(db, session_id=session_id, defaults=defaults, views_cache=cache)
    uncached = compute_change_set(db, session_id=session_id, defaults=defaults)
    assert cached.visual_scale == uncached.visual_scale != before.visual_scale
    assert cached.new == uncached.new and cached.matched == uncached.matched


def test_view_embeddings_cache_beyond_size_oldest_session_read_again(db: Session) -> None:
    """The cache keeps the sessions used last: one pushed out is read again, the others are not."""
    first, model_id = _open_session(db)
    second, _ = _open_session(db)
    _embed(db, first, model_id, seed=1)
    _embed(db, second, model_id, seed=2)
    cache = ViewEmbeddingsCache(size=1)
    kept = cache.get(db, first)
    cache.get(db, second)
    again = cache.get(db, first)
    assert again is not kept and all(np.array_equal(again[s], kept[s]) for s in kept)
    assert cache.get(db, first) is again

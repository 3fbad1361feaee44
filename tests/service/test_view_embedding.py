"""Embedding a session's stored views with the real default model, from held frames or read back from the store."""

from __future__ import annotations

import numpy as np
from sqlalchemy.orm import Session

from graph_store import maps, sessions
from lab.camera_sessions import box_session, smooth_frames
from matcher.embedding import DEFAULT_BACKBONE
from service.convert import frame_pixels, frame_record, observation_records
from service.views import ViewEmbedder


def test_embed_session_held_frames_same_vectors_as_frames_read_back(db: Session) -> None:
    """Views embedded from the frames the caller holds get the vectors the stored PNGs would give, bit for bit."""
    embedder = ViewEmbedder(DEFAULT_BACKBONE, num_threads=1)
    model = embedder.register(db)
    lab = maps.ensure_map(db, name="held-frames", visual_threshold=0.5, embedding_model_id=model.id)
    rng = np.random.default_rng(5)
    data = box_session("s", 2, 2, smooth_frames(3, rng), rng, shift=0.0, map_name="held-frames")
    read: dict[str, list[np.ndarray]] = {}
    for name, frames in (("read back", None), ("held", frame_pixels(data))):
        info = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id=name)
        sessions.add_frames(db, session_id=info.id, frames=[frame_record(f) for f in data.frames])
        sessions.replace_observations(db, session_id=info.id, observations=observation_records(data))
        assert embedder.embed_session(db, session_id=info.id, model=model, frames=frames) == 4
        observations = sessions.list_observations(db, session_id=info.id, with_views=True)
        read[name] = [v.embedding for o in observations for v in o.views] + [o.embedding for o in observations]
    assert all(v is not None for v in read["held"]) and len(read["held"]) == 6
    assert all(np.array_equal(a, b) for a, b in zip(read["held"], read["read back"], strict=True))

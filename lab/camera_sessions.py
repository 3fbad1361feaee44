"""Synthetic camera sessions for the benchmarks: smooth frames, box masks and cached view embeddings.

What ``benchmarks/online_latency.py``, ``benchmarks/storage.py`` and ``benchmarks/ingest_throughput.py`` store:
320x240 frames that encode as real PNGs, ``objects`` objects of eight classes on a grid, each with real
bit-packed box masks, and (for runs that must not spend their time in the model) synthetic view embeddings
stored under a registered model, as a model run would have cached them: objects of one class share a mean,
views scatter around their object. Nothing here downloads or renders.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from graph_store import sessions
from react_sg_client.session import CameraIntrinsics, Frame, ObjectNode, SessionData, View

#: The map the benchmarks' sessions go to (unless told another).
MAP_NAME = "online-bench"
WIDTH, HEIGHT = 320, 240


def smooth_frames(count: int, rng: np.random.Generator) -> tuple[Frame, ...]:
    """``count`` posed 320x240 frames: a gradient plus noise, which compresses like a camera's images."""
    intrinsics = CameraIntrinsics(width=WIDTH, height=HEIGHT, fx=250.0, fy=250.0, cx=WIDTH / 2, cy=HEIGHT / 2)
    base = np.linspace(0, 200, WIDTH, dtype=np.float64)[None, :, None] + np.zeros((HEIGHT, 1, 3))
    return tuple(
        Frame(
            id=i,
            rgb=np.clip(base + rng.normal(0, 8, (HEIGHT, WIDTH, 3)), 0, 255).astype(np.uint8),
            world_T_camera=np.eye(4),
            intrinsics=intrinsics,
            stamp=float(i),
        )
        for i in range(count)
    )


def box_session(
    external_id: str,
    objects: int,
    views: int,
    frames: tuple[Frame, ...],
    rng: np.random.Generator,
    shift: float,
    *,
    map_name: str = MAP_NAME,
) -> SessionData:
    """``objects`` objects (symbols O(0).. with fixed classes) on a 1.5 m grid, each moved by ``shift`` (normal,
    in x and y) and with ``views`` box masks on random frames."""
    nodes = []
    for k in range(objects):
        masks = []
        for f in sorted(rng.choice(len(frames), size=min(views, len(frames)), replace=False).tolist()):
            mask = np.zeros((HEIGHT, WIDTH), dtype=np.bool_)
            x0, y0 = int(rng.integers(0, WIDTH - 60)), int(rng.integers(0, HEIGHT - 60))
            mask[y0 : y0 + int(rng.integers(20, 60)), x0 : x0 + int(rng.integers(20, 60))] = True
            masks.append(View(frame_id=f, mask=mask))
        position = np.array([(k % 10) * 1.5, (k // 10) * 1.5, 0.4]) + rng.normal(0, shift, 3) * (1, 1, 0)
        label = f"class-{k % 8}"
        nodes.append(ObjectNode(symbol=f"O({k})", semantic_label=label, position=position, views=tuple(masks)))
    return SessionData(
        map_name=map_name,
        robot="robot-0",
        session_id=external_id,
        started_at=datetime(2025, 1, 1, tzinfo=UTC),
        frames=frames,
        objects=tuple(nodes),
    )


def store_view_embeddings(
    db: sessionmaker[Session], session_id: uuid.UUID, model_id: int, dim: int, seed: int, kinds_seed: int | None = None
) -> int:
    """Store synthetic embeddings for every pending view of the session: what a model run would have cached.

    The 8 kinds' centres come from ``kinds_seed`` when given (so that sessions seeded differently show the same
    objects), else from ``seed`` with the views' noise.
    """
    rng = np.random.default_rng(seed)
    kinds = (rng if kinds_seed is None else np.random.default_rng(kinds_seed)).normal(size=(8, dim))
    with db.begin() as s:
        pending = sessions.list_views_to_embed(s, session_id=session_id, model_id=model_id)
        vectors = {}
        for view in pending:
            k = int(view.observation_symbol[2:-1])
            # Objects of one class look alike; every fifth one differs more (another design of the same class).
            vector = kinds[k % 8] + rng.normal(0, 0.05, dim) + (0 if k % 5 else rng.normal(0, 0.2, dim))
            vectors[view.view_id] = (vector / np.linalg.norm(vector)).astype(np.float32)
        sessions.set_view_embeddings(s, model_id=model_id, embeddings=vectors)
    return len(vectors)

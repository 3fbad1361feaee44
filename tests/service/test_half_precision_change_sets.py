"""Half-precision view storage moves no change set: a generated scene through the store against float32 inputs.

The store keeps view embeddings at half precision (migration 0009), so node medians and the matcher's view cues
read rounded values. Three sessions of a small generated scene (identical chairs, twins, a removal, a return, a
newcomer, moves) go through the service's ingest path on the real Postgres; the same sessions are matched in
memory by the matcher from the float32 view embeddings, once as they are and once rounded through float16. All
three runs must agree on every decision and pair.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from datetime import UTC, datetime

import numpy as np
import pytest
from sqlalchemy.orm import Session, sessionmaker

from graph_store import database, maps, sessions
from matcher import ChangeSet, MapState, MatchParameters, apply_to_map_state, match_session, median_embedding
from react_sg_client.session import CameraIntrinsics, Frame, ObjectNode, SessionData, View
from service.convert import matcher_observations, observation_records
from service.ingest import Ingestor
from service.settings import MatchingSettings
from service.views import ViewEmbedder

DIM = 128
GAMMA = 0.38
# Six views a node or more is when the service's viewpoint whitening runs: the test covers it too.
VIEWS = 6
FRAMES = 8
WIDTH, HEIGHT = 32, 24
# (symbol, class, kind, x, y): kinds are looks; objects of one kind are identical copies (one cluster).
SCENE: tuple[tuple[str, str, int, float, float], ...] = (
    *((f"chair-{i}", "chair", 0, 1.5 * i, 0.0) for i in range(6)),
    ("chair-arm-0", "chair", 1, 0.0, 3.0),
    ("chair-arm-1", "chair", 1, 1.5, 3.0),
    ("table-0", "table", 2, 0.0, 6.0),
    ("table-1", "table", 2, 2.0, 6.0),
    ("table-2", "table", 2, 4.0, 6.0),
    ("lamp-0", "lamp", 3, 6.0, 3.0),
    ("lamp-1", "lamp", 4, 7.0, 3.0),
    ("mug-0", "mug", 5, 0.5, 6.2),
    ("mug-1", "mug", 6, 2.5, 6.2),
)
# Per session: who is there (by symbol) and who came new.
PRESENT = (
    {s for s, *_ in SCENE},
    {s for s, *_ in SCENE} - {"chair-2", "mug-1"} | {"mug-new"},
    {s for s, *_ in SCENE} - {"lamp-1"} | {"mug-new"},
)
NEWCOMER = ("mug-new", "mug", 7, 4.5, 6.2)
# Node symbols as robots send them (O(n)), by name.
SYMBOL = {name: f"O({n})" for n, (name, *_) in enumerate((*SCENE, NEWCOMER))}


def _kinds(rng: np.random.Generator) -> np.ndarray:
    """Non-negative, sparse, unit-length looks: as the default model's pooled features are (a third above 0)."""
    raw = np.maximum(rng.normal(size=(8, DIM)), 0.0) * (rng.random(size=(8, DIM)) < 0.5)
    return raw / np.linalg.norm(raw, axis=1, keepdims=True)


def _session_data(k: int, rng: np.random.Generator) -> SessionData:
    """Session ``k``: the objects present, moved a little, each with ``VIEWS`` masks on tiny frames."""
    intrinsics = CameraIntrinsics(width=WIDTH, height=HEIGHT, fx=30.0, fy=30.0, cx=WIDTH / 2, cy=HEIGHT / 2)
    frames = tuple(
        Frame(
            id=i,
            rgb=rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8),
            world_T_camera=np.eye(4),
            intrinsics=intrinsics,
            stamp=float(i),
        )
        for i in range(FRAMES)
    )
    nodes = []
    for symbol, label, _, x, y in (*SCENE, NEWCOMER):
        if symbol not in PRESENT[k]:
            continue
        views = []
        for f in sorted(rng.choice(FRAMES, size=VIEWS, replace=False).tolist()):
            mask = np.zeros((HEIGHT, WIDTH), dtype=np.bool_)
            mask[2:12, 3:15] = True
            views.append(View(frame_id=f, mask=mask))
        position = np.array([x, y, 0.4]) + rng.normal(0, 0.15, 3) * (1, 1, 0)
        nodes.append(ObjectNode(symbol=SYMBOL[symbol], semantic_label=label, position=position, views=tuple(views)))
    return SessionData(
        map_name="half-precision",
        robot="robot-0",
        session_id=f"pass-{k}",
        started_at=datetime(2025, 1, 1 + k, tzinfo=UTC),
        frames=frames,
        objects=tuple(nodes),
    )


def _view_vectors(symbol: str, kinds: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(VIEWS, DIM) float32 unit views of ``symbol``'s kind, scattered as viewpoints scatter a real object's."""
    kind = next(kind for s, _, kind, *_ in (*SCENE, NEWCOMER) if SYMBOL[s] == symbol)
    noisy = np.maximum(kinds[kind] + rng.normal(0, 0.03, (VIEWS, DIM)), 0.0)
    return (noisy / np.linalg.norm(noisy, axis=1, keepdims=True)).astype(np.float32)


def _canonical(change_set: ChangeSet, origin: Mapping[str, str]) -> dict[str, object]:
    """Decisions and pairs with each object named by where it was first seen (session and symbol)."""
    return {
        "matched": sorted((m.observation_id, origin[m.object_id]) for m in change_set.matched),
        "new": sorted(n.observation_id for n in change_set.new),
        "absent": sorted(origin[o] for o in change_set.absent),
        "unobserved": sorted(origin[o] for o in change_set.unobserved),
    }


def _distances(change_set: ChangeSet) -> dict[str, float]:
    """V of every matched observation, by symbol."""
    return {m.observation_id: float(m.visual_distance or 0.0) for m in change_set.matched}


def _in_memory(
    datas: list[SessionData], views: list[dict[str, np.ndarray]], params: MatchParameters, rounding: Callable
) -> tuple[list[dict[str, object]], list[dict[str, float]]]:
    """The sessions chained through the matcher alone, from the view embeddings as ``rounding`` leaves them:
    decisions and pairs, and the matched V, per session."""
    state, out, distances = MapState(), [], []
    for k, (data, session_views) in enumerate(zip(datas, views, strict=True)):
        stacks = {s: rounding(v) for s, v in session_views.items()}
        records = [
            dataclasses.replace(r, embedding=median_embedding(stacks[r.symbol]).astype(np.float32), views=())
            for r in observation_records(data)
        ]
        observations = matcher_observations(records, stacks)
        change_set = match_session(observations, state, params)
        out.append(_canonical(change_set, {o.id: o.id for o in state.objects}))
        distances.append(_distances(change_set))
        state = apply_to_map_state(state, observations, change_set, new_object_id=lambda o, k=k: f"{k}:{o.id}")
    return out, distances


def test_half_precision_views_generated_scene_change_sets_equal_float32(
    create_database: Callable[[str], str],
) -> None:
    """Three sessions stored at half precision give the decisions and pairs of float32 views, rounded or not."""
    url = create_database("react_half_change_sets")
    database.upgrade(url)
    engine = database.make_engine(url, pool_size=2)
    db: sessionmaker[Session] = database.make_sessionmaker(engine)
    params = dataclasses.replace(MatchingSettings().parameters(), visual_threshold=GAMMA)
    rng = np.random.default_rng(17)
    kinds = _kinds(rng)
    try:
        with db.begin() as s:
            model = maps.ensure_embedding_model(s, name="efficientnet-lite0", version="half-test", dim=DIM)
            maps.ensure_map(s, name="half-precision", visual_threshold=GAMMA, embedding_model_id=model.id)
        # Every view is embedded here, so the embedder's model is never loaded.
        ingestor = Ingestor(db, ViewEmbedder("efficientnet-lite0"), default_visual_threshold=GAMMA, matching=params)
        datas, views, stored, stored_v = [], [], [], []
        origin: dict[str, str] = {}
        rounded_medians_differ = False
        for k in range(len(PRESENT)):
            data = _session_data(k, rng)
            session_id = ingestor.store(data)
            session_views: dict[str, np.ndarray] = {}
            with db.begin() as s:
                pending = sessions.list_views_to_embed(s, session_id=session_id, model_id=model.id)
                by_symbol: dict[str, list[int]] = {}
                for view in pending:
                    by_symbol.setdefault(view.observation_symbol, []).append(view.view_id)
                vectors = {}
                for symbol, ids in sorted(by_symbol.items()):
                    # Rows in view id order: the order the store reads a node's views back in.
                    session_views[symbol] = _view_vectors(symbol, kinds, rng)
                    vectors.update(zip(sorted(ids), session_views[symbol], strict=True))
                sessions.set_view_embeddings(s, model_id=model.id, embeddings=vectors)
            outcome = ingestor.finish(session_id)
            assert outcome.result is not None
            stored.append(_canonical(outcome.result.change_set, origin))
            stored_v.append(_distances(outcome.result.change_set))
            for symbol, object_id in outcome.result.applied.object_ids.items():  # every observation's object
                origin.setdefault(str(object_id), f"{k}:{symbol}")
            with db.begin() as s:
                for record in sessions.list_observations(s, session_id=session_id):
                    exact = median_embedding(session_views[record.symbol]).astype(np.float32)
                    assert record.embedding is not None
                    rounded_medians_differ |= not np.array_equal(record.embedding, exact)
            datas.append(data)
            views.append(session_views)
    finally:
        engine.dispose()

    def unrounded(v: np.ndarray) -> np.ndarray:
        return v

    def half(v: np.ndarray) -> np.ndarray:
        return v.astype(np.float16).astype(np.float32)

    assert rounded_medians_differ, "the store kept float32 views: the comparison below would prove nothing"
    rounded, rounded_v = _in_memory(datas, views, params, half)
    exact, exact_v = _in_memory(datas, views, params, unrounded)
    assert stored == rounded and stored == exact
    # The store computes what the matcher computes from rounded views, to float32's digits (the map's vectors are
    # stored as float32, the in-memory map keeps float64); float32 views differ by about half precision's step.
    for k in range(len(PRESENT)):
        assert stored_v[k].keys() == rounded_v[k].keys() == exact_v[k].keys()
        for symbol, v in stored_v[k].items():
            assert v == pytest.approx(rounded_v[k][symbol], rel=1e-6)
            assert v == pytest.approx(exact_v[k][symbol], rel=1e-2)

    # The scene exercises every decision: identical copies, a removal among them, returns and a newcomer.
    def first(name: str, k: int = 0) -> str:
        return f"{k}:{SYMBOL[name]}"

    assert stored[0]["new"] == sorted(SYMBOL[s] for s, *_ in SCENE) and not stored[0]["matched"]
    assert stored[1]["absent"] == sorted([first("chair-2"), first("mug-1")])
    assert stored[1]["new"] == [SYMBOL["mug-new"]]
    assert stored[2]["absent"] == [first("lamp-1")] and stored[2]["new"] == []
    returned = {(SYMBOL["chair-2"], first("chair-2")), (SYMBOL["mug-1"], first("mug-1"))}
    assert returned | {(SYMBOL["mug-new"], first("mug-new", 1))} <= set(stored[2]["matched"])  # type: ignore[arg-type]

"""react-sg's viewpoint whitening with a calibrated γ: the transform itself, and the phenomena it is for.

Each scene is small and hand-built: views are a type vector plus a strong *side* component (what the object
looks like from that side) plus noise; a variant differs by a part seen from every side, in a direction the
views of one object never vary in.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from matcher_scenes import obs
from paper_golden import PINNED_FIELDS, digest

from matcher import (
    DecisionKind,
    InvalidInputError,
    MapState,
    MatchMethod,
    MatchParameters,
    Observation,
    build_map_state,
    match_session,
)
from matcher.whitening import MIN_MEDIAN_VIEWS, fit_views, fit_whitening

DIM = 64
TYPE_DIM = 20
PART_DIM = 30


def _viewed(
    ident: str,
    x: float,
    sides: tuple[int, ...],
    rng: np.random.Generator,
    *,
    part: float = 0.0,
    label: str = "chair",
    kind: int = TYPE_DIM,
) -> Observation:
    """An object seen three times from each of ``sides`` (0-3); ``part`` adds a difference seen from all sides."""
    views = []
    for side in sides:
        for _ in range(3):
            view = np.zeros(DIM)
            view[kind] = 1.0
            view[side] += 0.5
            view[PART_DIM] += part
            views.append(view + rng.normal(size=DIM) * 0.01)
    stack = np.array(views)
    return dataclasses.replace(
        obs(ident, label, [x, 0, 0], np.median(stack, axis=0), len(stack)), view_embeddings=stack
    )


CHAIR_SIDES = ((0, 1), (2, 3), (1, 2), (0, 3), (0, 2))
#: The sides each chair is seen from in the second session: others than in the first, for some of them.
LATER_SIDES = tuple(s[::-1] if k % 2 else ((s[0] + 1) % 4, (s[1] + 1) % 4) for k, s in enumerate(CHAIR_SIDES))
WHITENED = MatchParameters(visual_threshold=0.4, whitening=3.0, calibrated_threshold=1.25)
PAPER = MatchParameters(visual_threshold=0.4, method=MatchMethod.PAPER)


def _views(rng: np.random.Generator, nodes: int = 6) -> list[np.ndarray]:
    return [_viewed(f"n{k}", 0.0, CHAIR_SIDES[k % 5], rng).view_embeddings for k in range(nodes)]  # type: ignore[misc]


def test_fit_whitening_invert_undoes_apply() -> None:
    """Mapping back a whitened vector gives the vector: cluster embeddings can be stored unwhitened."""
    rng = np.random.default_rng(1)
    whitening = fit_whitening(_views(rng), 3.0)
    assert whitening is not None
    x = rng.normal(size=(4, DIM))
    np.testing.assert_allclose(whitening.invert(whitening.apply(x)), x, atol=1e-9)


def test_fit_whitening_split_half_spread_is_unit() -> None:
    """After scaling, the median distance between the two halves' medians of a node is 1 (γ is in σ)."""
    rng = np.random.default_rng(2)
    views = _views(rng)
    whitening = fit_whitening(views, 3.0)
    assert whitening is not None
    halves = [whitening.apply(np.stack([np.median(v[0::2], axis=0), np.median(v[1::2], axis=0)])) for v in views]
    spreads = [np.linalg.norm(h[0] - h[1]) for h in halves]
    assert np.median(spreads) == pytest.approx(1.0)


def test_fit_whitening_node_order_does_not_change_it() -> None:
    """Shuffling the nodes gives the same transform (the matcher must be order-independent)."""
    rng = np.random.default_rng(3)
    views = _views(rng, nodes=8)
    x = rng.normal(size=(3, DIM))
    a, b = fit_whitening(views, 3.0), fit_whitening(views[::-1], 3.0)
    assert a is not None and b is not None
    np.testing.assert_allclose(a.apply(x), b.apply(x), atol=1e-8)


def test_fit_whitening_too_few_views_is_none() -> None:
    """Without two nodes of two views, or any node of four, there is no spread to calibrate on."""
    rng = np.random.default_rng(4)
    assert fit_whitening([rng.normal(size=(3, DIM)), rng.normal(size=(3, DIM)), None], 3.0) is None
    assert fit_whitening([rng.normal(size=(6, DIM))], 3.0) is None


def test_fit_whitening_few_views_per_node_is_none() -> None:
    """Nodes of fewer than MIN_MEDIAN_VIEWS views at the median give no whitening (σ would not hold)."""
    rng = np.random.default_rng(5)
    few = [rng.normal(size=(MIN_MEDIAN_VIEWS - 1, DIM)) for _ in range(5)]
    assert fit_whitening(few, 3.0) is None
    assert fit_whitening([*few[:2], *(rng.normal(size=(MIN_MEDIAN_VIEWS, DIM)) for _ in range(3))], 3.0) is not None


def test_match_session_whitened_variant_appearing_later_is_new() -> None:
    """At the γ that keeps identical chairs seen from other sides together, the paper absorbs a variant; not so
    once viewpoint is whitened away."""
    rng = np.random.default_rng(0)
    first = [_viewed(f"c{k}", 2.0 * k, sides, rng) for k, sides in enumerate(CHAIR_SIDES)]
    second = [_viewed(f"s{k}", 2.0 * k + 0.1, sides, rng) for k, sides in enumerate(LATER_SIDES)]
    second.append(_viewed("v", 11.0, (1, 3), rng, part=0.3))
    paper_map = build_map_state(first, PAPER)
    (paper_new,) = match_session(second, paper_map, PAPER).new
    assert paper_new.cluster_key == paper_map.clusters[0].id  # absorbed into the identical chairs' cluster

    map_state = build_map_state(first, WHITENED)
    assert len(map_state.clusters) == 1
    cs = match_session(second, map_state, WHITENED)
    assert sorted(m.observation_id for m in cs.matched) == [f"s{k}" for k in range(5)]
    (new,) = cs.new
    assert new.observation_id == "v" and new.cluster_key.startswith("new:")
    assert cs.visual_scale is not None and cs.visual_scale > 0
    assert cs.visual_threshold == pytest.approx(1.25)


def test_match_session_whitened_unmoved_object_seen_from_other_sides_is_matched() -> None:
    """An unmoved chair seen from the other sides stays one object where the paper splits it into Absent + New
    (at a γ that keeps the two chair kinds apart)."""
    rng = np.random.default_rng(5)
    kinds = {"a": 0.0, "b": 0.35}
    first = [_viewed(f"{k}1", x, (0, 1), rng, part=p) for x, (k, p) in zip((0.0, 3.0), kinds.items(), strict=True)]
    tables = [(6.0 + k, (k % 4, (k + 1) % 4)) for k in range(4)]  # seen from every side: the session's spread
    first += [_viewed(f"t{k}", x, sides, rng, kind=40, label="table") for k, (x, sides) in enumerate(tables)]
    second = [_viewed(f"{k}2", x, (2, 3), rng, part=p) for x, (k, p) in zip((0.0, 3.0), kinds.items(), strict=True)]
    second += [_viewed(f"u{k}", x, sides, rng, kind=40, label="table") for k, (x, sides) in enumerate(tables)]
    paper = MatchParameters(visual_threshold=0.3, method=MatchMethod.PAPER)
    paper_cs = match_session(second, build_map_state(first, paper), paper)
    assert not {"a2", "b2"} <= {m.observation_id for m in paper_cs.matched}

    map_state = build_map_state(first, WHITENED)
    cs = match_session(second, map_state, WHITENED)
    ids = {o.id: o for o in map_state.objects}
    pairs = {m.observation_id: ids[m.object_id].position[0] for m in cs.matched if m.observation_id[0] in "ab"}
    assert pairs == {"a2": 0.0, "b2": 3.0}
    assert not any(d.kind == DecisionKind.NEW for d in cs.decisions)


def test_match_session_whitened_cluster_embeddings_stay_unwhitened() -> None:
    """Cluster embeddings of a whitened match are the view-weighted means of the raw node embeddings."""
    rng = np.random.default_rng(6)
    first = [_viewed(f"c{k}", 2.0 * k, sides, rng) for k, sides in enumerate(CHAIR_SIDES)]
    cs = match_session(first, MapState(), WHITENED)
    (update,) = cs.clusters
    expected = np.mean(np.stack([np.asarray(o.embedding) for o in first]), axis=0)  # equal view counts
    assert update.embedding is not None
    np.testing.assert_allclose(update.embedding, expected, atol=1e-9)


def test_match_session_whitened_order_independent() -> None:
    """Shuffling the session's observations never changes a whitened change set."""
    rng = np.random.default_rng(7)
    first = [_viewed(f"c{k}", 2.0 * k, sides, rng) for k, sides in enumerate(CHAIR_SIDES)]
    map_state = build_map_state(first, WHITENED)
    second = [_viewed(f"s{k}", 2.0 * k + 0.1, sides, rng) for k, sides in enumerate(LATER_SIDES)]
    second.append(_viewed("v", 11.0, (1, 3), rng, part=0.3))
    a = match_session(second, map_state, WHITENED)
    b = match_session(second[::-1], map_state, WHITENED)
    assert a.matched == b.matched and a.new == b.new and a.absent == b.absent
    assert a.visual_scale == pytest.approx(b.visual_scale)


def test_match_session_whitening_without_views_runs_on_raw_embeddings() -> None:
    """A session without view embeddings matches as if whitening were off (γ is visual_threshold)."""
    rng = np.random.default_rng(8)
    plain = [
        dataclasses.replace(_viewed(f"c{k}", 2.0 * k, s, rng), view_embeddings=None) for k, s in enumerate(CHAIR_SIDES)
    ]
    cs = match_session(plain, MapState(), WHITENED)
    assert cs.visual_scale is None and cs.visual_threshold == pytest.approx(0.4)
    off = match_session(plain, MapState(), dataclasses.replace(WHITENED, whitening=None))
    assert digest(cs, PINNED_FIELDS) == digest(off, PINNED_FIELDS)


def test_match_parameters_bad_whitening_raises_naming_field() -> None:
    """A whitening regulariser or calibrated γ that is not a positive number is refused by name."""
    with pytest.raises(InvalidInputError, match="whitening must be a finite number > 0"):
        MatchParameters(whitening=0.0)
    with pytest.raises(InvalidInputError, match="calibrated_threshold must be a finite number > 0"):
        MatchParameters(calibrated_threshold=float("nan"))


def test_match_session_paper_mode_ignores_whitening() -> None:
    """Paper mode never whitens, whatever the parameters say."""
    rng = np.random.default_rng(9)
    first = [_viewed(f"c{k}", 2.0 * k, sides, rng) for k, sides in enumerate(CHAIR_SIDES)]
    with_cue = dataclasses.replace(PAPER, whitening=3.0, calibrated_threshold=1.25)
    a, b = match_session(first, MapState(), with_cue), match_session(first, MapState(), PAPER)
    assert digest(a, PINNED_FIELDS) == digest(b, PINNED_FIELDS) and a.visual_scale is None


def test_fit_whitening_same_views_remembered_changed_views_fitted_again() -> None:
    """A session matched again with the views it had reuses the fit; one changed view gives a new fit."""
    rng = np.random.default_rng(6)
    views = _views(rng)
    first = fit_whitening(views, 3.0)
    assert first is not None and fit_whitening([v.copy() for v in views], 3.0) is first
    changed = [views[0] + 0.01, *views[1:]]
    again, fresh = fit_whitening(changed, 3.0), fit_views(changed, 3.0)
    assert again is not None and fresh is not None and again is not first
    assert again.scale == fresh.scale and np.array_equal(again.basis, fresh.basis)


def test_whitening_apply_each_equals_apply_per_vector() -> None:
    """One product for a list of vectors gives each vector's own apply and invert, None kept in its place."""
    rng = np.random.default_rng(10)
    whitening = fit_whitening(_views(rng), 3.0)
    assert whitening is not None
    vectors: list[np.ndarray | None] = [rng.normal(size=DIM), None, rng.normal(size=DIM), rng.normal(size=DIM), None]
    for batched, one in ((whitening.apply_each, whitening.apply), (whitening.invert_each, whitening.invert)):
        out = batched(vectors)
        assert [v is None for v in out] == [v is None for v in vectors]
        for v, w in zip(vectors, out, strict=True):
            if v is not None:
                assert w is not None
                np.testing.assert_allclose(w, one(v[None, :])[0], rtol=1e-12, atol=1e-12)
    assert whitening.apply_each([]) == [] and whitening.apply_each([None]) == [None]


def test_whitening_apply_each_bitwise_the_same_whatever_the_order() -> None:
    """The same vectors in another order whiten to the very same bits: a map copied under other ids (other sort
    order) must get the same V, not one that differs in the last digits."""
    rng = np.random.default_rng(11)
    whitening = fit_whitening(_views(rng), 3.0)
    assert whitening is not None
    vectors = [rng.normal(size=DIM) for _ in range(37)]
    reference = whitening.apply_each(vectors)
    for _ in range(5):
        order = rng.permutation(len(vectors))
        shuffled = whitening.apply_each([vectors[k] for k in order])
        for k, row in zip(order.tolist(), shuffled, strict=True):
            assert row is not None and reference[k] is not None
            assert row.tobytes() == reference[k].tobytes()


def _generated_sessions(rng: np.random.Generator) -> tuple[list[Observation], list[Observation]]:
    """Two sessions of 24 chairs and 8 tables of three looks: the second sees other sides, moves a third of the
    objects, drops four and adds four (two of them variants)."""
    first, second = [], []
    for k in range(32):
        label, kind = ("chair", TYPE_DIM + k % 2) if k < 24 else ("table", 40)
        part = 0.3 if k % 7 == 0 else 0.0
        x = float(rng.uniform(0, 30))
        first.append(_viewed(f"a{k}", x, CHAIR_SIDES[k % 5], rng, part=part, label=label, kind=kind))
        if k % 8 != 3:
            moved = x + (float(rng.uniform(0.5, 2.0)) if k % 3 == 0 else 0.05)
            second.append(_viewed(f"b{k}", moved, LATER_SIDES[k % 5], rng, part=part, label=label, kind=kind))
    for k in range(4):
        second.append(_viewed(f"n{k}", float(rng.uniform(0, 30)), (k % 4, (k + 2) % 4), rng, part=0.3 * (k % 2)))
    return first, second


def test_match_session_whitened_batched_decisions_equal_per_vector_ones() -> None:
    """The change set whitened in one product equals the one from whitening each embedding on its own (the old
    path), on a generated scene: the same decisions, V equal to rounding."""
    rng = np.random.default_rng(11)
    first, second = _generated_sessions(rng)
    map_state = build_map_state(first, WHITENED)
    batched = match_session(second, map_state, WHITENED)

    # The matcher fits on the observations in id order: the same order gives the very same fit.
    whitening = fit_whitening([o.view_embeddings for o in sorted(second, key=lambda o: o.id)], 3.0)
    assert whitening is not None and batched.visual_scale == whitening.scale

    def white(vector: np.ndarray | None) -> np.ndarray | None:
        return None if vector is None else whitening.apply(np.asarray(vector)[None, :])[0]

    per_vector = match_session(
        [dataclasses.replace(o, embedding=white(o.embedding), view_embeddings=None) for o in second],
        MapState(
            objects=tuple(dataclasses.replace(o, embedding=white(o.embedding)) for o in map_state.objects),
            clusters=tuple(dataclasses.replace(c, embedding=white(c.embedding)) for c in map_state.clusters),
        ),
        dataclasses.replace(WHITENED, visual_threshold=1.25, whitening=None),
    )
    assert batched.matched and batched.new and batched.absent  # the scene exercises every outcome
    assert [(m.observation_id, m.object_id) for m in batched.matched] == [
        (m.observation_id, m.object_id) for m in per_vector.matched
    ]
    assert batched.new == per_vector.new and batched.absent == per_vector.absent
    assert [(d.kind, d.observation_id, d.object_id) for d in batched.decisions] == [
        (d.kind, d.observation_id, d.object_id) for d in per_vector.decisions
    ]
    for a, b in zip(batched.decisions, per_vector.decisions, strict=True):
        assert (a.visual_distance is None) == (b.visual_distance is None)
        if a.visual_distance is not None and b.visual_distance is not None:
            assert a.visual_distance == pytest.approx(b.visual_distance, rel=1e-9, abs=1e-12)
    for u, w in zip(batched.clusters, per_vector.clusters, strict=True):
        assert u.observation_ids == w.observation_ids and (u.embedding is None) == (w.embedding is None)
        if u.embedding is not None and w.embedding is not None:
            np.testing.assert_allclose(u.embedding, whitening.invert(w.embedding[None, :])[0], rtol=1e-9, atol=1e-12)

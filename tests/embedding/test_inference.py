"""Inference: batched float32 embeddings, batch-size and BN-folding invariance, node median, load by name."""

from __future__ import annotations

import numpy as np
import pytest

from matcher.embedding import (
    Checkpoint,
    Embedder,
    InvalidViewError,
    View,
    load_embedder,
    node_embedding,
    pretrained_checkpoint,
)


@pytest.fixture(scope="module")
def lite0_64() -> Checkpoint:
    """The ImageNet-only lite0 model at 64 px."""
    return pretrained_checkpoint("efficientnet-lite0", input_size=64)


def test_embed_views_returns_unit_float32_rows(lite0_64: Checkpoint, toy_identities: dict[str, list[View]]) -> None:
    """embed_views gives (n, d) float32 rows of unit length (L2 normalisation on by default)."""
    emb = Embedder(lite0_64).embed_views(toy_identities["h"][:5])
    assert emb.shape == (5, 1280) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, rtol=1e-5)


def test_embed_views_batch_size_and_bn_folding_do_not_change_results(
    lite0_64: Checkpoint, toy_identities: dict[str, list[View]]
) -> None:
    """Batch 1 vs 4 and folded vs unfolded BatchNorm give the same embeddings up to float rounding."""
    views = toy_identities["h"][:3] + toy_identities["v"][:2]
    ref = Embedder(lite0_64, batch_size=4, fold_bn=False, channels_last=False).embed_views(views)
    fast = Embedder(lite0_64, batch_size=1).embed_views(views)
    np.testing.assert_allclose(fast, ref, atol=2e-5)


def test_embed_views_empty_gives_zero_rows(lite0_64: Checkpoint) -> None:
    """No views give an empty (0, d) array, not an error."""
    assert Embedder(lite0_64).embed_views([]).shape == (0, 1280)


def test_embed_nodes_is_median_of_view_embeddings(lite0_64: Checkpoint, toy_identities: dict[str, list[View]]) -> None:
    """A node's embedding is the element-wise median of its views' embeddings."""
    embedder = Embedder(lite0_64)
    nodes = [toy_identities["h"][:3], toy_identities["v"][:2]]
    got = embedder.embed_nodes(nodes)
    expected = np.stack([np.median(embedder.embed_views(n), axis=0) for n in nodes])
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_node_embedding_no_views_raises() -> None:
    """A node without views has no embedding: refused with the shape in the message."""
    with pytest.raises(InvalidViewError, match="at least one view"):
        node_embedding(np.empty((0, 8), dtype=np.float32))


def test_load_embedder_by_name_gives_imagenet_model() -> None:
    """A backbone name loads its ImageNet-only model at the requested size, with a stable model id."""
    embedder = load_embedder("efficientnet-lite0", input_size=64)
    assert (embedder.dim, embedder.input_size) == (1280, 64)
    assert embedder.model_id.startswith("efficientnet-lite0-64-1280-")
    assert embedder.model_id == load_embedder("efficientnet-lite0", input_size=64).model_id


def test_pretrained_embeddings_separate_distinct_kinds(toy_identities: dict[str, list[View]]) -> None:
    """ImageNet features alone put the two toy kinds further apart than views of one kind."""
    embedder = load_embedder("efficientnet-lite0", input_size=64)
    h = embedder.embed_views(toy_identities["h"][:4])
    v = embedder.embed_views(toy_identities["v"][:4])
    within = np.mean([np.linalg.norm(a - b) for x in (h, v) for i, a in enumerate(x) for b in x[i + 1 :]])
    between = np.mean([np.linalg.norm(a - b) for a in h for b in v])
    assert between > within

"""Embedding a session's views: each view once per model, batched; node embedding = median of its views.

The default model loads in the background at start-up (:meth:`ViewEmbedder.preload`, setting
``preload_model``), so that the first session with images does not wait for torch inside a request or the
zenoh intake; without it the model loads lazily, on the first session with images.
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from graph_store import maps, sessions
from graph_store.records import ModelInfo
from matcher import median_embedding
from service.convert import decode_image, view_mask

if TYPE_CHECKING:
    from matcher.embedding import Embedder

logger = logging.getLogger(__name__)


class ViewEmbedder:
    """Owns this process's embedding models and embeds the stored views of sessions with them.

    ``model`` (a backbone name or a checkpoint path) is the default given to new maps; a map that was switched
    to a model trained for it names that model's checkpoint in its stored card, and is embedded with it.
    """

    def __init__(self, model: str, *, num_threads: int | None = None, batch_size: int = 16) -> None:
        self._default = model
        self._num_threads = num_threads
        self._batch_size = batch_size
        self._loaded: dict[str, Embedder] = {}
        self._lock = threading.Lock()
        self._preloading: threading.Thread | None = None

    def preload(self) -> threading.Thread:
        """Start loading the default model in a background thread (a failure is logged; use loads it again)."""

        def load() -> None:
            try:
                self.load(self._default)
            except Exception:
                logger.exception("loading the embedding model %s in the background failed", self._default)

        self._preloading = threading.Thread(target=load, name="model-preload")
        self._preloading.start()
        return self._preloading

    def join(self, timeout_s: float | None = None) -> None:
        """Wait for a :meth:`preload` to finish (a clean shutdown must not exit under torch's import)."""
        if self._preloading is not None:
            self._preloading.join(timeout_s)

    def load(self, source: str) -> Embedder:
        """The model from a backbone name or checkpoint path (loaded once per process; thread-safe)."""
        with self._lock:
            if source not in self._loaded:
                from matcher.embedding import load_embedder

                logger.info("loading embedding model %s", source)
                self._loaded[source] = load_embedder(source, num_threads=self._num_threads, batch_size=self._batch_size)
            return self._loaded[source]

    def embedder(self, model: ModelInfo | None = None) -> Embedder:
        """The embedder of a stored model, or the default one."""
        if model is None:
            return self.load(self._default)
        # A model trained for a map names its checkpoint; a stock one its backbone.
        return self.load(str(model.card.get("checkpoint") or model.card.get("source") or model.name))

    def register(self, db: Session) -> ModelInfo:
        """The stored row of the default model (added on first use)."""
        return register_model(db, self.embedder(), source=self._default)

    def embed_session(
        self,
        db: Session,
        *,
        session_id: uuid.UUID,
        model: ModelInfo,
        progress: Callable[[int, int], None] | None = None,
        frames: Mapping[str, NDArray[np.uint8]] | None = None,
    ) -> int:
        """Embed every view of the session not yet embedded by ``model``, then its node embeddings.

        Returns how many views were embedded. Views are read frame by frame so each frame decodes once.
        ``progress(done, total)`` is called as the views are embedded, after each batch. ``frames``: the pixels
        (H, W, 3) of the session's frames by external id, when the caller still holds what it just stored (a
        whole upload); those frames are not read back and decoded (PNG is lossless: the pixels are the same).
        """
        pending = sessions.list_views_to_embed(db, session_id=session_id, model_id=model.id)
        if progress is not None:
            progress(0, len(pending))
        if pending:
            embedder = self.embedder(model)
            crops = []
            decoded: dict[str, tuple[np.ndarray, int, int]] = {}
            held = frames or {}
            for view in pending:
                if view.frame_external_id not in decoded:
                    pixels = held.get(view.frame_external_id)
                    if pixels is not None:
                        decoded[view.frame_external_id] = (pixels, pixels.shape[1], pixels.shape[0])
                    else:
                        record = sessions.get_frame(db, session_id=session_id, external_id=view.frame_external_id)
                        decoded[view.frame_external_id] = (decode_image(record.image), record.width, record.height)
                rgb, width, height = decoded[view.frame_external_id]
                crops.append((rgb, view_mask(view.mask_box, view.mask, width, height)))
            # Batch by batch, so the model sees the same batches as in one call (a bar moves every 16 views).
            step = len(crops) if progress is None else self._batch_size
            parts = []
            for start in range(0, len(crops), step):
                parts.append(embedder.embed_views(crops[start : start + step]))
                if progress is not None:
                    progress(min(start + step, len(crops)), len(crops))
            vectors = np.concatenate(parts)
            sessions.set_view_embeddings(
                db, model_id=model.id, embeddings={v.view_id: vectors[i] for i, v in enumerate(pending)}
            )
        self._update_nodes(db, session_id, {v.observation_symbol for v in pending})
        return len(pending)

    @staticmethod
    def _update_nodes(db: Session, session_id: uuid.UUID, refreshed: set[str]) -> None:
        """Node embedding = median of its views, for the observations whose views were just embedded or changed.

        The others keep theirs: reading every view's vector on every online snapshot cost far more than the match.
        """
        stale = refreshed | set(sessions.list_unembedded_symbols(db, session_id=session_id))
        if not stale:
            return
        # Only the views' vectors, in binary: reading whole views (masks, vectors as text) cost more than the median.
        by_symbol = sessions.list_view_vectors(db, session_id=session_id, symbols=stale)
        sessions.set_observation_embeddings(
            db,
            session_id=session_id,
            embeddings={s: median_embedding(v).astype(np.float32) for s, v in by_symbol.items()},
        )


def register_model(db: Session, embedder: Embedder, *, source: str, checkpoint: str | None = None) -> ModelInfo:
    """Store (or find) the row of a loaded model; ``source`` or ``checkpoint`` is how to load it again."""
    card = embedder.card
    return maps.ensure_embedding_model(
        db,
        name=card.backbone,
        version=embedder.model_id,
        dim=embedder.dim,
        card={
            "backbone": card.backbone,
            "input_size": card.input_size,
            "model_id": embedder.model_id,
            "source": source,
            "checkpoint": checkpoint,
            "suggested_threshold": (card.training or {}).get("suggested_threshold"),
        },
    )

"""Training a map its own embedding model, in the background, then switching the map to it atomically.

The paper's manual step after the first visit: confirmed identity groups (objects known to be the same kind)
train a triplet model; every stored view of the map is re-embedded with it; one transaction then writes the new
vectors and points the map at the new model and its suggested γ. Until that transaction commits the map keeps
using its old model and old vectors, so a crash or a failed job leaves the map exactly as it was (the job is
simply started again).
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from graph_store import maps, queries, reembed, sessions
from graph_store.errors import ConflictError, InvalidDataError
from service.convert import decode_image, view_mask
from service.views import ViewEmbedder, register_model

logger = logging.getLogger(__name__)

JobState = Literal["training", "embedding", "switching", "done", "failed"]
Objective = Literal["view", "node"]
MAX_VIEWS_PER_GROUP = 40


@dataclass(frozen=True)
class TrainingJob:
    """What a map's training job is doing; ``progress`` runs from 0 to 1 over the whole job."""

    map_id: uuid.UUID
    state: JobState
    progress: float
    groups: int
    started_at: datetime
    finished_at: datetime | None = None
    model_version: str | None = None
    visual_threshold: float | None = None
    error: str | None = None
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class _Plan:
    """What a job's thread is to do: train on ``groups`` with ``config`` and ``objective``, then switch γ."""

    groups: list[list[uuid.UUID]]
    config: Any  # matcher.embedding.TrainConfig: this module imports torch code only once a job runs
    objective: Objective
    visual_threshold: float | None


class TrainingJobs:
    """At most one training job per map, each in its own thread."""

    def __init__(self, sessions: sessionmaker[Session], embedder: ViewEmbedder, models_dir: Path) -> None:
        self._db = sessions
        self._embedder = embedder
        self._models_dir = models_dir
        self._jobs: dict[uuid.UUID, TrainingJob] = {}
        self._threads: dict[uuid.UUID, threading.Thread] = {}
        self._lock = threading.Lock()

    def status(self, map_id: uuid.UUID) -> TrainingJob | None:
        """The map's latest job, or None."""
        with self._lock:
            return self._jobs.get(map_id)

    def _set(self, map_id: uuid.UUID, **changes: Any) -> None:
        with self._lock:
            self._jobs[map_id] = replace(self._jobs[map_id], **changes)

    def start(
        self,
        map_id: uuid.UUID,
        groups: Sequence[Sequence[uuid.UUID]],
        options: dict[str, Any],
        *,
        objective: Objective = "view",
        visual_threshold: float | None = None,
    ) -> TrainingJob:
        """Start training on ``groups`` (each a list of object ids of one identity); 409 while one runs.

        ``objective`` "view" trains on single views (``train_model``), "node" a head on each object's view
        medians (``train_node_head``). The map switches to ``visual_threshold`` when given, else to the
        model's suggested γ, else keeps its γ.
        """
        usable = [list(g) for g in groups if len(g) >= 1]
        if len(usable) < 2:
            raise InvalidDataError(f"training needs at least 2 identity groups, got {len(usable)}")
        from matcher.embedding import TrainConfig

        # Refuse bad options now, with the field's name, rather than in the thread.
        config = TrainConfig.from_dict({"pretrained": True, **options})
        with self._lock:
            running = self._jobs.get(map_id)
            if running is not None and running.state not in ("done", "failed"):
                raise ConflictError(f"map {map_id} already has a training job ({running.state})")
            job = TrainingJob(
                map_id=map_id,
                state="training",
                progress=0.0,
                groups=len(usable),
                started_at=datetime.now(UTC),
                options={**options, "objective": objective},
            )
            self._jobs[map_id] = job
            thread = threading.Thread(
                target=self._run,
                args=(map_id, _Plan(usable, config, objective, visual_threshold)),
                name=f"training-{map_id}",
                daemon=True,
            )
            self._threads[map_id] = thread
        thread.start()
        return job

    def wait(self, map_id: uuid.UUID, timeout: float | None = None) -> TrainingJob | None:
        """Block until the map's job thread ends (tests and the CLI use this)."""
        thread = self._threads.get(map_id)
        if thread is not None:
            thread.join(timeout)
        return self.status(map_id)

    def _views_of(
        self, db: Session, map_id: uuid.UUID, object_ids: Sequence[uuid.UUID], limit: int = MAX_VIEWS_PER_GROUP
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """The first ``limit`` stored views of the objects, in their order, decoding no more than it keeps."""
        views: list[tuple[np.ndarray, np.ndarray]] = []
        for object_id in object_ids:
            for view_id in queries.list_object_views(db, object_id=object_id, limit=limit - len(views)):
                pixels = queries.get_view_pixels(db, map_id=map_id, view_id=view_id)
                mask = view_mask(pixels.mask_box, pixels.mask, pixels.width, pixels.height)
                views.append((decode_image(pixels.image), mask))
            if len(views) == limit:
                break
        return views

    def _run(self, map_id: uuid.UUID, plan: _Plan) -> None:
        try:
            self._train_and_switch(map_id, plan)
        except Exception as exc:  # a failed job must say why and leave the map as it was
            logger.exception("training job of map %s failed", map_id)
            self._set(map_id, state="failed", error=f"{type(exc).__name__}: {exc}", finished_at=datetime.now(UTC))

    def _train_and_switch(self, map_id: uuid.UUID, plan: _Plan) -> None:
        from matcher.embedding import train_model, train_node_head

        names = [f"group-{i}" for i in range(len(plan.groups))]
        with self._db.begin() as db:
            # Node-level training needs each object's views apart (a node each); view-level only the group's.
            if plan.objective == "node":
                nodes = {
                    name: [self._views_of(db, map_id, [o]) for o in g]
                    for name, g in zip(names, plan.groups, strict=True)
                }
            else:
                views = {name: self._views_of(db, map_id, g) for name, g in zip(names, plan.groups, strict=True)}
        if plan.objective == "node":
            checkpoint = train_node_head(plan.config, nodes, progress=False)
        else:
            checkpoint = train_model(plan.config, views, progress=False)
        path = checkpoint.save(self._models_dir / str(map_id) / f"{checkpoint.model_id}.pt")
        self._set(map_id, state="embedding", progress=0.5, model_version=checkpoint.model_id)

        embedder = self._embedder.load(str(path))
        with self._db.begin() as db:
            model = register_model(db, embedder, source=str(path), checkpoint=str(path))
            stored = reembed.list_map_views(db, map_id=map_id)
            current_gamma = maps.get_map(db, map_id=map_id).visual_threshold
        vectors: dict[int, np.ndarray] = {}
        frame: tuple[tuple[uuid.UUID, str], np.ndarray, int, int] | None = None
        batch: list[tuple[int, tuple[np.ndarray, np.ndarray]]] = []
        for index, view in enumerate(stored):
            key = (view.session_id, view.frame_external_id)
            if frame is None or frame[0] != key:
                with self._db.begin() as db:
                    record = sessions.get_frame(db, session_id=view.session_id, external_id=view.frame_external_id)
                frame = (key, decode_image(record.image), record.width, record.height)
            batch.append((view.view_id, (frame[1], view_mask(view.mask_box, view.mask, frame[2], frame[3]))))
            if len(batch) == 64 or index == len(stored) - 1:
                embedded = embedder.embed_views([v for _, v in batch])
                vectors.update({view_id: embedded[i] for i, (view_id, _) in enumerate(batch)})
                batch = []
                self._set(map_id, progress=0.5 + 0.45 * (index + 1) / len(stored))

        suggested = (embedder.card.training or {}).get("suggested_threshold")
        gamma = plan.visual_threshold or (float(suggested) if suggested else current_gamma)
        self._set(map_id, state="switching", progress=0.95)
        with self._db.begin() as db:
            reembed.switch_map_model(
                db, map_id=map_id, model_id=model.id, visual_threshold=gamma, view_embeddings=vectors
            )
        logger.info(
            "map %s switched to model %s (γ %.3f, %d views re-embedded)", map_id, model.version, gamma, len(vectors)
        )
        self._set(map_id, state="done", progress=1.0, visual_threshold=gamma, finished_at=datetime.now(UTC))

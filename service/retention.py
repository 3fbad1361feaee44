"""Retention: apply a map's policy, keeping the whole frames of its last N applied sessions and, beyond them,
only the pixels of each frame that its views use.

What "the crops kept" means here: a frame of an older session is replaced by the same frame with every pixel
outside the union of its views' masks black (a PNG; ``frame.image_reduced_at`` set). The view's image, the
cluster galleries, the viewer's image library, training and re-embedding with a new model read only the pixels
under a view's own mask (:mod:`service.pixels`), so they answer exactly as before, for every view: switching a
map to a newly trained model re-embeds every view, not only the few a gallery shows. Keeping the masked frame
rather than a crop per view stores each pixel once, where the views of one frame overlap (the README's
Retention section has the sizes of both). Only the whole frame is gone: ``GET .../views/{id}/frame.png``
answers 410 Gone. History, identities, positions, observations with their masks and embeddings, change sets and
decisions are never touched, nor the frame rows' size and pose (the robot's trajectory stays).

Applying is idempotent and runs in bounded batches of frames, one transaction each, so a map of a year of
sessions is never held in one transaction or in memory; a run that stops half-way leaves every batch it
finished done and the next run goes on from there.
"""

from __future__ import annotations

import logging
import queue
import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy.orm import Session, sessionmaker

from graph_store import maps, retention
from graph_store.errors import InvalidDataError
from react_sg_client.wire import MapEvents
from service.events import MapEventHub
from service.pixels import reduced_frame

logger = logging.getLogger(__name__)

#: Frames per transaction: at 320×240 a few MB of images read and rewritten at a time.
DEFAULT_BATCH_FRAMES = 64


@dataclass(frozen=True)
class RetentionOutcome:
    """What one application of a map's policy did."""

    map_id: uuid.UUID
    #: The policy applied (None: keep everything, so nothing was reduced).
    keep_sessions: int | None
    #: Frames reduced to their views' masked pixels.
    frames_dropped: int
    #: Bytes freed: the whole frames' images less the reduced ones that replaced them.
    bytes_dropped: int
    #: Bytes of the reduced images kept.
    kept_bytes: int


@dataclass(frozen=True)
class RetentionStatus:
    """A map's policy and what its frames hold now (``graph_store.retention.RetentionUsage``)."""

    map_id: uuid.UUID
    keep_sessions: int | None
    applied_sessions: int
    usage: retention.RetentionUsage


def get_status(db: Session, *, map_id: uuid.UUID) -> RetentionStatus:
    """The map's retention policy and what it keeps."""
    info = maps.get_map(db, map_id=map_id)
    usage = retention.get_usage(db, map_id=map_id, keep_sessions=info.retention_sessions)
    return RetentionStatus(map_id, info.retention_sessions, info.applied_sessions, usage)


def set_policy(db: Session, *, map_id: uuid.UUID, keep_sessions: int | None) -> RetentionStatus:
    """Make the map keep the frames of its last ``keep_sessions`` applied sessions (None: every frame).

    Nothing is reduced here: that is :func:`apply_retention`'s, so setting a policy is instant and reversible
    until it is applied.
    """
    maps.set_retention(db, map_id=map_id, keep_sessions=keep_sessions)
    logger.info("map %s: retention set to %s", map_id, _policy(keep_sessions))
    return get_status(db, map_id=map_id)


def apply_retention(
    sessions: sessionmaker[Session],
    *,
    map_id: uuid.UUID,
    batch_frames: int = DEFAULT_BATCH_FRAMES,
    stopping: Callable[[], bool] | None = None,
) -> RetentionOutcome:
    """Reduce the frames the map's policy lets go to their views' masked pixels; returns what was dropped.

    Idempotent: a second run, or one racing with this one, reduces nothing more. Runs while sessions are applied:
    a session applied meanwhile moves the cut-off at most, and the next run takes the frames it passed.
    ``stopping()`` true ends the run between two batches (a shutdown), every finished batch done.
    """
    if batch_frames < 1:
        raise InvalidDataError(f"batch_frames must be 1 or more, got {batch_frames}")
    with sessions.begin() as db:
        info = maps.get_map(db, map_id=map_id)
        keep = info.retention_sessions
        due = 0 if keep is None else retention.get_usage(db, map_id=map_id, keep_sessions=keep).frames_due
    if keep is None or due == 0:
        logger.info("map %s: retention %s: no frame to reduce", info.name, _policy(keep))
        return RetentionOutcome(map_id, keep, 0, 0, 0)
    logger.info("map %s: retention %s: %d frames to reduce", info.name, _policy(keep), due)
    frames = before = after = 0
    last = 0
    while stopping is None or not stopping():
        with sessions.begin() as db:
            batch = retention.list_frames_due(db, map_id=map_id, keep_sessions=keep, after_id=last, limit=batch_frames)
            if not batch:
                break
            last = batch[-1]
            reduced = {
                f.frame_id: reduced_frame(f.image, [(box, packed) for _, box, packed in f.views])
                for f in retention.lock_frames(db, frame_ids=batch)
            }
            before += retention.reduce_frames(db, images=reduced)
        frames += len(reduced)
        after += sum(len(image) for image in reduced.values())
        logger.info(
            "map %s: retention: %d of %d frames reduced to their views' pixels, %d bytes freed (%d kept)",
            info.name,
            frames,
            due,
            before - after,
            after,
        )
    return RetentionOutcome(map_id, keep, frames, before - after, after)


def _policy(keep: int | None) -> str:
    return "off (keep every frame)" if keep is None else f"keeps the whole frames of the last {keep} sessions"


class RetentionWorker:
    """Applies a map's policy after each of its sessions is applied, in a thread of its own (``retention_after_apply``).

    It listens to the applied sessions' events of every transport and only queues the map's name there, so the
    request or zenoh end that applied the session never waits for it; maps without a policy cost one read.
    """

    def __init__(self, sessions: sessionmaker[Session], hub: MapEventHub) -> None:
        self._db = sessions
        self._queue: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._idle = threading.Condition()
        self._pending = 0
        self._unsubscribe = hub.subscribe(None, self._applied)
        self._thread = threading.Thread(target=self._run, name="retention", daemon=True)
        self._thread.start()

    def _applied(self, events: MapEvents) -> None:  # in the thread that applied the session: never block
        with self._idle:
            self._pending += 1
        self._queue.put(events.map)

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait until every queued map was handled; False when ``timeout_s`` passed first (tests, shutdown)."""
        with self._idle:
            return self._idle.wait_for(lambda: self._pending == 0, timeout_s)

    def _run(self) -> None:
        while True:
            name = self._queue.get()
            if name is None:
                return
            try:
                if not self._stop.is_set():
                    with self._db.begin() as db:
                        found = maps.find_map_by_name(db, name=name)
                    if found is not None and found.retention_sessions is not None:
                        apply_retention(self._db, map_id=found.id, stopping=self._stop.is_set)
            except Exception:  # the next applied session tries again; the worker must live on
                logger.exception("retention of map %r after an applied session failed", name)
            finally:
                with self._idle:
                    self._pending -= 1
                    self._idle.notify_all()

    def close(self) -> None:
        """Stop listening, end a running application between two batches, and join the thread."""
        self._unsubscribe()
        self._stop.set()
        self._queue.put(None)
        self._thread.join()

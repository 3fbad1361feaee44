"""Repository functions of retention: which frames a map's policy reduces, and reducing them.

A map's policy keeps the whole frames of its last N applied sessions. Beyond them each frame's image is replaced
by the same frame with every pixel outside its views' masks black (``frame.image_reduced_at`` says when).
Frame rows (size, pose, capture time), observations, views with their masks and embeddings, objects, position
history, change sets and decisions are never touched.
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from sqlalchemy import ColumnElement, Table, bindparam, func, select, update
from sqlalchemy.orm import Session

from graph_store.errors import NotFoundError
from graph_store.models import Frame, Map, MappingSession, SessionStatus, View


@dataclass(frozen=True)
class FrameViews:
    """One frame to reduce, with its views' masks."""

    frame_id: int
    width: int
    height: int
    image: bytes
    #: ``(view id, mask box, packed mask)`` of each view on the frame.
    views: tuple[tuple[int, tuple[int, int, int, int], bytes], ...]


@dataclass(frozen=True)
class RetentionUsage:
    """What a map keeps now: whole frames and reduced ones, and the bytes of each."""

    frames_kept: int
    frames_reduced: int
    frame_bytes: int
    reduced_bytes: int
    #: Whole frames that the map's policy would reduce (0 once applied).
    frames_due: int


def _cutoff(session: Session, map_id: uuid.UUID, keep_sessions: int) -> int:
    """The highest applied sequence whose frames the policy drops (0: none)."""
    applied = session.scalars(select(Map.applied_sessions).where(Map.id == map_id)).one_or_none()
    if applied is None:
        raise NotFoundError(f"map {map_id} does not exist")
    return max(applied - keep_sessions, 0)


def _due(map_id: uuid.UUID, cutoff: int) -> list[ColumnElement[bool]]:
    """Conditions of a frame of the map that the policy reduces and that is still whole."""
    return [
        MappingSession.map_id == map_id,
        MappingSession.status == SessionStatus.APPLIED,
        MappingSession.sequence <= cutoff,
        Frame.image_reduced_at.is_(None),
    ]


def list_frames_due(
    session: Session, *, map_id: uuid.UUID, keep_sessions: int, after_id: int = 0, limit: int = 100
) -> list[int]:
    """Ids (ascending, above ``after_id``, at most ``limit``) of whole frames that the policy reduces.

    Those of applied sessions older than the map's last ``keep_sessions``; open and failed sessions keep theirs.
    """
    cutoff = _cutoff(session, map_id, keep_sessions)
    if cutoff == 0:
        return []
    return list(
        session.scalars(
            select(Frame.id)
            .join(MappingSession, MappingSession.id == Frame.session_id)
            .where(*_due(map_id, cutoff), Frame.id > after_id)
            .order_by(Frame.id)
            .limit(limit)
        )
    )


def lock_frames(session: Session, *, frame_ids: Sequence[int]) -> list[FrameViews]:
    """The frames of ``frame_ids`` that are still whole, locked until the transaction ends, with their views.

    A second run of retention waits here for the first and then finds them reduced: each is reduced once.
    """
    if not frame_ids:
        return []
    frames = session.execute(
        select(Frame.id, Frame.width, Frame.height, Frame.image)
        .where(Frame.id.in_(list(frame_ids)), Frame.image_reduced_at.is_(None))
        .order_by(Frame.id)
        .with_for_update()
    ).all()
    views: dict[int, list[tuple[int, tuple[int, int, int, int], bytes]]] = {}
    for view_id, frame_id, box, mask in session.execute(
        select(View.id, View.frame_id, View.mask_box, View.mask)
        .where(View.frame_id.in_([f.id for f in frames]))
        .order_by(View.id)
    ):
        views.setdefault(frame_id, []).append((view_id, (box[0], box[1], box[2], box[3]), mask))
    return [
        FrameViews(frame_id=i, width=w, height=h, image=image, views=tuple(views.get(i, ())))
        for i, w, h, image in frames
    ]


def reduce_frames(session: Session, *, images: Mapping[int, bytes]) -> int:
    """Replace the frames' images (by frame id) with their reduced PNGs; returns the bytes the old ones took.

    The caller holds the frames' locks (``lock_frames``).
    """
    if not images:
        return 0
    before = session.scalars(
        select(func.coalesce(func.sum(func.octet_length(Frame.image)), 0)).where(Frame.id.in_(list(images)))
    ).one()
    table = Frame.__table__
    assert isinstance(table, Table)
    session.execute(
        update(table)
        .where(table.c.id == bindparam("frame_id"))
        .values(image=bindparam("image"), media_type="image/png", image_reduced_at=func.now()),
        [{"frame_id": frame_id, "image": image} for frame_id, image in images.items()],
    )
    return int(before)


def get_usage(session: Session, *, map_id: uuid.UUID, keep_sessions: int | None) -> RetentionUsage:
    """What the map's frames hold now, and how many ``keep_sessions`` would still reduce."""
    reduced = Frame.image_reduced_at.is_not(None)
    size = func.octet_length(Frame.image)
    kept, done, frame_bytes, reduced_bytes = session.execute(
        select(
            func.count().filter(~reduced),
            func.count().filter(reduced),
            func.coalesce(func.sum(size).filter(~reduced), 0),
            func.coalesce(func.sum(size).filter(reduced), 0),
        )
        .select_from(Frame)
        .join(MappingSession, MappingSession.id == Frame.session_id)
        .where(MappingSession.map_id == map_id)
    ).one()
    due = 0
    if keep_sessions is not None:
        cutoff = _cutoff(session, map_id, keep_sessions)
        if cutoff > 0:
            due = session.scalars(
                select(func.count())
                .select_from(Frame)
                .join(MappingSession, MappingSession.id == Frame.session_id)
                .where(*_due(map_id, cutoff))
            ).one()
    return RetentionUsage(
        frames_kept=int(kept),
        frames_reduced=int(done),
        frame_bytes=int(frame_bytes),
        reduced_bytes=int(reduced_bytes),
        frames_due=int(due),
    )

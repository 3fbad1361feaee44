"""Repository functions of retention: which frame images a map's policy lets go, and dropping them.

A map's policy keeps the frame images of its last N applied sessions. Beyond them a frame's image is dropped
and each of its views keeps its crop instead (``view.crop``: the pixels under the mask, over the mask's box),
written in the same statement batch as the image is set to NULL, so a reader always finds one or the other.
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
from graph_store.models import Frame, Map, MappingSession, Observation, SessionStatus, View


@dataclass(frozen=True)
class FrameViews:
    """One frame whose image is to be dropped, with what its views' crops are cut from."""

    frame_id: int
    width: int
    height: int
    image: bytes
    #: ``(view id, mask box, packed mask)`` of each view on the frame.
    views: tuple[tuple[int, tuple[int, int, int, int], bytes], ...]


@dataclass(frozen=True)
class RetentionUsage:
    """What a map keeps now: frames with their image and without, and the bytes of each kind of image."""

    frames_kept: int
    frames_dropped: int
    frame_bytes: int
    crop_bytes: int
    #: Frames that the map's policy would drop and that still have their image (0 once applied).
    frames_due: int


def _cutoff(session: Session, map_id: uuid.UUID, keep_sessions: int) -> int:
    """The highest applied sequence whose frames the policy drops (0: none)."""
    applied = session.scalars(select(Map.applied_sessions).where(Map.id == map_id)).one_or_none()
    if applied is None:
        raise NotFoundError(f"map {map_id} does not exist")
    return max(applied - keep_sessions, 0)


def _due(map_id: uuid.UUID, cutoff: int) -> list[ColumnElement[bool]]:
    """Conditions of a frame of the map whose image the policy drops and which still has it."""
    return [
        MappingSession.map_id == map_id,
        MappingSession.status == SessionStatus.APPLIED,
        MappingSession.sequence <= cutoff,
        Frame.image.is_not(None),
    ]


def list_frames_due(
    session: Session, *, map_id: uuid.UUID, keep_sessions: int, after_id: int = 0, limit: int = 100
) -> list[int]:
    """Ids (ascending, above ``after_id``, at most ``limit``) of frames whose image the policy drops.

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
    """The frames of ``frame_ids`` that still have their image, locked until the transaction ends, with views.

    A second run of retention waits here for the first and then finds the image gone: each image is dropped once.
    """
    if not frame_ids:
        return []
    frames = session.execute(
        select(Frame.id, Frame.width, Frame.height, Frame.image)
        .where(Frame.id.in_(list(frame_ids)), Frame.image.is_not(None))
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
        if image is not None
    ]


def drop_frame_images(session: Session, *, frame_ids: Sequence[int], crops: Mapping[int, bytes]) -> int:
    """Write the views' ``crops`` (by view id) and drop the frames' images; returns the image bytes dropped.

    The caller holds the frames' locks (``lock_frames``) and gives a crop for every view on them.
    """
    if not frame_ids:
        return 0
    if crops:
        table = View.__table__
        assert isinstance(table, Table)
        session.execute(
            update(table).where(table.c.id == bindparam("view_id")).values(crop=bindparam("crop")),
            [{"view_id": view_id, "crop": crop} for view_id, crop in crops.items()],
        )
    dropped = session.scalars(
        select(func.coalesce(func.sum(func.octet_length(Frame.image)), 0)).where(Frame.id.in_(list(frame_ids)))
    ).one()
    session.execute(
        update(Frame)
        .where(Frame.id.in_(list(frame_ids)), Frame.image.is_not(None))
        .values(image=None, image_dropped_at=func.now())
    )
    return int(dropped)


def get_usage(session: Session, *, map_id: uuid.UUID, keep_sessions: int | None) -> RetentionUsage:
    """What the map's frames and crops hold now, and how many frames ``keep_sessions`` would still drop."""
    of_map = (
        select(Frame.id)
        .join(MappingSession, MappingSession.id == Frame.session_id)
        .where(MappingSession.map_id == map_id)
    )
    kept, dropped, frame_bytes = session.execute(
        select(
            func.count(Frame.image),
            func.count(Frame.image_dropped_at),
            func.coalesce(func.sum(func.octet_length(Frame.image)), 0),
        ).where(Frame.id.in_(of_map.scalar_subquery()))
    ).one()
    crop_bytes = session.scalars(
        select(func.coalesce(func.sum(func.octet_length(View.crop)), 0))
        .join(Observation, Observation.id == View.observation_id)
        .join(MappingSession, MappingSession.id == Observation.session_id)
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
        frames_dropped=int(dropped),
        frame_bytes=int(frame_bytes),
        crop_bytes=int(crop_bytes),
        frames_due=int(due),
    )


def get_view_crop(session: Session, *, session_id: uuid.UUID, symbol: str, frame_external_id: str) -> bytes:
    """The kept crop of observation ``symbol``'s view on a frame whose image was dropped (raises NotFoundError)."""
    crop = session.scalars(
        select(View.crop)
        .join(Observation, Observation.id == View.observation_id)
        .join(Frame, Frame.id == View.frame_id)
        .where(
            Observation.session_id == session_id,
            Observation.symbol == symbol,
            Frame.session_id == session_id,
            Frame.external_id == frame_external_id,
        )
    ).one_or_none()
    if crop is None:
        raise NotFoundError(f"session {session_id} has no kept crop of {symbol} on frame {frame_external_id!r}")
    return crop

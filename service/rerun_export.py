"""A map's history as a rerun recording (``.rrd``), which robotics users open with the rerun viewer.

One step of the ``session`` timeline per applied session, in the order the sessions were applied (and the
same steps on the ``recorded_at`` timeline, at each session's start time). At each step:

- ``world/objects/{object id}``: every object of the map as of that session, a box with its class and the
  first characters of its identity as label, coloured by cluster (absent objects grey), and its identity,
  state, cluster and class as values beside the box;
- ``world/moves``: an arrow from where each object that moved was to where this session saw it;
- ``world/places``: the places of the session's own graph (Spark-DSG layer 3);
- ``views/{object id}``: the largest view of each object this session saw: its frame cropped to the mask,
  background black (what ``GET /maps/{map}/views/{id}.png`` serves).

rerun-sdk is an optional dependency (``pip install 'react-sg[rerun]'``): it is imported only here, when a
recording is written, and :func:`require_rerun` says how to install it when it is missing.
"""

from __future__ import annotations

import colorsys
import uuid
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from graph_store import queries, sessions
from graph_store.models import ObjectStateDb, SessionStatus
from graph_store.records import MapInfo, ObservationRecord, SessionInfo, ViewRecord
from service.convert import decode_image, view_mask

#: What to run when rerun-sdk is missing (the extra of pyproject.toml pins the version).
INSTALL_HINT = "pip install 'rerun-sdk==0.46.*' (or the project's extra: pip install '.[rerun]')"
APPLICATION_ID = "react-sg"
#: Half the edge of the box drawn for an object whose graph never had a bounding box (metres).
DEFAULT_HALF_SIZE = 0.15
ABSENT_COLOUR = (150, 150, 150, 90)
#: Shifts shorter than this (metres) are not drawn as moves: float noise, not a move.
MOVE_EPSILON = 1e-6


class RerunMissingError(RuntimeError):
    """rerun-sdk is not installed; the message says how to install it."""


def require_rerun() -> ModuleType:
    """The ``rerun`` module; raises :class:`RerunMissingError` (one line, with the install command) without it."""
    try:
        import rerun
    except ImportError:
        raise RerunMissingError(f"--format rrd needs rerun-sdk, which is not installed: {INSTALL_HINT}") from None
    return rerun


@dataclass(frozen=True)
class RecordingSummary:
    """What :func:`write_map_recording` wrote."""

    sessions: int
    objects: int
    images: int


@dataclass
class _Shape:
    """An object's box relative to its position, from the last session whose graph gave it one."""

    offset: NDArray[np.float64]
    half_size: NDArray[np.float64]


def _colour(cluster_id: uuid.UUID) -> tuple[int, int, int, int]:
    """A stable, saturated colour per cluster (hue from the cluster id)."""
    hue = (cluster_id.int % 360) / 360.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.75, 0.95)
    return round(r * 255), round(g * 255), round(b * 255), 255


def _shape(observation: ObservationRecord) -> _Shape | None:
    if observation.bbox_min is None or observation.bbox_max is None:
        return None
    low, high = np.asarray(observation.bbox_min, dtype=np.float64), np.asarray(observation.bbox_max, dtype=np.float64)
    return _Shape(offset=(low + high) / 2 - np.asarray(observation.position), half_size=np.abs(high - low) / 2)


def _largest_view(observation: ObservationRecord) -> ViewRecord | None:
    def area(view: ViewRecord) -> int:
        x0, y0, x1, y1 = view.mask_box
        return (x1 - x0) * (y1 - y0)

    return max(observation.views, key=area, default=None)


def _crop(
    db: Session, session_id: uuid.UUID, view: ViewRecord, frames: dict[str, NDArray[np.uint8]]
) -> NDArray[np.uint8]:
    """The view's frame cropped to its mask's box, background black; ``frames`` caches the decoded frames."""
    rgb = frames.get(view.frame_external_id)
    if rgb is None:
        frame = sessions.get_frame(db, session_id=session_id, external_id=view.frame_external_id)
        rgb = frames[view.frame_external_id] = decode_image(frame.image)
    height, width = rgb.shape[:2]
    mask = view_mask(view.mask_box, view.mask, width, height)
    x0, y0, x1, y1 = view.mask_box
    crop: NDArray[np.uint8] = np.where(mask[y0:y1, x0:x1, None], rgb[y0:y1, x0:x1], 0).astype(np.uint8)
    return crop


def applied_sessions(db: Session, *, map_id: uuid.UUID) -> list[SessionInfo]:
    """The map's applied sessions in the order they were applied."""
    applied = sessions.list_sessions(db, map_id=map_id, status=SessionStatus.APPLIED)
    return sorted(applied, key=lambda s: (s.sequence or 0, s.applied_at or s.started_at))


def write_map_recording(db: Session, *, map_info: MapInfo, out: Path) -> RecordingSummary:
    """Write the history of ``map_info`` to ``out`` as a rerun recording (see the module docstring).

    Raises :class:`RerunMissingError` without rerun-sdk (before anything is read or written).
    """
    rr = require_rerun()
    history = applied_sessions(db, map_id=map_info.id)
    recording = rr.RecordingStream(APPLICATION_ID, recording_id=str(map_info.id))
    recording.save(out)
    recording.send_property("react_sg", rr.AnyValues(map=map_info.name, map_id=str(map_info.id), sessions=len(history)))
    shapes: dict[uuid.UUID, _Shape] = {}
    last_position: dict[uuid.UUID, NDArray[np.float64]] = {}
    images = 0
    for info in history:
        recording.set_time("session", sequence=info.sequence or 0)
        recording.set_time("recorded_at", timestamp=info.started_at)
        graph = sessions.get_session_graph(db, session_id=info.id, with_views=True)
        seen = {o.object_id: o for o in graph.observations if o.object_id is not None}
        for object_id, observation in seen.items():
            shape = _shape(observation)
            if shape is not None:
                shapes[object_id] = shape
        origins, vectors = [], []
        for obj in queries.list_objects(db, map_id=map_info.id, as_of_session=info.id):
            position = np.asarray(obj.position, dtype=np.float64)
            shape = shapes.get(obj.id)
            half = shape.half_size if shape is not None else np.full(3, DEFAULT_HALF_SIZE)
            centre = position + (shape.offset if shape is not None else 0.0)
            absent = obj.state is ObjectStateDb.ABSENT
            recording.log(
                f"world/objects/{obj.id}",
                rr.Boxes3D(
                    centers=[centre],
                    half_sizes=[half],
                    labels=[f"{obj.semantic_label} {str(obj.id)[:8]}" + (" (absent)" if absent else "")],
                    colors=[ABSENT_COLOUR if absent else _colour(obj.cluster_id)],
                ),
                rr.AnyValues(
                    object_id=str(obj.id),
                    state=obj.state.value,
                    cluster_id=str(obj.cluster_id),
                    semantic_label=obj.semantic_label,
                    as_of_session=info.external_id,
                ),
            )
            before = last_position.get(obj.id)
            if obj.id in seen and before is not None and float(np.linalg.norm(position - before)) > MOVE_EPSILON:
                origins.append(before)
                vectors.append(position - before)
            last_position[obj.id] = position
        moves = rr.Arrows3D(origins=np.reshape(origins, (-1, 3)), vectors=np.reshape(vectors, (-1, 3)))
        recording.log("world/moves", moves)
        places = [n.position for n in graph.nodes if n.layer == 3]
        recording.log("world/places", rr.Points3D(np.reshape(places, (-1, 3)), radii=0.05))
        frames: dict[str, NDArray[np.uint8]] = {}
        for object_id, observation in seen.items():
            view = _largest_view(observation)
            if view is not None:
                recording.log(f"views/{object_id}", rr.Image(_crop(db, info.id, view, frames)))
                images += 1
    recording.flush()
    recording.disconnect()
    return RecordingSummary(sessions=len(history), objects=len(last_position), images=images)

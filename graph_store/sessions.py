"""Repository functions for sessions and what they carry: frames, observations, views and the rest of the graph.

Everything a robot sends is stored as it arrives, so a restart loses nothing of an open session.
"""

from __future__ import annotations

import uuid
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, cast

import numpy as np
from sqlalchemy import Table, bindparam, delete, select, text, update
from sqlalchemy.dialects.postgresql import insert
from sqlalchemy.orm import Session, defer

from graph_store.errors import ConflictError, InvalidDataError, NotFoundError
from graph_store.maps import ensure_robot
from graph_store.models import (
    EmbeddingModel,
    Frame,
    Map,
    MappingSession,
    Observation,
    Robot,
    SceneEdge,
    SceneNode,
    SessionStatus,
    View,
)
from graph_store.records import (
    EdgeRecord,
    FrameRecord,
    ObservationRecord,
    SceneNodeRecord,
    SessionGraph,
    SessionInfo,
    ViewRecord,
)
from graph_store.vector_binds import BinaryVector, BinaryVectorType, use_binary_vectors
from graph_store.vectors import HALF_MAX, as_vector, binary, ensure_view_index, from_binary


def _session_info(row: MappingSession, robot: str) -> SessionInfo:
    return SessionInfo(
        id=row.id,
        map_id=row.map_id,
        robot=robot,
        external_id=row.external_id,
        status=row.status,
        started_at=row.started_at,
        ended_at=row.ended_at,
        applied_at=row.applied_at,
        sequence=row.sequence,
        parameters=dict(row.parameters),
        covered_region=row.covered_region,
        error=row.error,
        snapshot_sequence=row.snapshot_sequence,
    )


def _get_row(session: Session, session_id: uuid.UUID) -> MappingSession:
    row = session.get(MappingSession, session_id)
    if row is None:
        raise NotFoundError(f"session {session_id} does not exist")
    return row


def _require_open(row: MappingSession) -> None:
    if row.status is not SessionStatus.OPEN:
        raise ConflictError(f"session {row.id} is {row.status.value}, not open")


def ensure_session(
    session: Session,
    *,
    map_id: uuid.UUID,
    robot: str,
    external_id: str,
    started_at: datetime | None = None,
    parameters: Mapping[str, Any] | None = None,
    covered_region: list[Any] | None = None,
) -> SessionInfo:
    """The robot's session ``external_id`` on the map, opened with these values if it does not exist yet.

    Safe when the same session is opened twice at once (a robot resending to two replicas): ON CONFLICT waits
    for the other opener's transaction and yields to its row instead of failing.
    """
    if session.get(Map, map_id) is None:
        raise NotFoundError(f"map {map_id} does not exist")
    robot_id = ensure_robot(session, name=robot)
    values: dict[str, Any] = {
        "id": uuid.uuid4(),
        "map_id": map_id,
        "robot_id": robot_id,
        "external_id": external_id,
        "status": SessionStatus.OPEN,
        "parameters": dict(parameters or {}),
        "covered_region": covered_region,
    }
    if started_at is not None:
        values["started_at"] = started_at
    session.execute(
        insert(MappingSession)
        .values(values)
        .on_conflict_do_nothing(index_elements=["map_id", "robot_id", "external_id"])
    )
    found = find_session(session, map_id=map_id, robot=robot, external_id=external_id)
    assert found is not None  # inserted above, or by the transaction the insert yielded to
    return found


def lock_session(session: Session, *, session_id: uuid.UUID) -> SessionInfo:
    """The session as committed now, its row locked until the transaction ends.

    Writers of one session's data take it so that two copies of one upload are stored one after the other.
    A ``FOR NO KEY UPDATE`` lock: frames and observations may still be inserted for the session meanwhile.
    """
    row = session.get(MappingSession, session_id, populate_existing=True, with_for_update={"key_share": True})
    if row is None:
        raise NotFoundError(f"session {session_id} does not exist")
    robot = session.scalars(select(Robot.name).where(Robot.id == row.robot_id)).one()
    return _session_info(row, robot)


def advance_snapshot_sequence(session: Session, *, session_id: uuid.UUID, sequence: int) -> bool:
    """Record ``sequence`` as the open session's latest stored snapshot; False when it is not above the stored one.

    Locks the session row (as ``lock_session``), so two copies of one snapshot, or a late older one, cannot both
    win; the caller replaces the layer in the same transaction only when this returns True.
    """
    row = session.get(MappingSession, session_id, populate_existing=True, with_for_update={"key_share": True})
    if row is None:
        raise NotFoundError(f"session {session_id} does not exist")
    _require_open(row)
    if sequence <= row.snapshot_sequence:
        return False
    row.snapshot_sequence = sequence
    session.flush()
    return True


def get_session(session: Session, *, session_id: uuid.UUID) -> SessionInfo:
    """The session with this id (raises NotFoundError)."""
    row = _get_row(session, session_id)
    robot = session.scalars(select(Robot.name).where(Robot.id == row.robot_id)).one()
    return _session_info(row, robot)


def find_session(session: Session, *, map_id: uuid.UUID, robot: str, external_id: str) -> SessionInfo | None:
    """The session a robot calls ``external_id`` on a map, or None."""
    found = session.execute(
        select(MappingSession, Robot.name)
        .join(Robot, Robot.id == MappingSession.robot_id)
        .where(
            MappingSession.map_id == map_id,
            Robot.name == robot,
            MappingSession.external_id == external_id,
        )
    ).one_or_none()
    return _session_info(found[0], found[1]) if found else None


def list_sessions(session: Session, *, map_id: uuid.UUID, status: SessionStatus | None = None) -> list[SessionInfo]:
    """Sessions of a map: applied ones in their applied order, then the others by start time."""
    query = (
        select(MappingSession, Robot.name)
        .join(Robot, Robot.id == MappingSession.robot_id)
        .where(MappingSession.map_id == map_id)
        .order_by(MappingSession.sequence.asc().nulls_last(), MappingSession.started_at, MappingSession.id)
    )
    if status is not None:
        query = query.where(MappingSession.status == status)
    return [_session_info(row, robot) for row, robot in session.execute(query)]


def add_frames(session: Session, *, session_id: uuid.UUID, frames: Iterable[FrameRecord]) -> int:
    """Store frames of an open session; a frame id already stored is skipped. Returns how many were new."""
    row = _get_row(session, session_id)
    _require_open(row)
    values = [
        {
            "session_id": session_id,
            "external_id": f.external_id,
            "captured_at": f.captured_at,
            "width": f.width,
            "height": f.height,
            "media_type": f.media_type,
            "image": f.image,
            "camera_pose": list(f.camera_pose) if f.camera_pose is not None else None,
        }
        for f in frames
    ]
    if not values:
        return 0
    # Robots resend after a lost acknowledgement: the same frame twice must be harmless.
    inserted = session.scalars(
        insert(Frame)
        .values(values)
        .on_conflict_do_nothing(index_elements=["session_id", "external_id"])
        .returning(Frame.id)
    ).all()
    return len(inserted)


def _map_dim(session: Session, map_id: uuid.UUID) -> int | None:
    model_id = session.scalars(select(Map.embedding_model_id).where(Map.id == map_id)).one()
    if model_id is None:
        return None
    return session.scalars(select(EmbeddingModel.dim).where(EmbeddingModel.id == model_id)).one()


def _checked_vector(
    vector: Any, dim: int | None, what: str, *, half: bool = False
) -> np.ndarray[Any, np.dtype[np.float32]] | None:
    """``vector`` as float32 (d,), refused unless finite, of the map's dimension and (``half``: a view embedding,
    stored at half precision) within ±``HALF_MAX``."""
    if vector is None:
        return None
    array = as_vector(vector)
    if dim is not None and array.shape[0] != dim:
        raise InvalidDataError(f"{what} has dimension {array.shape[0]}, but the map's model has {dim}")
    if not np.all(np.isfinite(array)):
        raise InvalidDataError(f"{what} contains NaN or infinite values")
    if half and array.size:
        worst = int(np.argmax(np.abs(array)))
        if abs(float(array[worst])) > HALF_MAX:
            raise InvalidDataError(
                f"{what} has value {float(array[worst]):g} at index {worst}: view embeddings are stored at half "
                f"precision, within ±{HALF_MAX:g}"
            )
    return array


def _checked_position(position: Sequence[float], what: str) -> tuple[float, float, float]:
    if len(position) != 3 or not all(np.isfinite(position)):
        raise InvalidDataError(f"{what} must be 3 finite numbers, got {list(position)}")
    return (float(position[0]), float(position[1]), float(position[2]))


def _checked_sides(sides: Sequence[float] | None, what: str) -> list[float] | None:
    """An oriented box's three sides (> 0) as the row keeps them; None stays None."""
    if sides is None:
        return None
    checked = _checked_position(sides, what)
    if min(checked) <= 0:
        raise InvalidDataError(f"{what} must be > 0, got {list(checked)}")
    return list(checked)


def replace_observations(
    session: Session, *, session_id: uuid.UUID, observations: Sequence[ObservationRecord]
) -> dict[str, int]:
    """Make ``observations`` the object layer of an open session (online robots resend it as it grows).

    Observations no longer in the layer are deleted; the others are updated in place, keeping their ids, and
    their views are replaced. An observation sent without a node embedding keeps the one it has while its
    views stay as they were (the node embedding is their median). Returns observation ids by symbol.
    """
    row = _get_row(session, session_id)
    _require_open(row)
    dim = _map_dim(session, row.map_id)
    if dim is not None:
        # Before any view is written here: creating the index locks out others' view writes, not its own.
        ensure_view_index(session, map_id=row.map_id, dim=dim)
    symbols = [o.symbol for o in observations]
    if len(set(symbols)) != len(symbols):
        raise InvalidDataError("observation symbols must be unique within a session")
    frame_ids = dict(session.execute(select(Frame.external_id, Frame.id).where(Frame.session_id == session_id)).all())
    # Vectors are neither compared nor needed here, and parsing 1,000 of them per snapshot was most of an
    # online cycle: they stay unloaded unless replaced.
    existing = {
        o.symbol: o
        for o in session.scalars(
            select(Observation).where(Observation.session_id == session_id).options(defer(Observation.embedding))
        )
    }
    # Plain rows, not ORM objects: building 1,000 of them on every snapshot, to find them all unchanged, was most
    # of storing it.
    stored_views: dict[int, dict[int, _StoredView]] = {}
    for view_id, observation_id, frame_id, mask_box, mask in session.execute(
        select(View.id, View.observation_id, View.frame_id, View.mask_box, View.mask)
        .join(Observation, Observation.id == View.observation_id)
        .where(Observation.session_id == session_id)
    ):
        stored_views.setdefault(observation_id, {})[frame_id] = _StoredView(view_id, list(mask_box), bytes(mask))
    kept = set(symbols)
    for symbol, stale in existing.items():
        if symbol not in kept:
            session.delete(stale)
    ids: dict[str, int] = {}
    for record in observations:
        what = f"observation {record.symbol}"
        embedding = _checked_vector(record.embedding, dim, f"{what} embedding")
        obs = existing.get(record.symbol)
        if obs is None:
            obs = Observation(session_id=session_id, symbol=record.symbol, embedding=None, embedding_dim=None)
            session.add(obs)
        obs.semantic_label = record.semantic_label
        obs.x, obs.y, obs.z = _checked_position(record.position, f"{what} position")
        obs.bbox_min = list(_checked_position(record.bbox_min, f"{what} bbox_min")) if record.bbox_min else None
        obs.bbox_max = list(_checked_position(record.bbox_max, f"{what} bbox_max")) if record.bbox_max else None
        obs.bbox_oriented_size = _checked_sides(record.bbox_oriented_size, f"{what} bbox_oriented_size")
        obs.view_count = record.view_count or len(record.views)
        obs.attributes = dict(record.attributes)
        if obs.id is None:
            session.flush()
        views_changed = _replace_views(
            session, obs.id, row.map_id, stored_views.get(obs.id, {}), record.views, frame_ids, dim, what
        )
        if embedding is not None or views_changed:
            obs.embedding = embedding
            obs.embedding_dim = None if embedding is None else int(embedding.shape[0])
        ids[record.symbol] = obs.id
    session.flush()
    return ids


@dataclass(frozen=True)
class _StoredView:
    """What a resent view is compared with: its stored row's id, mask box and mask."""

    id: int
    mask_box: list[int]
    mask: bytes


def _replace_views(
    session: Session,
    observation_id: int,
    map_id: uuid.UUID,
    stored: Mapping[int, _StoredView],
    views: Sequence[ViewRecord],
    frame_ids: Mapping[str, int],
    dim: int | None,
    what: str,
) -> bool:
    """Make ``views`` the observation's views (``stored``: its views now, by frame id); True if any changed.

    An unchanged view keeps its row and its embedding. Online robots resend the whole object layer as it
    grows: keeping unchanged views is what lets each view be embedded once.
    """
    changed = False
    wanted: set[int] = set()
    for view in views:
        frame_id = frame_ids.get(view.frame_external_id)
        old = None if frame_id is None else stored.get(frame_id)
        if (
            frame_id is not None
            and old is not None
            and view.embedding is None
            and old.mask == view.mask
            and old.mask_box == list(view.mask_box)
        ):
            # Unchanged and nothing to store: most views of every online snapshot, so no row is built for them.
            wanted.add(frame_id)
            continue
        row = _view_row(observation_id, map_id, view, frame_ids, dim, what)
        wanted.add(row.frame_id)
        old = stored.get(row.frame_id)
        if old is not None and old.mask == row.mask and old.mask_box == list(row.mask_box):
            if row.embedding is not None:
                session.execute(
                    update(View)
                    .where(View.id == old.id)
                    .values(embedding=row.embedding, embedding_dim=row.embedding_dim)
                )
                changed = True
            continue
        changed = True
        if old is not None:
            # Gone before its replacement is inserted: (observation, frame) is unique.
            session.execute(delete(View).where(View.id == old.id))
        session.add(row)
    gone = [old.id for frame_id, old in stored.items() if frame_id not in wanted]
    if gone:
        session.execute(delete(View).where(View.id.in_(gone)))
        changed = True
    return changed


def _view_row(
    observation_id: int, map_id: uuid.UUID, view: ViewRecord, frame_ids: Mapping[str, int], dim: int | None, what: str
) -> View:
    frame_id = frame_ids.get(view.frame_external_id)
    if frame_id is None:
        raise InvalidDataError(f"{what} has a view on frame {view.frame_external_id!r}, which was never sent")
    embedding = _checked_vector(view.embedding, dim, f"{what} view embedding", half=True)
    return View(
        observation_id=observation_id,
        frame_id=frame_id,
        map_id=map_id,
        mask_box=list(view.mask_box),
        mask=view.mask,
        embedding=embedding,
        embedding_dim=None if embedding is None else int(embedding.shape[0]),
    )


def replace_graph(
    session: Session,
    *,
    session_id: uuid.UUID,
    nodes: Sequence[SceneNodeRecord],
    edges: Sequence[EdgeRecord],
) -> None:
    """Make ``nodes`` and ``edges`` the non-object layers and the edges of an open session's graph."""
    row = _get_row(session, session_id)
    _require_open(row)
    session.execute(delete(SceneNode).where(SceneNode.session_id == session_id))
    session.execute(delete(SceneEdge).where(SceneEdge.session_id == session_id))
    for node in nodes:
        x, y, z = _checked_position(node.position, f"node {node.symbol} position")
        session.add(
            SceneNode(
                session_id=session_id,
                layer=node.layer,
                symbol=node.symbol,
                semantic_label=node.semantic_label,
                x=x,
                y=y,
                z=z,
                attributes=dict(node.attributes),
            )
        )
    seen: set[tuple[str, str]] = set()
    for edge in edges:
        # The graph is undirected: (a, b) and (b, a) are one edge.
        key = (min(edge.source, edge.target), max(edge.source, edge.target))
        if key in seen:
            continue
        seen.add(key)
        session.add(
            SceneEdge(
                session_id=session_id,
                source=edge.source,
                target=edge.target,
                weight=edge.weight,
                attributes=dict(edge.attributes),
            )
        )
    session.flush()


def list_observations(
    session: Session,
    *,
    session_id: uuid.UUID,
    with_views: bool = False,
    symbols: Collection[str] | None = None,
) -> list[ObservationRecord]:
    """The object layer of a session (only the observations named in ``symbols`` when given), by symbol."""
    _get_row(session, session_id)
    # The node embedding in pgvector's binary form: parsing its text was most of this read on every snapshot.
    chosen = (
        select(Observation, binary(Observation.embedding))
        .where(Observation.session_id == session_id)
        .options(defer(Observation.embedding))
        .order_by(Observation.symbol)
    )
    if symbols is not None:
        chosen = chosen.where(Observation.symbol.in_(list(symbols)))
    loaded = session.execute(chosen).all()
    rows = [r for r, _ in loaded]
    embeddings = {r.id: None if e is None else from_binary(e) for r, e in loaded}
    views: dict[int, list[ViewRecord]] = {}
    if with_views and rows:
        query = (
            select(View, Frame.external_id)
            .join(Frame, Frame.id == View.frame_id)
            .where(View.observation_id.in_([r.id for r in rows]))
            .order_by(View.id)
        )
        for view, frame in session.execute(query):
            x0, y0, x1, y1 = view.mask_box
            views.setdefault(view.observation_id, []).append(
                ViewRecord(
                    frame_external_id=frame,
                    mask_box=(x0, y0, x1, y1),
                    mask=view.mask,
                    embedding=None if view.embedding is None else as_vector(view.embedding),
                )
            )
    return [
        ObservationRecord(
            symbol=r.symbol,
            semantic_label=r.semantic_label,
            position=(r.x, r.y, r.z),
            bbox_min=_position_or_none(r.bbox_min),
            bbox_max=_position_or_none(r.bbox_max),
            bbox_oriented_size=_position_or_none(r.bbox_oriented_size),
            embedding=embeddings[r.id],
            view_count=r.view_count,
            attributes=dict(r.attributes),
            views=tuple(views.get(r.id, ())),
            object_id=r.object_id,
        )
        for r in rows
    ]


def list_unembedded_symbols(session: Session, *, session_id: uuid.UUID) -> list[str]:
    """Symbols of the session's observations that have no node embedding (new, or their views changed)."""
    return list(
        session.scalars(
            select(Observation.symbol)
            .where(Observation.session_id == session_id, Observation.embedding.is_(None))
            .order_by(Observation.symbol)
        )
    )


def _position_or_none(values: list[float] | None) -> tuple[float, float, float] | None:
    return None if values is None else (values[0], values[1], values[2])


def get_session_graph(session: Session, *, session_id: uuid.UUID, with_views: bool = True) -> SessionGraph:
    """A session's whole scene graph as stored: objects (with their views unless told not), other layers, edges."""
    observations = list_observations(session, session_id=session_id, with_views=with_views)
    nodes = session.scalars(
        select(SceneNode).where(SceneNode.session_id == session_id).order_by(SceneNode.layer, SceneNode.symbol)
    ).all()
    edges = session.scalars(select(SceneEdge).where(SceneEdge.session_id == session_id).order_by(SceneEdge.id)).all()
    return SessionGraph(
        observations=tuple(observations),
        nodes=tuple(
            SceneNodeRecord(
                layer=n.layer,
                symbol=n.symbol,
                position=(n.x, n.y, n.z),
                semantic_label=n.semantic_label,
                attributes=dict(n.attributes),
            )
            for n in nodes
        ),
        edges=tuple(
            EdgeRecord(source=e.source, target=e.target, weight=e.weight, attributes=dict(e.attributes)) for e in edges
        ),
    )


def list_view_embeddings(session: Session, *, session_id: uuid.UUID) -> dict[str, np.ndarray[Any, Any]]:
    """Each observation's view embeddings (v, d) float32, by symbol, in view order; masks and images stay unread.

    Only views embedded at the observation's own dimension count (the model that made its node embedding);
    observations without such views are left out.
    """
    rows = session.execute(
        select(Observation.symbol, binary(View.embedding))
        .join(View, View.observation_id == Observation.id)
        .where(
            Observation.session_id == session_id,
            View.embedding.is_not(None),
            View.embedding_dim == Observation.embedding_dim,
        )
        .order_by(Observation.symbol, View.id)
    )
    stacks: dict[str, list[np.ndarray[Any, Any]]] = {}
    for symbol, embedding in rows:
        stacks.setdefault(symbol, []).append(from_binary(embedding))
    return {symbol: np.vstack(vectors) for symbol, vectors in stacks.items()}


def list_view_vectors(
    session: Session, *, session_id: uuid.UUID, symbols: Collection[str]
) -> dict[str, np.ndarray[Any, Any]]:
    """The embedded views' vectors (v, d) float32 of the observations named in ``symbols``, by symbol, in view
    order, whichever model embedded them; observations without an embedded view are left out.

    What a node median is taken of, read in binary with nothing else of the view (masks and frames stay unread).
    """
    if not symbols:
        return {}
    rows = session.execute(
        select(Observation.symbol, binary(View.embedding))
        .join(View, View.observation_id == Observation.id)
        .where(
            Observation.session_id == session_id,
            Observation.symbol.in_(list(symbols)),
            View.embedding.is_not(None),
        )
        .order_by(Observation.symbol, View.id)
    )
    stacks: dict[str, list[np.ndarray[Any, Any]]] = {}
    for symbol, embedding in rows:
        stacks.setdefault(symbol, []).append(from_binary(embedding))
    return {symbol: np.vstack(vectors) for symbol, vectors in stacks.items()}


# What list_view_embeddings returns, as a count and a digest of its rows' (id, xmin), without reading a vector.
# ``xmin`` is the transaction that wrote a row's current version: writing a view's embedding again (a model
# switch, a resent view) gives its row another, so a rewrite in place shows as well as a view added or removed.
_VIEW_EMBEDDINGS_STATE_SQL = text(
    """
    SELECT count(*), md5(coalesce(string_agg(view.id::text || ':' || view.xmin::text, ',' ORDER BY view.id), ''))
    FROM view JOIN observation ON observation.id = view.observation_id
    WHERE observation.session_id = :session_id AND view.embedding IS NOT NULL
      AND view.embedding_dim = observation.embedding_dim
    """
)


def get_view_embeddings_state(session: Session, *, session_id: uuid.UUID) -> tuple[int, str]:
    """A fingerprint of :func:`list_view_embeddings`: equal while no view it returns was added, removed or written.

    Reading a session's thousand view vectors was most of an online snapshot's reads; this reads none, so a
    caller that keeps them can tell in one query whether they are still what is stored. Rows written in one
    transaction share its ``xmin``: a caller compares fingerprints read in different transactions.
    """
    count, digest = session.execute(_VIEW_EMBEDDINGS_STATE_SQL, {"session_id": session_id}).one()
    return (int(count), str(digest))


def get_frame(session: Session, *, session_id: uuid.UUID, external_id: str) -> FrameRecord:
    """One stored frame of a session (raises NotFoundError); once retention reduced it, only its masked pixels."""
    row = session.scalars(
        select(Frame).where(Frame.session_id == session_id, Frame.external_id == external_id)
    ).one_or_none()
    if row is None:
        raise NotFoundError(f"session {session_id} has no frame {external_id!r}")
    return FrameRecord(
        external_id=row.external_id,
        width=row.width,
        height=row.height,
        media_type=row.media_type,
        image=row.image,
        captured_at=row.captured_at,
        camera_pose=tuple(row.camera_pose) if row.camera_pose is not None else None,
    )


@dataclass(frozen=True)
class CameraPosition:
    """Where the camera was when one frame was captured: the translation of its ``world_T_camera``."""

    frame: str
    captured_at: datetime | None
    position: tuple[float, float, float]


def list_camera_positions(session: Session, *, session_id: uuid.UUID) -> list[CameraPosition]:
    """The robot's trajectory: the camera position of each frame that has a pose, in capture order."""
    rows = session.execute(
        select(Frame.external_id, Frame.captured_at, Frame.camera_pose)
        .where(Frame.session_id == session_id, Frame.camera_pose.is_not(None))
        .order_by(Frame.captured_at.nulls_last(), Frame.id)
    )
    # Row-major 4x4: the translation is the last column of the first three rows.
    return [
        CameraPosition(frame=frame, captured_at=at, position=(pose[3], pose[7], pose[11]))
        for frame, at, pose in rows
        if pose is not None and len(pose) == 16
    ]


def list_frame_ids(session: Session, *, session_id: uuid.UUID) -> set[str]:
    """The external ids of a session's stored frames (no image is read); empty for an unknown session."""
    return set(session.scalars(select(Frame.external_id).where(Frame.session_id == session_id)))


@dataclass(frozen=True)
class PendingView:
    """A stored view still to be embedded by a model: where its pixels are."""

    view_id: int
    observation_symbol: str
    frame_external_id: str
    mask_box: tuple[int, int, int, int]
    mask: bytes


def list_views_to_embed(session: Session, *, session_id: uuid.UUID, model_id: int) -> list[PendingView]:
    """Views of a session without an embedding by ``model_id`` (never embedded, or by another model)."""
    rows = session.execute(
        select(View.id, Observation.symbol, Frame.external_id, View.mask_box, View.mask)
        .join(Observation, Observation.id == View.observation_id)
        .join(Frame, Frame.id == View.frame_id)
        .where(
            Observation.session_id == session_id,
            (View.embedding_model_id.is_(None)) | (View.embedding_model_id != model_id) | View.embedding.is_(None),
        )
        .order_by(Frame.external_id, View.id)
    )
    return [
        PendingView(view_id=i, observation_symbol=o, frame_external_id=f, mask_box=(b[0], b[1], b[2], b[3]), mask=m)
        for i, o, f, b, m in rows
    ]


def set_view_embeddings(session: Session, *, model_id: int, embeddings: Mapping[int, Any]) -> None:
    """Store the embeddings (by view id) that model ``model_id`` computed."""
    dim = session.scalars(select(EmbeddingModel.dim).where(EmbeddingModel.id == model_id)).one_or_none()
    if dim is None:
        raise NotFoundError(f"embedding model {model_id} does not exist")
    rows = []
    for view_id, vector in embeddings.items():
        array = _checked_vector(vector, dim, f"view {view_id} embedding", half=True)
        rows.append({"view_id": view_id, "vector": None if array is None else BinaryVector(array, half=True)})
    if rows:
        # The maps of these views get their index first (a map without a model stores views without vectors).
        for map_id in session.scalars(
            select(View.map_id).where(View.id.in_([r["view_id"] for r in rows])).distinct()
        ).all():
            ensure_view_index(session, map_id=map_id, dim=dim)
        # One executemany instead of a statement per view: a session has hundreds to thousands of views, and
        # each statement was a round trip of its own. Core, not the ORM's bulk update, so that a view deleted
        # meanwhile (a re-sent object layer) is skipped as before instead of failing the batch. The vectors go
        # in binary (graph_store.vector_binds): as text they cost more than the rest of the statement.
        use_binary_vectors(session)
        table = cast(Table, View.__table__)
        session.execute(
            update(table)
            .where(table.c.id == bindparam("view_id"))
            .values(
                embedding=bindparam("vector", type_=BinaryVectorType()), embedding_dim=dim, embedding_model_id=model_id
            ),
            rows,
        )


def set_observation_embeddings(session: Session, *, session_id: uuid.UUID, embeddings: Mapping[str, Any]) -> None:
    """Store node embeddings (by observation symbol) of an open session."""
    row = _get_row(session, session_id)
    _require_open(row)
    dim = _map_dim(session, row.map_id)
    rows = []
    for symbol, vector in embeddings.items():
        array = _checked_vector(vector, dim, f"observation {symbol} embedding")
        assert array is not None
        rows.append(
            {"observation_symbol": symbol, "vector": BinaryVector(array, half=False), "dim": int(array.shape[0])}
        )
    if rows:
        # One executemany, as for the views (and in binary), instead of a round trip per observation.
        use_binary_vectors(session)
        table = cast(Table, Observation.__table__)
        session.execute(
            update(table)
            .where(table.c.session_id == session_id, table.c.symbol == bindparam("observation_symbol"))
            .values(embedding=bindparam("vector", type_=BinaryVectorType()), embedding_dim=bindparam("dim")),
            rows,
        )


# Everything matching an open session reads, summed into a few numbers: the session's layers (observations,
# views and their embeddings, places, edges), its parameters and region, and the map it is matched against
# (applied sessions, model, γ). Any write that could change a provisional change set changes one of them.
# Embeddings are not hashed (that would read every vector): each observation and view row adds its ``xmin``, the
# transaction that wrote its current version, so a vector rewritten in place at the same dimension (a session
# embedded again by a retrained model of the same size) shows as a new row version. See get_view_embeddings_state.
_MATCH_STATE_SQL = text(
    """
    SELECT s.snapshot_sequence, s.status::text, md5(s.parameters::text), md5(coalesce(s.covered_region::text, '')),
           m.applied_sessions, m.embedding_model_id, m.visual_threshold,
           o.n, o.h, v.n, v.ids, v.embedded, v.h, g.n, g.h, e.n, e.h
    FROM session s
    JOIN map m ON m.id = s.map_id
    CROSS JOIN LATERAL (
        SELECT count(*) AS n, coalesce(sum(hashtext(concat_ws('|', symbol, semantic_label, x, y, z, embedding_dim,
               view_count, bbox_min::text, bbox_max::text, bbox_oriented_size::text,
               xmin::text))::bigint), 0) AS h
        FROM observation WHERE session_id = s.id) o
    CROSS JOIN LATERAL (
        SELECT count(*) AS n, coalesce(sum(view.id), 0) AS ids, count(view.embedding_dim) AS embedded,
               coalesce(sum(hashtext(view.id::text || ':' || view.xmin::text)::bigint), 0) AS h
        FROM view JOIN observation ON observation.id = view.observation_id WHERE observation.session_id = s.id) v
    CROSS JOIN LATERAL (
        SELECT count(*) AS n, coalesce(sum(hashtext(concat_ws('|', layer, symbol, x, y, z))::bigint), 0) AS h
        FROM scene_node WHERE session_id = s.id) g
    CROSS JOIN LATERAL (
        SELECT count(*) AS n, coalesce(sum(hashtext(concat_ws('|', source, target, weight))::bigint), 0) AS h
        FROM scene_edge WHERE session_id = s.id) e
    WHERE s.id = :session_id
    """
)


def get_match_state(session: Session, *, session_id: uuid.UUID) -> tuple[Any, ...]:
    """A fingerprint of what matching the session reads (its layers and its map); equal while nothing changed.

    One statement of counts and sums, so a cache of provisional change sets can tell a stale entry for the
    price of one query instead of a re-embed and a re-match. A vector rewritten in place changes it through its
    row's version (``xmin``), not its values: compare fingerprints read in different transactions.
    """
    row = session.execute(_MATCH_STATE_SQL, {"session_id": session_id}).one_or_none()
    if row is None:
        raise NotFoundError(f"session {session_id} does not exist")
    return tuple(row)

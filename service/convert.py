"""Conversions between the clients' session model, the store's records and the matcher's values."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from graph_store.records import (
    EdgeRecord,
    FrameRecord,
    ObservationRecord,
    SceneNodeRecord,
    SessionGraph,
    ViewRecord,
)
from matcher import BoundingBox, CoveredRegion, Observation, PlacesGraph
from react_sg_client.masks import decode_mask, encode_mask
from react_sg_client.session import LAYER_PLACES, Frame, SessionData
from react_sg_client.session import CoveredRegion as SessionRegion
from react_sg_client.wire import encode_png


def decode_image(data: bytes) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 pixels of PNG or JPEG bytes."""
    with Image.open(io.BytesIO(data)) as image:
        return np.asarray(image.convert("RGB"), dtype=np.uint8)


def frame_id(frame_number: int) -> str:
    """The store's external id of a session frame."""
    return str(frame_number)


def frame_pixels(data: SessionData) -> dict[str, NDArray[np.uint8]]:
    """The pixels of a session's frames by the store's external id, for embedding what was just stored."""
    return {frame_id(f.id): f.rgb for f in data.frames}


def frame_record(frame: Frame) -> FrameRecord:
    """A clients frame as the store keeps it (PNG, pose row-major).

    The PNG the frame was read from when the reader kept it (a plain RGB PNG that decodes to these pixels:
    :attr:`react_sg_client.session.Frame.png`), byte for byte; otherwise the pixels encoded.
    """
    height, width = frame.rgb.shape[:2]
    return FrameRecord(
        external_id=frame_id(frame.id),
        width=int(width),
        height=int(height),
        media_type="image/png",
        image=frame.png if frame.png is not None else encode_png(frame.rgb),
        camera_pose=None if frame.world_T_camera is None else tuple(frame.world_T_camera.reshape(-1).tolist()),
    )


def observation_records(data: SessionData) -> list[ObservationRecord]:
    """The object layer of a session with its views (masks box-cropped and bit-packed)."""
    records = []
    for obj in data.objects:
        views = []
        for view in obj.views:
            if view.pixel_count == 0:
                continue
            box, packed = encode_mask(view.mask)
            views.append(ViewRecord(frame_external_id=frame_id(view.frame_id), mask_box=box, mask=packed))
        bbox = obj.bbox
        records.append(
            ObservationRecord(
                symbol=obj.symbol,
                semantic_label=obj.semantic_label,
                position=_triple(obj.position),
                bbox_min=_triple(bbox.min) if bbox is not None else None,
                bbox_max=_triple(bbox.max) if bbox is not None else None,
                bbox_oriented_size=_triple(bbox.oriented_size)
                if bbox is not None and bbox.oriented_size is not None
                else None,
                view_count=len(views),
                attributes=dict(obj.attributes),
                views=tuple(views),
            )
        )
    return records


def _triple(values: Any) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


def graph_records(data: SessionData) -> tuple[list[SceneNodeRecord], list[EdgeRecord]]:
    """Places, rooms, buildings and every edge of a session."""
    nodes = [
        SceneNodeRecord(
            layer=node.layer,
            symbol=node.symbol,
            position=_triple(node.position),
            semantic_label=node.semantic_label,
            attributes=dict(node.attributes),
        )
        for node in (*data.places, *data.rooms, *data.buildings)
    ]
    edges = [EdgeRecord(source=e.source, target=e.target, weight=e.weight) for e in data.edges]
    return nodes, edges


def region_json(region: SessionRegion | None) -> list[Any] | None:
    """A covered region as the session row stores it: a list of floor polygons, each a list of (x, y)."""
    if region is None:
        return None
    return [{"polygon": region.polygon.tolist()}]


def matcher_region(stored: list[Any] | None) -> CoveredRegion | None:
    """The matcher's covered region from the stored polygons (z ignored: a floor-plan region)."""
    if not stored:
        return None
    polygons = tuple(np.asarray(entry["polygon"], dtype=np.float64) for entry in stored)
    return CoveredRegion(polygons=polygons, planar=True)


def matcher_observations(
    records: Sequence[ObservationRecord], views: Mapping[str, NDArray[Any]] | None = None
) -> list[Observation]:
    """Stored observations as the matcher takes them; ``views`` (symbol -> (v, d)) adds their view embeddings."""
    views = views or {}
    return [
        Observation(
            id=r.symbol,
            semantic_label=r.semantic_label,
            position=np.asarray(r.position, dtype=np.float64),
            embedding=None if r.embedding is None else np.asarray(r.embedding, dtype=np.float64),
            view_count=max(r.view_count, 1),
            bbox=BoundingBox(
                min=np.asarray(r.bbox_min, float),
                max=np.asarray(r.bbox_max, float),
                oriented_size=None if r.bbox_oriented_size is None else np.asarray(r.bbox_oriented_size, float),
            )
            if r.bbox_min is not None and r.bbox_max is not None
            else None,
            view_embeddings=_view_stack(views.get(r.symbol), r.embedding),
        )
        for r in records
    ]


def _view_stack(stack: NDArray[Any] | None, embedding: Any) -> NDArray[np.float64] | None:
    """A node's view embeddings as float64, when it has a node embedding they could be compared with."""
    if stack is None or embedding is None:
        return None
    return np.asarray(stack, dtype=np.float64)


def places_graph(graph: SessionGraph) -> PlacesGraph | None:
    """The session's places layer as a travel metric, when it has places joined by edges."""
    places = [n for n in graph.nodes if n.layer == LAYER_PLACES]
    index = {n.symbol: i for i, n in enumerate(places)}
    edges = [(index[e.source], index[e.target]) for e in graph.edges if e.source in index and e.target in index]
    if not places or not edges:
        return None
    return PlacesGraph.from_arrays([n.position for n in places], edges)


def view_mask(view_box: Sequence[int], packed: bytes, width: int, height: int) -> NDArray[np.bool_]:
    """Decode a stored view mask to frame size."""
    return decode_mask(tuple(view_box), packed, width=width, height=height)

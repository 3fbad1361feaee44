"""Write a simulated session as the REACT reference code lays a session out, to test the readers on it.

::

    DIR/
      backend/dsg.json                    written by the spark-dsg library, as Hydra and the reference code do
      map_views/map_views.json            [{map_view_id, file}]: no intrinsics, poses or stamps
      map_views/<id>.png                  RGB frames
      instance_views/instance_views.json  [{node_id, class_id, name, masks: [{file, map_view_id, mask_id}]}]
      instance_views/<node>_<view>.png    masks, 0 background, 255 object

No ``session.json``. The graph carries integer class ids only (no label space), so class names exist only in
``instance_views.json`` — a reader that ignores them gives labels like ``"3"``. This module writes what a
foreign tool writes; the service never reads through it.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from react_sg_client.session import LAYER_BUILDINGS, LAYER_PLACES, LAYER_ROOMS, SessionData, encode_symbol

_ATTRIBUTES = {
    LAYER_PLACES: "PlaceNodeAttributes",
    LAYER_ROOMS: "RoomNodeAttributes",
    LAYER_BUILDINGS: "SemanticNodeAttributes",
}


def _dsg() -> Any:
    # Imported lazily (and untyped: spark-dsg ships no type information); only this writer needs it.
    return importlib.import_module("spark_dsg")


def class_ids(session: SessionData) -> dict[str, int]:
    """The integer class id of each object label (sorted by name, from 0), as the graph and views carry it."""
    return {name: index for index, name in enumerate(sorted({obj.semantic_label for obj in session.objects}))}


def write_react_graph(session: SessionData, path: Path) -> Path:
    """The session's graph (objects with class ids, places, rooms, buildings, edges) as Spark-DSG JSON."""
    dsg = _dsg()
    graph = dsg.DynamicSceneGraph()
    ids = class_ids(session)
    for obj in session.objects:
        attributes = dsg.ObjectNodeAttributes()
        attributes.position = np.asarray(obj.position, dtype=np.float64)
        attributes.semantic_label = ids[obj.semantic_label]
        if obj.bbox is not None:
            attributes.bounding_box = dsg.BoundingBox(obj.bbox.dimensions, obj.bbox.center)
        graph.add_node(dsg.DsgLayers.OBJECTS, encode_symbol(obj.symbol), attributes)
    for node in (*session.places, *session.rooms, *session.buildings):
        attributes = getattr(dsg, _ATTRIBUTES[node.layer])()
        attributes.position = np.asarray(node.position, dtype=np.float64)
        graph.add_node(node.layer, encode_symbol(node.symbol), attributes)
    for edge in session.edges:
        info = dsg.EdgeAttributes()
        info.weight = float(edge.weight)
        info.weighted = True
        graph.insert_edge(encode_symbol(edge.source), encode_symbol(edge.target), info)
    path.parent.mkdir(parents=True, exist_ok=True)
    graph.save(str(path), include_mesh=False)
    return path


def _png(path: Path, pixels: np.ndarray[Any, Any], mode: str) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(pixels, mode=mode).save(path, format="PNG", compress_level=1)
    return path.name


def write_react_folder(session: SessionData, directory: str | Path) -> Path:
    """Write ``session`` into ``directory`` in the REACT reference layout (see the module docstring)."""
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    write_react_graph(session, root / "backend" / "dsg.json")
    map_views = [
        {
            "map_view_id": frame.id,
            "file": "map_views/" + _png(root / "map_views" / f"{frame.id:06d}.png", frame.rgb, "RGB"),
        }
        for frame in session.frames
    ]
    (root / "map_views" / "map_views.json").write_text(json.dumps(map_views, indent=1), encoding="utf-8")
    ids = class_ids(session)
    instance_views = []
    for obj in session.objects:
        node_id = encode_symbol(obj.symbol)
        masks = []
        for mask_id, view in enumerate(obj.views):
            pixels = view.mask.astype(np.uint8) * np.uint8(255)
            name = _png(root / "instance_views" / f"{node_id}_{view.frame_id:06d}.png", pixels, "L")
            masks.append({"file": f"instance_views/{name}", "map_view_id": view.frame_id, "mask_id": mask_id})
        instance_views.append(
            {"node_id": node_id, "class_id": ids[obj.semantic_label], "name": obj.semantic_label, "masks": masks}
        )
    (root / "instance_views").mkdir(parents=True, exist_ok=True)
    (root / "instance_views" / "instance_views.json").write_text(json.dumps(instance_views, indent=1), encoding="utf-8")
    return root

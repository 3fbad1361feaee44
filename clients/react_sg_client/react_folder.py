"""A session folder in the REACT reference layout, read as it is: no ``session.json``, no camera needed.

::

    DIR/
      backend/dsg.json  (or backend/dsg_with_mesh.json)   Spark-DSG graph: objects (layer 2), places, rooms, ...
      map_views/map_views.json            [{map_view_id, file}, ...]; intrinsics, world_T_camera, stamp optional
      instance_views/instance_views.json  [{node_id, class_id, name, masks: [{file, map_view_id, mask_id}]}]
      *.png                               frames (RGB) and masks (8-bit, 0 background, 255 object)

``file`` paths are relative to DIR and must stay inside it (:mod:`react_sg_client.layout`). ``mask_id`` (the mask's
index in its frame's segmentation) is not needed and ignored. The graph is read with
:func:`react_sg_client.spark_dsg.read_spark_dsg`.

Labels are class names: an object listed in ``instance_views.json`` takes its entry's ``name``; any other
node whose label came out as a bare class number takes the ``name`` that ``instance_views.json`` gives that
``class_id``, else the graph's label space decides. What the layout does not hold comes from the arguments,
else from these documented defaults: the session id is DIR's name, the map is DIR's parent folder's name
(``scans/lab/run_1`` → map ``lab``, session ``run_1``), the robot is :data:`DEFAULT_ROBOT`, and the start time
is the graph file's modification time.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections import Counter
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from react_sg_client.errors import DumpTooLargeError, InvalidSessionError
from react_sg_client.layout import (
    INSTANCE_VIEWS_FILE,
    MAP_VIEWS_FILE,
    expect_field,
    folder_pixels,
    read_instance_views,
    read_map_views,
    resolve_inside,
)
from react_sg_client.session import ObjectNode, SessionData, View, decode_symbol
from react_sg_client.spark_dsg import read_spark_dsg

logger = logging.getLogger(__name__)

#: Where the REACT reference code writes the graph, in the order they are looked for.
GRAPH_FILES = ("backend/dsg.json", "backend/dsg_with_mesh.json")
#: The robot of a REACT folder when none is given (the reference code runs on Hydra's output).
DEFAULT_ROBOT = "hydra"


def graph_file(directory: Path) -> Path | None:
    """The folder's graph file (``backend/dsg.json`` first), or None when it has neither."""
    for rel in GRAPH_FILES:
        if (directory / rel).is_file():
            return directory / rel
    return None


def is_react_folder(directory: Path) -> bool:
    """Whether ``directory`` looks like a REACT folder: a graph file and ``instance_views.json``."""
    return graph_file(directory) is not None and (directory / INSTANCE_VIEWS_FILE).is_file()


def _read_json(root: Path, rel: str) -> Any:
    path = resolve_inside(root, rel, str(root))
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InvalidSessionError(f"{root}: missing {rel} (not a REACT folder?)") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        # RecursionError: JSON nested deeper than Python's parser goes.
        raise InvalidSessionError(f"{root / rel}: cannot read JSON: {exc}"[:500]) from exc


def _class_names(entries: list[Any], source: str) -> tuple[dict[str, str], dict[int, str]]:
    """(symbol → name, class id → name) from ``instance_views.json``.

    Read before the view reader checks the entries (the classes bound the matcher's work before any image is
    decoded): an entry without a valid node id is skipped here, and refused by the view reader.
    """
    by_node: dict[str, str] = {}
    by_class: dict[int, str] = {}
    for index, entry in enumerate(entries):
        where = f"{source}: [{index}]"
        name = entry.get("name") if isinstance(entry, dict) else None
        if name is None or not isinstance(entry.get("node_id"), int) or isinstance(entry.get("node_id"), bool):
            continue
        name = expect_field(entry, "name", str, where)
        if not name.strip():
            raise InvalidSessionError(f"{where}.name: expected a class name, got {name!r}")
        try:
            symbol = decode_symbol(entry["node_id"])
        except InvalidSessionError:
            continue
        by_node[symbol] = name
        class_id = entry.get("class_id")
        if class_id is not None:
            by_class.setdefault(expect_field(entry, "class_id", int, where), name)
    return by_node, by_class


def _labelled(obj: ObjectNode, name: str | None, by_class: dict[int, str], views: tuple[View, ...]) -> ObjectNode:
    label = obj.semantic_label
    if name is not None:
        label = name
    elif label.isdecimal() and int(label) in by_class:
        label = by_class[int(label)]
    return dataclasses.replace(obj, semantic_label=label, views=views)


def read_react_folder(
    directory: str | Path,
    *,
    map_name: str | None = None,
    robot: str | None = None,
    session_id: str | None = None,
    started_at: datetime | None = None,
    max_pixels: int | None = None,
    max_objects: int | None = None,
    check_classes: Callable[[Mapping[str, int]], None] | None = None,
) -> SessionData:
    """Read a REACT-layout session folder (see the module docstring for the layout and the defaults).

    ``max_pixels`` bounds the frame and mask pixels decoded, all together, summed from the frames' PNG headers
    before any image is decoded; ``max_objects`` the graph's objects. Either raises :class:`DumpTooLargeError`.
    ``check_classes`` is given the object count per class (as labelled) before any image is decoded, and may
    raise to refuse the folder.
    """
    root = Path(directory).resolve()
    if not root.is_dir():
        raise InvalidSessionError(f"{root}: not a directory")
    graph_path = graph_file(root)
    if graph_path is None:
        raise InvalidSessionError(f"{root}: missing {' or '.join(GRAPH_FILES)} (not a REACT folder?)")
    resolve_inside(root, str(graph_path.relative_to(root)), str(root))  # a symlinked graph must stay inside too
    map_views_source = str(root / MAP_VIEWS_FILE)
    map_views = _read_json(root, MAP_VIEWS_FILE)
    instance_source = str(root / INSTANCE_VIEWS_FILE)
    entries = _read_json(root, INSTANCE_VIEWS_FILE)
    if max_objects is not None and isinstance(entries, list) and len(entries) > max_objects:
        raise DumpTooLargeError(
            f"{INSTANCE_VIEWS_FILE}: {len(entries)} objects, more than the limit of {max_objects}", limit="objects"
        )
    if max_pixels is not None and (pixels := folder_pixels(root, map_views, entries)) > max_pixels:
        raise DumpTooLargeError(
            f"frames and masks hold {pixels} pixels, more than the limit of {max_pixels}", limit="pixels"
        )
    if not isinstance(entries, list):
        raise InvalidSessionError(f"{instance_source}: expected a list of instances")
    by_node, by_class = _class_names(entries, instance_source)
    _check_paths(root, map_views, map_views_source, entries, instance_source)
    graph = read_spark_dsg(graph_path)
    if max_objects is not None and len(graph.objects) > max_objects:
        raise DumpTooLargeError(
            f"{graph_path.name}: {len(graph.objects)} objects, more than the limit of {max_objects}", limit="objects"
        )
    unlabelled = tuple(_labelled(obj, by_node.get(obj.symbol), by_class, ()) for obj in graph.objects)
    if check_classes is not None:
        check_classes(Counter(obj.semantic_label for obj in unlabelled))
    # Only now are images decoded: every size and count above was checked without them.
    frames = read_map_views(root, map_views, map_views_source, strict=False)
    views = read_instance_views(root, entries, instance_source, frames)
    unknown = set(views) - {obj.symbol for obj in graph.objects}
    if unknown:
        raise InvalidSessionError(f"{instance_source}: views of nodes not in the graph {graph_path}: {sorted(unknown)}")
    objects = tuple(dataclasses.replace(obj, views=views.get(obj.symbol, ())) for obj in unlabelled)
    try:
        session = dataclasses.replace(
            graph,
            map_name=map_name or root.parent.name or root.name,
            robot=robot or DEFAULT_ROBOT,
            session_id=session_id or root.name,
            started_at=started_at or datetime.fromtimestamp(graph_path.stat().st_mtime, tz=UTC),
            frames=frames,
            objects=objects,
        )
    except InvalidSessionError as exc:
        raise InvalidSessionError(f"{root}: {exc}") from exc
    logger.info(
        "read REACT folder %s: %d frames, %d objects, %d views", root, len(frames), len(objects), session.view_count
    )
    return session


def _check_paths(
    root: Path, map_views: object, map_views_source: str, entries: list[Any], instance_source: str
) -> None:
    """Every frame and mask path stays inside the folder: refused before the graph or any image is read."""
    for index, entry in enumerate(map_views if isinstance(map_views, list) else ()):
        if isinstance(entry, dict):
            resolve_inside(root, entry.get("file"), f"{map_views_source}: [{index}].file")
    for index, entry in enumerate(entries):
        masks = entry.get("masks") if isinstance(entry, dict) else None
        for mask_index, mask in enumerate(masks if isinstance(masks, list) else ()):
            if isinstance(mask, dict):
                resolve_inside(root, mask.get("file"), f"{instance_source}: [{index}].masks[{mask_index}].file")

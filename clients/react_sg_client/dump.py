"""Session dumps on disk, in the directory layout the paper's reference code reads.

::

    DIR/
      session.json                        map, robot, session id, start time, covered region, format version
      backend/dsg.json                    Spark-DSG graph JSON (objects, places, rooms, buildings, edges)
      map_views/map_views.json            [{map_view_id, file, stamp, world_T_camera, intrinsics}]
      map_views/000000.png ...            frames, lossless PNG
      instance_views/instance_views.json  [{node_id, symbol, class_id, name, masks: [{map_view_id, file}]}]
      instance_views/masks/*.png          one 8-bit PNG per view (0 background, 255 object)

Every ``file`` is a POSIX path relative to DIR (the reference code stored absolute paths; relative ones keep
a dump movable). The reader refuses absolute paths and paths that leave DIR, symlinks included, and names
the file and field of anything malformed. Writing then reading gives back an equal session
(:func:`react_sg_client.session.session_differences` is empty): PNG is lossless and JSON floats round-trip.
"""

from __future__ import annotations

import io
import json
import logging
from collections import Counter
from collections.abc import Callable, Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from react_sg_client.errors import DumpTooLargeError, InvalidSessionError
from react_sg_client.layout import (
    GRAPH_FILE,
    INSTANCE_VIEWS_FILE,
    MAP_VIEWS_FILE,
    expect_field,
    read_instance_views,
    read_map_views,
    resolve_inside,
)
from react_sg_client.session import (
    CoveredRegion,
    SessionData,
    decode_symbol,
    encode_symbol,
)
from react_sg_client.spark_dsg import label_ids, object_classes, session_from_spark_dsg, session_to_spark_dsg

logger = logging.getLogger(__name__)

DUMP_FORMAT = "react-sg-session-dump"
SCHEMA_VERSION = 1
SESSION_FILE = "session.json"


def _png_bytes(image: Image.Image) -> bytes:
    buffer = io.BytesIO()
    # compress_level 1: frames are small and dumps are written often in tests; size barely changes.
    image.save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, allow_nan=False), encoding="utf-8")


def write_dump(session: SessionData, directory: str | Path) -> Path:
    """Write ``session`` as a dump into ``directory`` (created if needed; files of the layout are replaced).

    Returns the directory.
    """
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    _write_json(
        root / SESSION_FILE,
        {
            "format": DUMP_FORMAT,
            "schema_version": SCHEMA_VERSION,
            "map_name": session.map_name,
            "robot": session.robot,
            "session_id": session.session_id,
            "started_at": session.started_at.isoformat(),
            "covered_region": None if session.covered_region is None else session.covered_region.polygon.tolist(),
        },
    )
    _write_json(root / GRAPH_FILE, session_to_spark_dsg(session))
    map_views = []
    (root / "map_views").mkdir(parents=True, exist_ok=True)
    for frame in session.frames:
        rel = f"map_views/{frame.id:06d}.png"
        (root / rel).write_bytes(_png_bytes(Image.fromarray(frame.rgb, mode="RGB")))
        k, pose = frame.intrinsics, frame.world_T_camera
        map_views.append(
            {
                "map_view_id": frame.id,
                "file": rel,
                "stamp": None if frame.stamp is None else float(frame.stamp),
                "world_T_camera": None if pose is None else pose.tolist(),
                "intrinsics": None
                if k is None
                else {"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
            }
        )
    _write_json(root / MAP_VIEWS_FILE, map_views)
    ids = label_ids(session)
    instance_views = []
    (root / "instance_views" / "masks").mkdir(parents=True, exist_ok=True)
    for obj in session.objects:
        node_id = encode_symbol(obj.symbol)
        masks = []
        for view in obj.views:
            rel = f"instance_views/masks/{node_id}_{view.frame_id:06d}.png"
            pixels = view.mask.astype(np.uint8) * np.uint8(255)
            (root / rel).write_bytes(_png_bytes(Image.fromarray(pixels, mode="L")))
            masks.append({"map_view_id": view.frame_id, "file": rel})
        instance_views.append(
            {
                "node_id": node_id,
                "symbol": obj.symbol,
                "class_id": ids[obj.semantic_label],
                "name": obj.semantic_label,
                "masks": masks,
            }
        )
    _write_json(root / INSTANCE_VIEWS_FILE, instance_views)
    logger.info(
        "wrote dump of %s/%s to %s (%d frames, %d views)",
        session.map_name,
        session.session_id,
        root,
        len(session.frames),
        session.view_count,
    )
    return root


def _read_json(root: Path, rel: str) -> Any:
    path = resolve_inside(root, rel, f"{root}")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InvalidSessionError(f"{root}: missing {rel} (not a session dump?)") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        # RecursionError: JSON nested deeper than Python's parser goes.
        raise InvalidSessionError(f"{root / rel}: cannot read JSON: {exc}"[:500]) from exc


def _pixel_count(map_views: Any, instance_views: Any) -> int:
    """Pixels the frames and masks of a dump decode to, from its JSON alone (entries it cannot size count 0).

    Every mask has its frame's size (the reader checks it before decoding), so the JSON says it all.
    """
    sizes: dict[int, int] = {}
    for entry in map_views if isinstance(map_views, list) else ():
        k = entry.get("intrinsics") if isinstance(entry, dict) else None
        if isinstance(k, dict) and all(isinstance(k.get(n), int) and k[n] > 0 for n in ("width", "height")):
            sizes[entry.get("map_view_id")] = k["width"] * k["height"]
    total = sum(sizes.values())
    for entry in instance_views if isinstance(instance_views, list) else ():
        masks = entry.get("masks") if isinstance(entry, dict) else None
        for mask in masks if isinstance(masks, list) else ():
            if isinstance(mask, dict):
                frame = mask.get("map_view_id")
                total += sizes.get(frame, 0) if isinstance(frame, int) else 0
    return total


def read_dump(
    directory: str | Path,
    *,
    max_pixels: int | None = None,
    max_objects: int | None = None,
    check_classes: Callable[[Mapping[str, int]], None] | None = None,
) -> SessionData:
    """Read a dump written by :func:`write_dump` (or laid out the same way) as a session.

    ``max_pixels`` bounds the frame and mask pixels decoded, all together, checked from the JSON before any
    image is opened; ``max_objects`` the session's objects. Either raises :class:`DumpTooLargeError`.
    ``check_classes`` is given the graph's object count per class before any node is built or image decoded,
    and may raise to refuse the dump.
    """
    root = Path(directory).resolve()
    if not root.is_dir():
        raise InvalidSessionError(f"{root}: not a directory")
    meta = _read_json(root, SESSION_FILE)
    source = str(root / SESSION_FILE)
    if not isinstance(meta, dict):
        raise InvalidSessionError(f"{source}: expected an object")
    if meta.get("format") != DUMP_FORMAT or meta.get("schema_version") != SCHEMA_VERSION:
        raise InvalidSessionError(
            f"{source}: format/schema_version: expected {DUMP_FORMAT!r} v{SCHEMA_VERSION}, "
            f"got {meta.get('format')!r} v{meta.get('schema_version')!r}"
        )
    try:
        started_at = datetime.fromisoformat(expect_field(meta, "started_at", str, source))
    except ValueError as exc:
        raise InvalidSessionError(f"{source}: started_at: {exc}") from exc
    region = meta.get("covered_region")
    try:
        covered = None if region is None else CoveredRegion(np.asarray(region, dtype=np.float64))
    except (TypeError, ValueError, OverflowError) as exc:
        if isinstance(exc, InvalidSessionError):
            raise
        raise InvalidSessionError(f"{source}: covered_region: {exc}") from exc
    map_views = _read_json(root, MAP_VIEWS_FILE)
    instance_views = _read_json(root, INSTANCE_VIEWS_FILE)
    if max_objects is not None and isinstance(instance_views, list) and len(instance_views) > max_objects:
        raise DumpTooLargeError(
            f"{INSTANCE_VIEWS_FILE}: {len(instance_views)} objects, more than the limit of {max_objects}",
            limit="objects",
        )
    if max_pixels is not None and (pixels := _pixel_count(map_views, instance_views)) > max_pixels:
        raise DumpTooLargeError(
            f"frames and masks hold {pixels} pixels, more than the limit of {max_pixels}", limit="pixels"
        )
    if check_classes is not None:
        # The graph is most of a large dump's JSON (19 MB for 20,000 objects, seconds to parse): the classes
        # instance_views.json names (each checked against the graph below) are a lower bound of its counts.
        check_classes(_claimed_classes(instance_views))
    graph = _read_json(root, GRAPH_FILE)
    classes = object_classes(graph) if isinstance(graph, dict) else {}
    if max_objects is not None and (count := sum(classes.values())) > max_objects:
        raise DumpTooLargeError(f"{GRAPH_FILE}: {count} objects, more than the limit of {max_objects}", limit="objects")
    if check_classes is not None:
        check_classes(classes)
    frames = read_map_views(root, map_views, str(root / MAP_VIEWS_FILE), strict=True)
    views = read_instance_views(root, instance_views, str(root / INSTANCE_VIEWS_FILE), frames)
    session = session_from_spark_dsg(
        graph,
        source=str(root / GRAPH_FILE),
        map_name=expect_field(meta, "map_name", str, source),
        robot=expect_field(meta, "robot", str, source),
        session_id=expect_field(meta, "session_id", str, source),
        started_at=started_at,
        frames=frames,
        views=views,
        covered_region=covered,
    )
    if max_objects is not None and len(session.objects) > max_objects:
        raise DumpTooLargeError(
            f"{GRAPH_FILE}: {len(session.objects)} objects, more than the limit of {max_objects}", limit="objects"
        )
    unknown = set(views) - {obj.symbol for obj in session.objects}
    if unknown:
        raise InvalidSessionError(f"{root / INSTANCE_VIEWS_FILE}: views of nodes not in the graph: {sorted(unknown)}")
    labels = {obj.symbol: obj.semantic_label for obj in session.objects}
    for index, entry in enumerate(instance_views):  # read_instance_views checked each entry's node_id
        name, symbol = entry.get("name"), decode_symbol(entry["node_id"])
        if name is not None and name != labels[symbol]:
            raise InvalidSessionError(
                f"{root / INSTANCE_VIEWS_FILE}: [{index}].name: {name!r}, but the graph's node {symbol} is a "
                f"{labels[symbol]!r}"[:300]
            )
    return session


def _claimed_classes(instance_views: Any) -> Counter[str]:
    """Objects per class as ``instance_views.json`` names them (each node once)."""
    named: dict[Any, str] = {}
    for entry in instance_views if isinstance(instance_views, list) else ():
        if isinstance(entry, dict) and isinstance(entry.get("name"), str):
            named[entry.get("node_id")] = entry["name"]
    return Counter(named.values())

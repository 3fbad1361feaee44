"""The files of the reference session layout, shared by this project's dump and the REACT folder reader.

Both layouts keep frames in ``map_views/map_views.json`` (``[{map_view_id, file, ...}]``) and masks in
``instance_views/instance_views.json`` (``[{node_id, class_id, name, masks: [{file, map_view_id, ...}]}]``);
every ``file`` is a POSIX path relative to the folder. Paths are resolved safely (no absolute paths, nothing
that leaves the folder, symlinks included) and PNGs are size-checked before decoding. Errors name the file
and field.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
from PIL import Image

from react_sg_client.errors import InvalidSessionError, UnsafePathError
from react_sg_client.png import PNG_SIGNATURE, is_plain_rgb_png, max_kept_bytes
from react_sg_client.session import CameraIntrinsics, Frame, View, decode_symbol
from react_sg_client.storable import storable_text

GRAPH_FILE = "backend/dsg.json"
MAP_VIEWS_FILE = "map_views/map_views.json"
INSTANCE_VIEWS_FILE = "instance_views/instance_views.json"
#: Largest frame or mask a folder may hold (8192 × 8192): refused before decoding, so a small, highly compressed
#: PNG cannot make the reader allocate gigabytes.
MAX_IMAGE_PIXELS = 8192 * 8192


def resolve_inside(root: Path, rel: object, where: str) -> Path:
    """``rel`` resolved inside ``root``; raises :class:`UnsafePathError` when it is absolute or escapes."""
    if not isinstance(rel, str) or not rel:
        raise InvalidSessionError(f"{where}: expected a relative file path, got {rel!r}")
    try:
        storable_text(rel, where, max_length=4096)  # NUL or a lone surrogate would fail inside the OS call
    except InvalidSessionError as exc:
        raise InvalidSessionError(f"{exc} (not a valid file path)") from None
    posix = PurePosixPath(rel)
    if posix.is_absolute() or Path(rel).is_absolute() or "\\" in rel or ".." in posix.parts:
        raise UnsafePathError(f"{where}: path {rel!r} must be relative to the dump and stay inside it")
    resolved = (root / posix).resolve()
    if not resolved.is_relative_to(root):
        raise UnsafePathError(f"{where}: path {rel!r} resolves to {resolved}, outside the dump {root}")
    return resolved


def read_png(path: Path, mode: str, where: str, size: tuple[int, int] | None = None) -> np.ndarray[Any, Any]:
    """The PNG's pixels in ``mode``; with ``size`` (width, height) the image must have it, checked before decoding."""
    try:
        with Image.open(path) as image:
            if image.format != "PNG":
                raise InvalidSessionError(f"{where}: {path.name} is {image.format}, expected PNG")
            if size is not None and image.size != size:
                raise InvalidSessionError(
                    f"{where}: {path.name} is {image.size[0]}×{image.size[1]}, expected {size[0]}×{size[1]}"
                )
            if image.size[0] * image.size[1] > MAX_IMAGE_PIXELS:
                raise InvalidSessionError(f"{where}: {path.name} has more than {MAX_IMAGE_PIXELS} pixels")
            return np.asarray(image.convert(mode))
    except FileNotFoundError as exc:
        raise InvalidSessionError(f"{where}: file {path} does not exist") from exc
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as exc:
        # PIL reports corrupt data with any of these (SyntaxError: a broken PNG chunk).
        if isinstance(exc, InvalidSessionError):
            raise
        raise InvalidSessionError(f"{where}: cannot read image {path}: {exc}") from exc


def kept_png(path: Path, rgb: np.ndarray[Any, Any]) -> bytes | None:
    """The bytes of the PNG file ``rgb`` (H, W, 3) was just decoded from, when a store may keep them as they are
    (:func:`react_sg_client.png.is_plain_rgb_png`); None: it encodes the pixels again."""
    height, width = rgb.shape[:2]
    try:
        if path.stat().st_size > max_kept_bytes(width, height):
            return None  # not read: it would be refused
        data = path.read_bytes()
    except OSError:
        return None
    return data if is_plain_rgb_png(data, width, height) else None


def png_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk, its first 24 bytes, nothing decoded; None: not a readable PNG."""
    try:
        with path.open("rb") as file:
            head = file.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def folder_pixels(root: Path, map_views: object, instance_views: object) -> int:
    """Pixels the frames and masks of a folder decode to, from the frames' PNG headers alone.

    Every mask has its frame's size (:func:`read_instance_views` checks it before decoding), so each mask counts
    its frame's pixels. Entries that cannot be sized count 0: the readers refuse them with their own message.
    """
    sizes: dict[int, int] = {}
    for index, entry in enumerate(map_views if isinstance(map_views, list) else ()):
        if not isinstance(entry, dict) or not isinstance(entry.get("map_view_id"), int):
            continue
        try:
            path = resolve_inside(root, entry.get("file"), f"map_views[{index}].file")
        except InvalidSessionError:
            continue
        if (size := png_size(path)) is not None:
            sizes[entry["map_view_id"]] = size[0] * size[1]
    total = sum(sizes.values())
    for entry in instance_views if isinstance(instance_views, list) else ():
        masks = entry.get("masks") if isinstance(entry, dict) else None
        for mask in masks if isinstance(masks, list) else ():
            frame = mask.get("map_view_id") if isinstance(mask, dict) else None
            total += sizes.get(frame, 0) if isinstance(frame, int) else 0
    return total


def expect_field(entry: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    """``entry[key]`` when it is a ``kind`` (never a bool), else an error naming ``where.key``."""
    value = entry.get(key)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise InvalidSessionError(f"{where}.{key}: expected {kind}, got {value!r}"[:300])
    return value


def _optional(entry: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str, strict: bool) -> Any:
    """``entry[key]``, None when null; ``strict``: the key must be there (null still means unknown)."""
    if key not in entry and strict:
        raise InvalidSessionError(f"{where}.{key}: missing (write null when it is unknown)")
    if entry.get(key) is None:
        return None
    return expect_field(entry, key, kind, where)


def read_map_views(root: Path, entries: object, source: str, *, strict: bool) -> tuple[Frame, ...]:
    """The frames of a parsed ``map_views.json`` (``source`` names it in errors).

    ``intrinsics``, ``world_T_camera`` and ``stamp`` are optional (None: unknown); with ``strict`` (the dump)
    each key must be present, null when unknown.
    """
    if not isinstance(entries, list):
        raise InvalidSessionError(f"{source}: expected a list of map views")
    frames = []
    for index, entry in enumerate(entries):
        where = f"{source}: [{index}]"
        if not isinstance(entry, dict):
            raise InvalidSessionError(f"{where}: expected an object, got {entry!r}"[:300])
        raw_k = _optional(entry, "intrinsics", dict, where, strict)
        try:
            intrinsics = None if raw_k is None else CameraIntrinsics(**raw_k)
            frame_id = expect_field(entry, "map_view_id", int, where)
            path = resolve_inside(root, entry.get("file"), f"{where}.file")
            size = None if intrinsics is None else (intrinsics.width, intrinsics.height)
            rgb = read_png(path, "RGB", f"{where}.file", size).astype(np.uint8, copy=False)
            pose = _optional(entry, "world_T_camera", list, where, strict)
            frames.append(
                Frame(
                    id=frame_id,
                    rgb=rgb,
                    world_T_camera=None if pose is None else np.asarray(pose, dtype=np.float64),
                    intrinsics=intrinsics,
                    stamp=_optional(entry, "stamp", (int, float), where, strict),
                    # Pillow decoded this file to these pixels: a store keeps the file, not an encode of them.
                    png=kept_png(path, rgb),
                )
            )
        except (TypeError, ValueError, OverflowError) as exc:  # OverflowError: an int beyond float64
            if isinstance(exc, UnsafePathError):
                raise
            raise InvalidSessionError(f"{where}: {exc}") from exc
    return tuple(frames)


def read_instance_views(
    root: Path, entries: object, source: str, frames: tuple[Frame, ...]
) -> dict[str, tuple[View, ...]]:
    """Symbol → views of a parsed ``instance_views.json``; masks are 8-bit PNGs (nonzero: the object)."""
    if not isinstance(entries, list):
        raise InvalidSessionError(f"{source}: expected a list of instances")
    shapes = {frame.id: frame.rgb.shape[:2] for frame in frames}
    views: dict[str, tuple[View, ...]] = {}
    for index, entry in enumerate(entries):
        where = f"{source}: [{index}]"
        if not isinstance(entry, dict):
            raise InvalidSessionError(f"{where}: expected an object, got {entry!r}"[:300])
        try:
            symbol = decode_symbol(expect_field(entry, "node_id", int, where))
        except InvalidSessionError as exc:
            raise InvalidSessionError(f"{where}.node_id: {exc}") from exc
        if symbol in views:
            raise InvalidSessionError(f"{where}.node_id: node {symbol} is listed twice")
        node_views = []
        for mask_index, mask_entry in enumerate(expect_field(entry, "masks", list, where)):
            mwhere = f"{where}.masks[{mask_index}]"
            if not isinstance(mask_entry, dict):
                raise InvalidSessionError(f"{mwhere}: expected an object, got {mask_entry!r}"[:300])
            frame_id = expect_field(mask_entry, "map_view_id", int, mwhere)
            if frame_id not in shapes:
                raise InvalidSessionError(f"{mwhere}.map_view_id: no map view {frame_id}")
            height, width = shapes[frame_id]
            path = resolve_inside(root, mask_entry.get("file"), f"{mwhere}.file")
            mask = read_png(path, "L", f"{mwhere}.file", (width, height)) > 0
            node_views.append(View(frame_id=frame_id, mask=mask))
        views[symbol] = tuple(node_views)
    return views

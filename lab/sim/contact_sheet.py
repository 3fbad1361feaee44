"""A contact sheet PNG of simulated sessions: a row of frames per session, then masked object crops.

Meant for the README and for eyeballing a scene: are the objects where they should be, do identical chairs
look identical and distinct ones distinct, do masks sit on their objects.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from react_sg_client.session import ObjectNode, SessionData, UInt8Array, View

logger = logging.getLogger(__name__)


def crop_view(session: SessionData, view: View, margin: int = 6) -> UInt8Array:
    """The view's pixels with the background greyed out, cropped to the mask plus ``margin``; (h, w, 3)."""
    rgb = session.frame(view.frame_id).rgb
    row0, col0, row1, col1 = view.box()
    row0, col0 = max(row0 - margin, 0), max(col0 - margin, 0)
    row1, col1 = min(row1 + margin + 1, rgb.shape[0]), min(col1 + margin + 1, rgb.shape[1])
    out = np.where(view.mask[..., None], rgb, np.uint8(40))
    return np.ascontiguousarray(out[row0:row1, col0:col1])


def _largest_view(obj: ObjectNode) -> View:
    return max(obj.views, key=lambda v: v.pixel_count)


def make_contact_sheet(
    sessions: Sequence[SessionData],
    path: str | Path,
    *,
    frames_per_session: int = 4,
    crops_per_row: int = 8,
    crop_size: int = 96,
    max_crops: int = 24,
) -> Path:
    """Write the contact sheet of ``sessions`` to ``path`` (PNG) and return the path.

    Frames are spread evenly over each walk; crops show each object's largest view, labelled with its
    symbol and class (first session's objects first).
    """
    if not sessions or not sessions[0].frames:
        raise ValueError("contact sheet: need at least one session with frames")
    height, width = sessions[0].frames[0].rgb.shape[:2]
    rows: list[Image.Image] = []
    for session in sessions:
        picks = np.linspace(0, len(session.frames) - 1, frames_per_session).round().astype(int)
        strip = Image.new("RGB", (width * frames_per_session, height + 16), "white")
        draw = ImageDraw.Draw(strip)
        draw.text(
            (4, 2),
            f"{session.map_name} / {session.session_id}: {len(session.frames)} frames, "
            f"{len(session.objects)} objects, {session.view_count} views",
            fill="black",
        )
        for slot, index in enumerate(picks.tolist()):
            strip.paste(Image.fromarray(session.frames[index].rgb), (slot * width, 16))
        rows.append(strip)
    crops = [(session, obj) for session in sessions for obj in session.objects if obj.views][:max_crops]
    grid_rows = -(-len(crops) // crops_per_row)
    cell = crop_size + 14
    grid = Image.new("RGB", (max(crops_per_row * crop_size, width * frames_per_session), grid_rows * cell), "white")
    draw = ImageDraw.Draw(grid)
    for slot, (session, obj) in enumerate(crops):
        crop = Image.fromarray(crop_view(session, _largest_view(obj)))
        crop.thumbnail((crop_size, crop_size))
        x, y = (slot % crops_per_row) * crop_size, (slot // crops_per_row) * cell
        grid.paste(crop, (x + (crop_size - crop.width) // 2, y + (crop_size - crop.height) // 2))
        draw.text(
            (x + 2, y + crop_size), f"{session.session_id[-1]}:{obj.symbol} {obj.semantic_label}"[:17], fill="black"
        )
    rows.append(grid)
    sheet = Image.new("RGB", (max(r.width for r in rows), sum(r.height for r in rows)), "white")
    offset = 0
    for row in rows:
        sheet.paste(row, (0, offset))
        offset += row.height
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)
    logger.info("contact sheet written to %s", path)
    return path

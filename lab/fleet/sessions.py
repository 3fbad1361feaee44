"""Tiny hand-built sessions and their upload tarballs: the one tarball helper of the tests and the benchmarks."""

from __future__ import annotations

import io
import tarfile
import tempfile
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from react_sg_client.dump import write_dump
from react_sg_client.session import CameraIntrinsics, Frame, ObjectNode, SessionData, View

WIDTH, HEIGHT = 32, 24
LABELS = ("chair", "table", "lamp")


def tiny_session(
    map_name: str,
    robot: str,
    session_id: str,
    *,
    objects: int = 4,
    seed: int = 0,
    with_images: bool = False,
    frames: int = 1,
) -> SessionData:
    """A session of ``objects`` nodes of three classes, moved a little by ``seed``.

    With images: ``frames`` 32×24 frames, object i seen in frame i % ``frames``. The pixels depend on the frame
    number only, not on ``seed``, so every session sees the same-looking objects and matches them by appearance.
    """
    rng = np.random.default_rng(seed)
    shown: tuple[Frame, ...] = ()
    if with_images:
        intrinsics = CameraIntrinsics(width=WIDTH, height=HEIGHT, fx=20.0, fy=20.0, cx=16.0, cy=12.0)
        shown = tuple(
            Frame(
                id=index,
                rgb=np.random.default_rng(1000 + index).integers(0, 255, size=(HEIGHT, WIDTH, 3), dtype=np.uint8),
                world_T_camera=np.eye(4),
                intrinsics=intrinsics,
                stamp=float(index),
            )
            for index in range(frames)
        )
    nodes = []
    for index in range(objects):
        views: tuple[View, ...] = ()
        if with_images:
            mask = np.zeros((HEIGHT, WIDTH), dtype=bool)
            mask[2 + index % 4 : 8 + index % 4, 3 * index % 24 : 3 * index % 24 + 6] = True
            views = (View(frame_id=index % frames, mask=mask),)
        position = np.array([2.0 * index, 1.0, 0.0]) + rng.normal(scale=0.05, size=3)
        nodes.append(ObjectNode(symbol=f"O({index})", semantic_label=LABELS[index % 3], position=position, views=views))
    start = datetime(2025, 1, 1, tzinfo=UTC) + timedelta(hours=seed)
    return SessionData(
        map_name=map_name, robot=robot, session_id=session_id, started_at=start, frames=shown, objects=tuple(nodes)
    )


def tar_folder(folder: Path, *, arcname: str | None = None, gzip: bool = True) -> bytes:
    """The (gzipped) tar of ``folder``, its members under ``arcname`` (default: the folder's name)."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz" if gzip else "w") as tar:
        tar.add(folder, arcname=folder.name if arcname is None else arcname)
    return buffer.getvalue()


def tarball(session: SessionData, *, gzip: bool = True) -> bytes:
    """The session as the (gzipped) tar of a dump directory that a robot uploads."""
    with tempfile.TemporaryDirectory(prefix="react-tar-") as scratch:
        return tar_folder(write_dump(session, Path(scratch) / session.session_id), gzip=gzip)

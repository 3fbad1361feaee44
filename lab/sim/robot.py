"""The simulated robot: walk the scene's path, render RGB and instance masks at each stop, build a session.

The world is rebuilt for each session in a private pybullet client (``p.DIRECT``) and rendered with the CPU
renderer (``ER_TINY_RENDERER``), which is deterministic: the same spec and settings give the same pixels.
Each object is one pybullet body for its plain parts plus one body per textured part (pybullet textures a
whole body), and the segmentation buffer's body ids map back to objects. Object positions and boxes come
from the simulated geometry (the Flat setting of the paper: ground-truth segmentation and poses); each box
carries the object's own sides too (``oriented_size``), as a mapper that fits oriented boxes measures them.

Nodes are numbered like Hydra does, in order of first sighting (``O(0)``, ``O(1)``, ...); an object the robot
never sees well enough (no mask of ``min_mask_pixels``) is not in the session, as on a real robot. The places
layer is a grid of free floor points with 4-neighbour edges, one room and one building node above it.
"""

from __future__ import annotations

import itertools
import logging
import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np

from lab.sim.library import ObjectType, object_type, texture_file
from lab.sim.scenes import Placement, Room, SceneSpec
from matcher import CoveredRegion as MatcherRegion
from react_sg_client.session import (
    LAYER_BUILDINGS,
    LAYER_PLACES,
    LAYER_ROOMS,
    BoundingBox,
    CameraIntrinsics,
    CoveredRegion,
    Edge,
    FloatArray,
    Frame,
    ObjectNode,
    SceneNode,
    SessionData,
    View,
)

logger = logging.getLogger(__name__)

SESSION_EPOCH = datetime(2025, 3, 3, 9, 0, tzinfo=UTC)


@dataclass(frozen=True)
class CameraSettings:
    """The robot's RGB camera: image size, vertical field of view, mounting height and downward pitch."""

    width: int = 320
    height: int = 240
    vertical_fov_deg: float = 55.0
    mount_height: float = 1.3
    pitch_deg: float = -14.0
    near: float = 0.1
    far: float = 40.0

    def intrinsics(self) -> CameraIntrinsics:
        """Pinhole intrinsics of the rendered images (square pixels, OpenCV pixel-centre convention)."""
        fy = (self.height / 2.0) / math.tan(math.radians(self.vertical_fov_deg) / 2.0)
        return CameraIntrinsics(self.width, self.height, fy, fy, (self.width - 1) / 2.0, (self.height - 1) / 2.0)


@dataclass(frozen=True)
class RobotSettings:
    """How the robot walks and what it keeps: a stop every ``stop_spacing`` m, one frame per heading."""

    camera: CameraSettings = field(default_factory=CameraSettings)
    stop_spacing: float = 1.0
    headings_deg: tuple[float, ...] = (-50.0, 0.0, 50.0)
    min_mask_pixels: int = 80
    max_views_per_object: int = 15
    place_spacing: float = 1.0
    robot: str = "sim_robot"


@dataclass(frozen=True)
class RenderedSession:
    """A rendered session and its instance-level truth: node symbol → physical instance key."""

    session: SessionData
    identities: dict[str, str]
    unseen: tuple[str, ...]
    #: Instances outside a partial session's region: present, but the robot did not map them.
    outside: tuple[str, ...] = ()


def _stops(path: Sequence[tuple[float, float]], spacing: float, closed: bool = True) -> list[tuple[float, float]]:
    """Points every ``spacing`` metres along the polyline ``path`` (closed: back to its first point)."""
    ring = [*path, path[0]] if closed else list(path)
    out: list[tuple[float, float]] = []
    carry = 0.0
    for (x0, y0), (x1, y1) in itertools.pairwise(ring):
        length = math.hypot(x1 - x0, y1 - y0)
        t = carry
        while t < length:
            out.append((x0 + (x1 - x0) * t / length, y0 + (y1 - y0) * t / length))
            t += spacing
        carry = t - length
    if not closed and path:
        out.append(path[-1])
    return out


def camera_pose(eye: FloatArray, yaw: float, pitch: float) -> FloatArray:
    """world_T_camera (4, 4), OpenCV axes, for a camera at ``eye`` (3,) looking along yaw/pitch (radians)."""
    forward = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, eye
    return pose


class _World:
    """A pybullet client holding one room and one session's objects."""

    def __init__(self, room: Room, placements: Sequence[Placement], texture_dir: Path) -> None:
        import pybullet as p  # lazy: react_sg_client must import without pybullet installed

        self.p = p
        self.cid = p.connect(p.DIRECT)
        self.texture_dir = texture_dir
        self.textures: dict[str, int] = {}
        self.body_to_object: dict[int, int] = {}
        self._room(room)
        for index, placement in enumerate(placements):
            for body in self._object(placement):
                self.body_to_object[body] = index

    def close(self) -> None:
        self.p.disconnect(physicsClientId=self.cid)

    def _texture(self, key: str) -> int:
        if key not in self.textures:
            path = texture_file(key, self.texture_dir)
            self.textures[key] = self.p.loadTexture(str(path), physicsClientId=self.cid)
        return self.textures[key]

    def _box_body(self, half: Sequence[float], position: Sequence[float], rgba: Sequence[float]) -> int:
        shape = self.p.createVisualShape(self.p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=self.cid)
        return int(self.p.createMultiBody(0, -1, shape, basePosition=position, physicsClientId=self.cid))

    def _room(self, room: Room) -> None:
        w, d, h, t = room.width, room.depth, room.wall_height, 0.05
        self._box_body([w / 2 + t, d / 2 + t, t], [w / 2, d / 2, -t], room.floor_rgba)
        self._box_body([w / 2 + t, d / 2 + t, t], [w / 2, d / 2, h + t], (0.93, 0.93, 0.92, 1.0))
        self._box_body([w / 2 + t, t, h / 2], [w / 2, -t, h / 2], room.wall_rgba)
        self._box_body([w / 2 + t, t, h / 2], [w / 2, d + t, h / 2], room.wall_rgba)
        self._box_body([t, d / 2 + t, h / 2], [-t, d / 2, h / 2], room.wall_rgba)
        self._box_body([t, d / 2 + t, h / 2], [w + t, d / 2, h / 2], room.wall_rgba)

    def _object(self, placement: Placement) -> list[int]:
        p, kind = self.p, object_type(placement.type_name)
        orientation = p.getQuaternionFromEuler([0.0, 0.0, placement.yaw])
        position = [placement.x, placement.y, placement.z]
        plain = [part for part in kind.parts if part.texture is None]
        bodies = []
        if plain:
            shape = p.createVisualShapeArray(
                shapeTypes=[p.GEOM_BOX if q.shape == "box" else p.GEOM_CYLINDER for q in plain],
                halfExtents=[[s / 2 for s in q.size] for q in plain],
                radii=[q.size[0] / 2 for q in plain],
                lengths=[q.size[2] for q in plain],
                rgbaColors=[list(q.rgba) for q in plain],
                visualFramePositions=[list(q.position) for q in plain],
                visualFrameOrientations=[p.getQuaternionFromEuler(q.rpy) for q in plain],
                physicsClientId=self.cid,
            )
            bodies.append(p.createMultiBody(0, -1, shape, position, orientation, physicsClientId=self.cid))
        for part in kind.parts:
            if part.texture is None:
                continue
            geometry: dict[str, Any] = (
                {"shapeType": p.GEOM_BOX, "halfExtents": [s / 2 for s in part.size]}
                if part.shape == "box"
                else {"shapeType": p.GEOM_CYLINDER, "radius": part.size[0] / 2, "length": part.size[2]}
            )
            shape = p.createVisualShape(
                **geometry,
                rgbaColor=list(part.rgba),
                visualFramePosition=list(part.position),
                visualFrameOrientation=p.getQuaternionFromEuler(part.rpy),
                physicsClientId=self.cid,
            )
            body = p.createMultiBody(0, -1, shape, position, orientation, physicsClientId=self.cid)
            p.changeVisualShape(body, -1, textureUniqueId=self._texture(part.texture), physicsClientId=self.cid)
            bodies.append(body)
        return [int(b) for b in bodies]

    def render(self, pose: FloatArray, camera: CameraSettings) -> tuple[np.ndarray[Any, Any], ...]:
        """RGB (H, W, 3) uint8, object index per pixel (H, W) int (-1 none) and metric depth (H, W)."""
        p = self.p
        eye, forward, down = pose[:3, 3], pose[:3, 2], pose[:3, 1]
        view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), (-down).tolist(), physicsClientId=self.cid)
        proj = p.computeProjectionMatrixFOV(
            camera.vertical_fov_deg, camera.width / camera.height, camera.near, camera.far, physicsClientId=self.cid
        )
        _, _, rgba, depth, seg = p.getCameraImage(
            camera.width,
            camera.height,
            view,
            proj,
            renderer=p.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=[0.4, -0.6, 1.0],
            lightAmbientCoeff=0.6,
            lightDiffuseCoeff=0.45,
            lightSpecularCoeff=0.02,
            physicsClientId=self.cid,
        )
        shape = (camera.height, camera.width)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[:, :, :3].copy()
        seg_ids = np.asarray(seg, dtype=np.int64).reshape(shape)
        lut = np.full(max(self.body_to_object, default=0) + 2, -1, dtype=np.int64)
        for body, index in self.body_to_object.items():
            lut[body + 1] = index
        objects = np.where(seg_ids >= 0, lut[np.clip(seg_ids + 1, 0, lut.size - 1)], -1)
        buffer = np.asarray(depth, dtype=np.float64).reshape(shape)
        metric = camera.far * camera.near / (camera.far - (camera.far - camera.near) * buffer)
        return rgb, objects, metric


def _convex_hull(points: FloatArray) -> FloatArray:
    """Convex hull (K, 2) of points (N, 2), counter-clockwise (Andrew's monotone chain)."""
    pts = sorted({(round(float(x), 3), round(float(y), 3)) for x, y in points})
    if len(pts) < 3:
        return np.asarray(pts, dtype=np.float64)

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    upper: list[tuple[float, float]] = []
    for point in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], point) <= 0:
            lower.pop()
        lower.append(point)
    for point in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], point) <= 0:
            upper.pop()
        upper.append(point)
    return np.asarray(lower[:-1] + upper[:-1], dtype=np.float64)


def _floor_points(depth: FloatArray, pose: FloatArray, intrinsics: CameraIntrinsics, stride: int = 8) -> FloatArray:
    """World points (N, 3) seen in a depth image, sampled every ``stride`` pixels."""
    rows, cols = np.mgrid[0 : depth.shape[0] : stride, 0 : depth.shape[1] : stride]
    z = depth[rows, cols].ravel()
    x = (cols.ravel() - intrinsics.cx) / intrinsics.fx * z
    y = (rows.ravel() - intrinsics.cy) / intrinsics.fy * z
    camera_points = np.stack([x, y, z, np.ones_like(z)], axis=1)
    return (camera_points @ pose.T)[:, :3]


def _upper_layers(
    room: Room, placements: Sequence[Placement], objects: Sequence[ObjectNode], spacing: float
) -> tuple[list[SceneNode], list[SceneNode], list[SceneNode], list[Edge]]:
    """Places on free floor (grid), one room, one building, and their edges (weights = distances)."""
    blocked = []
    for placement in placements:
        kind = object_type(placement.type_name)
        if kind.mount == "floor":
            low, high = kind.world_box(placement.x, placement.y, placement.z, placement.yaw)
            blocked.append((low[:2] - 0.15, high[:2] + 0.15))
    xs = np.arange(0.5, room.width - 0.49, spacing)
    ys = np.arange(0.5, room.depth - 0.49, spacing)
    grid: dict[tuple[int, int], SceneNode] = {}
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            if any(lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] for lo, hi in blocked):
                continue
            grid[(i, j)] = SceneNode(LAYER_PLACES, f"p({len(grid)})", "place", np.array([x, y, 0.6]))
    edges = []
    for (i, j), node in grid.items():
        for neighbour in ((i + 1, j), (i, j + 1)):
            if neighbour in grid:
                other = grid[neighbour]
                edges.append(Edge(node.symbol, other.symbol, float(np.linalg.norm(node.position - other.position))))
    room_node = SceneNode(LAYER_ROOMS, "R(0)", "room", np.array([room.width / 2, room.depth / 2, 1.5]))
    building = SceneNode(LAYER_BUILDINGS, "B(0)", "building", np.array([room.width / 2, room.depth / 2, 1.5]))
    places = list(grid.values())
    edges += [Edge(room_node.symbol, place.symbol, 1.0) for place in places]
    edges.append(Edge(building.symbol, room_node.symbol, 1.0))
    if places:
        place_xy = np.array([place.position[:2] for place in places])
        for obj in objects:
            nearest = int(np.argmin(np.linalg.norm(place_xy - obj.position[:2], axis=1)))
            distance = float(np.linalg.norm(places[nearest].position - obj.position))
            edges.append(Edge(places[nearest].symbol, obj.symbol, distance))
    return places, [room_node], [building], edges


def _pick_views(candidates: list[View], limit: int) -> tuple[View, ...]:
    """At most ``limit`` views spread evenly over the walk (keeps viewpoint diversity, bounds memory)."""
    if len(candidates) <= limit:
        return tuple(candidates)
    keep = np.linspace(0, len(candidates) - 1, limit).round().astype(int)
    return tuple(candidates[i] for i in keep)


def render_session(spec: SceneSpec, index: int, settings: RobotSettings | None = None) -> RenderedSession:
    """Walk ``spec``'s path in session ``index`` (0-based) and return what the robot recorded."""
    settings = settings or RobotSettings()
    placements = spec.sessions[index]
    camera = settings.camera
    intrinsics = camera.intrinsics()
    walk = spec.walk(index)
    centre = walk.look_at or (spec.room.width / 2, spec.room.depth / 2)
    region = None if walk.region is None else CoveredRegion(np.asarray(walk.region, dtype=np.float64))
    mapped = [True] * len(placements)
    if region is not None:
        centres = [sum(object_type(p.type_name).world_box(p.x, p.y, p.z, p.yaw)) / 2 for p in placements]
        in_region = MatcherRegion(polygons=(region.polygon,)).contains(np.array(centres).reshape(-1, 3))
        mapped = in_region.tolist()
    frames: list[Frame] = []
    candidates: dict[int, list[View]] = {}
    first_seen: list[int] = []
    seen_points = []
    with tempfile.TemporaryDirectory(prefix="react-sim-tex-") as texture_dir:
        world = _World(spec.room, placements, Path(texture_dir))
        try:
            for stop in _stops(walk.path, settings.stop_spacing, walk.closed):
                toward = math.atan2(centre[1] - stop[1], centre[0] - stop[0])
                for heading in settings.headings_deg:
                    pose = camera_pose(
                        np.array([stop[0], stop[1], camera.mount_height]),
                        toward + math.radians(heading),
                        math.radians(camera.pitch_deg),
                    )
                    rgb, object_ids, depth = world.render(pose, camera)
                    frame_id = len(frames)
                    frames.append(Frame(frame_id, rgb, pose, intrinsics, stamp=round(0.3 * frame_id, 6)))
                    seen_points.append(_floor_points(depth, pose, intrinsics))
                    present, counts = np.unique(object_ids[object_ids >= 0], return_counts=True)
                    for obj, count in zip(present.tolist(), counts.tolist(), strict=True):
                        if count < settings.min_mask_pixels or not mapped[obj]:
                            continue
                        if obj not in candidates:
                            candidates[obj] = []
                            first_seen.append(obj)
                        candidates[obj].append(View(frame_id, object_ids == obj))
        finally:
            world.close()
    objects: list[ObjectNode] = []
    identities: dict[str, str] = {}
    for number, obj in enumerate(first_seen):
        placement = placements[obj]
        kind: ObjectType = object_type(placement.type_name)
        low, high = kind.world_box(placement.x, placement.y, placement.z, placement.yaw)
        box = BoundingBox(low, high, oriented_size=kind.own_size())
        symbol = f"O({number})"
        views = _pick_views(candidates[obj], settings.max_views_per_object)
        objects.append(ObjectNode(symbol, kind.semantic_label, box.center, box, views))
        identities[symbol] = placement.instance
    unseen = tuple(p.instance for i, p in enumerate(placements) if i not in candidates and mapped[i])
    outside = tuple(p.instance for i, p in enumerate(placements) if not mapped[i])
    if unseen:
        logger.warning("%s session %d: the robot never saw %s", spec.name, index + 1, ", ".join(unseen))
    places, rooms, buildings, edges = _upper_layers(spec.room, placements, objects, settings.place_spacing)
    xy = np.vstack(seen_points)[:, :2]
    inside = (xy[:, 0] >= 0) & (xy[:, 0] <= spec.room.width) & (xy[:, 1] >= 0) & (xy[:, 1] <= spec.room.depth)
    session = SessionData(
        map_name=spec.name,
        robot=settings.robot,
        session_id=f"{spec.name}_{index + 1}",
        started_at=SESSION_EPOCH + timedelta(days=index),
        frames=tuple(frames),
        objects=tuple(objects),
        places=tuple(places),
        rooms=tuple(rooms),
        buildings=tuple(buildings),
        edges=tuple(edges),
        covered_region=region if region is not None else CoveredRegion(_convex_hull(xy[inside])),
    )
    logger.info(
        "%s session %d: %d frames, %d objects, %d views",
        spec.name,
        index + 1,
        len(frames),
        len(objects),
        session.view_count,
    )
    return RenderedSession(session, identities, unseen, outside)


def project(points: FloatArray, pose: FloatArray, intrinsics: CameraIntrinsics) -> FloatArray:
    """Pixel coordinates (N, 2) as (col, row) of world points (N, 3) in front of the camera; NaN behind it."""
    camera_points = (np.c_[points, np.ones(len(points))] @ np.linalg.inv(pose).T)[:, :3]
    z = camera_points[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        cols = intrinsics.fx * camera_points[:, 0] / z + intrinsics.cx
        rows = intrinsics.fy * camera_points[:, 1] / z + intrinsics.cy
    out = np.stack([cols, rows], axis=1)
    out[z <= 0] = np.nan
    return out


__all__ = ["CameraSettings", "RenderedSession", "RobotSettings", "camera_pose", "project", "render_session"]

"""The object library of the simulator: furniture types composed from boxes and cylinders, with textures.

Each :class:`ObjectType` is a fixed list of :class:`Part` in the object's own frame (origin on the floor at
the centre of the footprint, +x the object's front, z up). Instances of one type share the same parts, so
identical types are truly identical: same geometry, same colour, same texture. Distinct types differ the way
real furniture does, by colour and by shape, and some pairs only subtly (``chair_3`` is ``chair_1`` with
armrests; ``picture_1`` and ``picture_2`` share a frame but not a canvas).

Textures are small procedural images keyed by name (deterministic: each key seeds its own generator), plus
the wood texture shipped in ``pybullet_data`` (``table/table.png``).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from react_sg_client.errors import SceneSpecError
from react_sg_client.session import FloatArray, UInt8Array

RGBA = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

WOOD_TEXTURE = "wood"


@dataclass(frozen=True)
class Part:
    """One primitive of an object type.

    ``shape`` is ``"box"`` (``size`` = full extents x, y, z) or ``"cylinder"`` (``size`` = (2r, 2r, length),
    axis along the part's z). ``position`` is the part centre in the object frame, ``rpy`` its orientation
    (radians). ``texture`` names a texture from :func:`texture_pixels` (or ``"wood"``), modulated by ``rgba``.
    """

    shape: str
    size: Vec3
    position: Vec3
    rgba: RGBA
    rpy: Vec3 = (0.0, 0.0, 0.0)
    texture: str | None = None


@dataclass(frozen=True)
class ObjectType:
    """A kind of object: its Spark-DSG semantic label and its parts; ``mount`` is ``floor``, ``wall`` or ``top``.

    ``wall`` objects hang with their back (−x) against a wall; ``top`` objects stand on another object.
    """

    name: str
    semantic_label: str
    parts: tuple[Part, ...]
    mount: str = "floor"

    def local_corners(self) -> FloatArray:
        """Corners of every part's box in the object frame, shape (8 × parts, 3)."""
        corners = []
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        for part in self.parts:
            half = np.asarray(part.size, dtype=np.float64) / 2.0
            rotation = rotation_matrix(*part.rpy)
            corners.append((signs * half) @ rotation.T + np.asarray(part.position))
        return np.vstack(corners)

    @property
    def height(self) -> float:
        """Top of the object above its origin (where ``top`` objects stand), metres."""
        return float(self.local_corners()[:, 2].max())

    @property
    def footprint_radius(self) -> float:
        """Radius of the circle around the origin that holds the object's footprint, metres."""
        return float(np.linalg.norm(self.local_corners()[:, :2], axis=1).max())

    def own_size(self) -> FloatArray:
        """Sides (3,) of the object's box in its own frame: the oriented box a mapper fits, at any yaw."""
        corners = self.local_corners()
        size: FloatArray = corners.max(axis=0) - corners.min(axis=0)
        return size

    def world_box(self, x: float, y: float, z: float, yaw: float) -> tuple[FloatArray, FloatArray]:
        """Axis-aligned world box ``(min (3,), max (3,))`` of the object placed at (x, y, z) turned by ``yaw``."""
        corners = self.local_corners() @ rotation_matrix(0.0, 0.0, yaw).T + np.array([x, y, z])
        return corners.min(axis=0), corners.max(axis=0)


def rotation_matrix(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Rotation (3, 3) of fixed-axis roll-pitch-yaw angles, R = Rz(yaw) Ry(pitch) Rx(roll) (pybullet's order)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]], dtype=np.float64)
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]], dtype=np.float64)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]], dtype=np.float64)
    return rz @ ry @ rx


# -- textures --------------------------------------------------------------------------------------------------


def texture_pixels(key: str, size: int = 64) -> UInt8Array:
    """A deterministic procedural texture (size, size, 3) uint8 for ``key``; unknown keys raise."""
    rng = np.random.default_rng(zlib.crc32(key.encode()))
    v, u = np.mgrid[0:size, 0:size] / size
    image = np.zeros((size, size, 3), dtype=np.float64)
    if key == "picture_1":  # vertical colour bands
        palette = np.array([[0.9, 0.3, 0.2], [0.95, 0.8, 0.2], [0.2, 0.5, 0.8], [0.1, 0.6, 0.4]])
        image[:] = palette[(u * 8).astype(int) % 4]
    elif key == "picture_2":  # concentric rings
        r = np.hypot(u - 0.5, v - 0.5)
        image[:] = np.where((r * 10).astype(int)[..., None] % 2 == 0, [0.2, 0.2, 0.6], [0.9, 0.9, 0.7])
    elif key == "picture_3":  # landscape: sky, sun, hills
        image[:] = [0.45, 0.7, 0.95]
        hills = v > 0.55 + 0.1 * np.sin(u * 7.0)
        image[hills] = [0.25, 0.6, 0.2]
        image[np.hypot(u - 0.75, v - 0.25) < 0.1] = [1.0, 0.9, 0.3]
    elif key == "picture_4":  # red/yellow checker
        image[:] = np.where(
            ((u * 6).astype(int) + (v * 6).astype(int))[..., None] % 2 == 0, [0.85, 0.1, 0.1], [1.0, 0.85, 0.1]
        )
    elif key == "picture_5":  # purple diagonal gradient with random dots
        image[:] = np.stack([0.4 + 0.5 * u, 0.1 + 0.2 * v, 0.6 + 0.3 * (1 - u)], axis=-1)
        dots = rng.random((size, size)) > 0.97
        image[dots] = [1.0, 1.0, 1.0]
    elif key.startswith("journal_"):
        covers = {"journal_1": [0.75, 0.1, 0.1], "journal_2": [0.1, 0.25, 0.7], "journal_3": [0.1, 0.55, 0.25]}
        if key not in covers:
            raise SceneSpecError(f"texture: unknown journal {key!r}")
        image[:] = covers[key]
        image[(v > 0.15) & (v < 0.3)] = [0.95, 0.95, 0.9]  # title band
        image[(v > 0.5) & (v < 0.85) & (u > 0.2) & (u < 0.8)] = rng.random(3) * 0.5 + 0.4  # cover photo
    elif key == "screen":
        image[:] = [0.1, 0.15, 0.35]
        image[(u > 0.1) & (u < 0.6) & (v > 0.15) & (v < 0.55)] = [0.85, 0.85, 0.9]
        image[(u > 0.5) & (u < 0.9) & (v > 0.45) & (v < 0.85)] = [0.3, 0.7, 0.5]
    elif key == "fabric":
        image[:] = 0.85 + 0.15 * rng.random((size, size, 1))
    else:
        raise SceneSpecError(f"texture: unknown key {key!r}")
    return (np.clip(image, 0.0, 1.0) * 255).round().astype(np.uint8)


def texture_file(key: str, directory: Path) -> Path:
    """Path of the texture image for ``key``: pybullet_data's wood, or a PNG written once into ``directory``."""
    if key == WOOD_TEXTURE:
        import pybullet_data  # lazy: only the renderer needs pybullet

        return Path(pybullet_data.getDataPath()) / "table" / "table.png"
    path = directory / f"{key}.png"
    if not path.exists():
        from PIL import Image

        Image.fromarray(texture_pixels(key), mode="RGB").save(path)
    return path


# -- the catalog -----------------------------------------------------------------------------------------------

_BLACK: RGBA = (0.08, 0.08, 0.08, 1.0)
_STEEL: RGBA = (0.55, 0.56, 0.58, 1.0)
_WHITE: RGBA = (1.0, 1.0, 1.0, 1.0)


def _box(size: Vec3, position: Vec3, rgba: RGBA, texture: str | None = None, rpy: Vec3 = (0.0, 0.0, 0.0)) -> Part:
    return Part("box", size, position, rgba, rpy, texture)


def _cyl(radius: float, length: float, position: Vec3, rgba: RGBA, texture: str | None = None) -> Part:
    return Part("cylinder", (2 * radius, 2 * radius, length), position, rgba, (0.0, 0.0, 0.0), texture)


def _legs(dx: float, dy: float, height: float, radius: float, rgba: RGBA, round_legs: bool = True) -> list[Part]:
    out = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            pos = (sx * dx, sy * dy, height / 2)
            out.append(
                _cyl(radius, height, pos, rgba) if round_legs else _box((2 * radius, 2 * radius, height), pos, rgba)
            )
    return out


def _dining_chair(seat: RGBA, armrests: bool) -> tuple[Part, ...]:
    parts = [
        _box((0.45, 0.45, 0.05), (0.0, 0.0, 0.455), seat),
        *_legs(0.19, 0.19, 0.43, 0.018, _BLACK),
        _box((0.04, 0.45, 0.42), (-0.205, 0.0, 0.69), seat),
    ]
    if armrests:
        for sy in (-1, 1):
            parts.append(_box((0.38, 0.05, 0.04), (0.0, sy * 0.2, 0.68), _BLACK))
            parts.append(_box((0.03, 0.03, 0.2), (0.16, sy * 0.2, 0.57), _BLACK))
    return tuple(parts)


def _catalog() -> dict[str, ObjectType]:
    blue: RGBA = (0.16, 0.3, 0.72, 1.0)
    red: RGBA = (0.75, 0.12, 0.1, 1.0)
    green: RGBA = (0.2, 0.6, 0.3, 1.0)
    wood: RGBA = (1.0, 1.0, 1.0, 1.0)
    types = [
        ObjectType("chair_1", "chair", _dining_chair(blue, armrests=False)),
        ObjectType(
            "chair_2",
            "chair",
            (
                _box((0.5, 0.52, 0.1), (0.0, 0.0, 0.43), red, "fabric"),
                *_legs(0.21, 0.22, 0.38, 0.025, _BLACK, round_legs=False),
                _box((0.08, 0.52, 0.5), (-0.21, 0.0, 0.73), red, "fabric"),
                _box((0.46, 0.08, 0.08), (0.0, 0.26, 0.62), red, "fabric"),
                _box((0.46, 0.08, 0.08), (0.0, -0.26, 0.62), red, "fabric"),
            ),
        ),
        ObjectType("chair_3", "chair", _dining_chair(blue, armrests=True)),
        ObjectType(
            "chair_4",
            "chair",
            (
                _cyl(0.24, 0.07, (0.0, 0.0, 0.48), green),
                _cyl(0.03, 0.42, (0.0, 0.0, 0.24), _STEEL),
                _box((0.6, 0.06, 0.04), (0.0, 0.0, 0.04), _BLACK),
                _box((0.06, 0.6, 0.04), (0.0, 0.0, 0.04), _BLACK),
                _box((0.05, 0.36, 0.3), (-0.2, 0.0, 0.74), green),
                _box((0.04, 0.04, 0.2), (-0.19, 0.0, 0.55), _STEEL),
            ),
        ),
        ObjectType(
            "chair_5",
            "chair",
            (
                _box((0.44, 0.44, 0.04), (0.0, 0.0, 0.45), wood, WOOD_TEXTURE),
                *_legs(0.19, 0.19, 0.43, 0.02, (0.45, 0.3, 0.18, 1.0), round_legs=False),
                _box((0.04, 0.04, 0.6), (-0.2, 0.2, 0.77), (0.45, 0.3, 0.18, 1.0)),
                _box((0.04, 0.04, 0.6), (-0.2, -0.2, 0.77), (0.45, 0.3, 0.18, 1.0)),
                _box((0.03, 0.44, 0.08), (-0.2, 0.0, 1.03), wood, WOOD_TEXTURE),
                _box((0.02, 0.05, 0.5), (-0.2, -0.08, 0.72), (0.45, 0.3, 0.18, 1.0)),
                _box((0.02, 0.05, 0.5), (-0.2, 0.08, 0.72), (0.45, 0.3, 0.18, 1.0)),
            ),
        ),
        ObjectType(
            "table_1",
            "table",
            (
                _box((1.4, 0.8, 0.04), (0.0, 0.0, 0.73), wood, WOOD_TEXTURE),
                *_legs(0.64, 0.34, 0.71, 0.03, (0.35, 0.24, 0.15, 1.0), round_legs=False),
            ),
        ),
        ObjectType(
            "table_2",
            "table",
            (
                _cyl(0.5, 0.04, (0.0, 0.0, 0.74), (0.93, 0.93, 0.9, 1.0)),
                _cyl(0.05, 0.72, (0.0, 0.0, 0.36), _STEEL),
                _cyl(0.3, 0.03, (0.0, 0.0, 0.015), _STEEL),
            ),
        ),
        ObjectType(
            "table_3",
            "table",
            (
                _box((0.9, 0.55, 0.04), (0.0, 0.0, 0.45), (0.2, 0.15, 0.12, 1.0)),
                *_legs(0.4, 0.23, 0.43, 0.02, _STEEL),
                _box((0.8, 0.45, 0.02), (0.0, 0.0, 0.15), (0.2, 0.15, 0.12, 1.0)),
            ),
        ),
        ObjectType(
            "couch_1",
            "couch",
            (
                _box((0.85, 1.9, 0.25), (0.05, 0.0, 0.275), (0.42, 0.44, 0.5, 1.0), "fabric"),
                _box((0.2, 1.9, 0.5), (-0.33, 0.0, 0.55), (0.42, 0.44, 0.5, 1.0), "fabric"),
                _box((0.85, 0.18, 0.25), (0.0, 0.86, 0.525), (0.38, 0.4, 0.46, 1.0), "fabric"),
                _box((0.85, 0.18, 0.25), (0.0, -0.86, 0.525), (0.38, 0.4, 0.46, 1.0), "fabric"),
                *_legs(0.35, 0.85, 0.15, 0.03, _BLACK),
            ),
        ),
        ObjectType(
            "bed_1",
            "bed",
            (
                _box((2.05, 1.45, 0.3), (0.0, 0.0, 0.15), wood, WOOD_TEXTURE),
                _box((2.0, 1.4, 0.2), (0.0, 0.0, 0.4), (0.95, 0.95, 0.93, 1.0)),
                _box((0.35, 0.6, 0.12), (-0.75, 0.0, 0.56), (0.9, 0.9, 0.97, 1.0)),
                _box((0.08, 1.45, 0.95), (-1.02, 0.0, 0.475), wood, WOOD_TEXTURE),
            ),
        ),
        ObjectType(
            "bed_2",
            "bed",
            (
                _box((2.05, 1.5, 0.25), (0.0, 0.0, 0.125), (0.25, 0.25, 0.28, 1.0)),
                _box((2.0, 1.45, 0.22), (0.0, 0.0, 0.36), (0.9, 0.88, 0.82, 1.0)),
                _box((1.3, 1.5, 0.06), (0.33, 0.0, 0.5), (0.2, 0.35, 0.65, 1.0), "fabric"),
                _box((0.12, 1.5, 0.7), (-1.02, 0.0, 0.35), (0.4, 0.4, 0.45, 1.0), "fabric"),
            ),
        ),
        ObjectType(
            "lamp_1",
            "lamp",
            (
                _cyl(0.15, 0.03, (0.0, 0.0, 0.015), _BLACK),
                _cyl(0.015, 1.45, (0.0, 0.0, 0.745), _BLACK),
                _cyl(0.2, 0.3, (0.0, 0.0, 1.5), (0.97, 0.92, 0.75, 1.0)),
            ),
        ),
        ObjectType(
            "laptop_1",
            "laptop",
            (
                _box((0.24, 0.34, 0.02), (0.0, 0.0, 0.01), _STEEL),
                _box((0.01, 0.34, 0.23), (-0.145, 0.0, 0.125), _STEEL, rpy=(0.0, -0.26, 0.0)),
                _box((0.002, 0.31, 0.2), (-0.137, 0.0, 0.127), _WHITE, "screen", rpy=(0.0, -0.26, 0.0)),
            ),
            mount="top",
        ),
        ObjectType(
            "coffee_machine_1",
            "coffee_machine",
            (
                _box((0.3, 0.26, 0.04), (0.0, 0.0, 0.02), (0.12, 0.12, 0.12, 1.0)),
                _box((0.12, 0.26, 0.42), (-0.09, 0.0, 0.21), (0.55, 0.08, 0.08, 1.0)),
                _box((0.3, 0.26, 0.08), (0.0, 0.0, 0.4), (0.55, 0.08, 0.08, 1.0)),
                _cyl(0.07, 0.15, (0.06, 0.0, 0.115), (0.3, 0.18, 0.1, 1.0)),
            ),
            mount="top",
        ),
    ]
    frames = {1: _BLACK, 2: (0.8, 0.65, 0.2, 1.0), 3: (0.95, 0.95, 0.95, 1.0), 4: wood, 5: _STEEL}
    sizes = {1: (0.7, 0.5), 2: (0.5, 0.7), 3: (0.9, 0.6), 4: (0.45, 0.45), 5: (1.0, 0.5)}
    for k in range(1, 6):
        width, height = sizes[k]
        frame_texture = WOOD_TEXTURE if k == 4 else None
        types.append(
            ObjectType(
                f"picture_{k}",
                "picture",
                (
                    _box((0.03, width, height), (0.015, 0.0, 0.0), frames[k], frame_texture),
                    _box((0.004, width - 0.08, height - 0.08), (0.032, 0.0, 0.0), _WHITE, f"picture_{k}"),
                ),
                mount="wall",
            )
        )
    for k in range(1, 4):
        types.append(
            ObjectType(
                f"journal_{k}",
                "journal",
                (_box((0.28, 0.21, 0.015), (0.0, 0.0, 0.0075), _WHITE, f"journal_{k}"),),
                mount="top",
            )
        )
    types += _identity_assets()
    return {t.name: t for t in types}


#: Colours of the assets that the identity scene family draws from (the paper replicas use their own).
PALETTE: Mapping[str, RGBA] = {
    "blue": (0.16, 0.3, 0.72, 1.0),
    "red": (0.75, 0.12, 0.1, 1.0),
    "green": (0.2, 0.6, 0.3, 1.0),
    "grey": (0.5, 0.5, 0.52, 1.0),
    "orange": (0.9, 0.5, 0.12, 1.0),
    "teal": (0.1, 0.55, 0.55, 1.0),
    "yellow": (0.9, 0.8, 0.2, 1.0),
    "purple": (0.45, 0.2, 0.6, 1.0),
}
#: The contrasting colour of a variant's colour detail (a trim, a pad): white on dark colours, black on light.
_DETAIL: Mapping[str, RGBA] = {
    name: ((0.95, 0.95, 0.93, 1.0) if sum(rgba[:3]) < 1.5 else _BLACK) for name, rgba in PALETTE.items()
}
#: Chair designs of the identity family; each comes plain and as two near-identical variants.
CHAIR_DESIGNS = ("dchair", "slat", "stool")
#: Variant suffixes: a part added or removed (``part``) and a colour detail (``detail``).
VARIANTS = ("part", "detail")
MUG_COLOURS = ("red", "blue", "green", "yellow", "grey", "teal")
DESK_COLOURS = ("grey", "blue", "green", "orange")


def chair_type(design: str, colour: str, variant: str | None = None) -> str:
    """Name of an identity-family chair: ``slat_teal``, or a variant of it, ``slat_teal_part``."""
    return f"{design}_{colour}" if variant is None else f"{design}_{colour}_{variant}"


def _dining_variant(colour: str, variant: str | None) -> tuple[Part, ...]:
    """``_dining_chair`` in a palette colour; ``part`` adds armrests, ``detail`` a contrasting top rail."""
    parts = list(_dining_chair(PALETTE[colour], armrests=variant == "part"))
    if variant == "detail":
        parts.append(_box((0.045, 0.45, 0.06), (-0.205, 0.0, 0.88), _DETAIL[colour]))
    return tuple(parts)


def _slat_chair(colour: str, variant: str | None) -> tuple[Part, ...]:
    """A frame chair with three back slats; ``part`` has the middle slat missing, ``detail`` a seat pad."""
    frame = PALETTE[colour]
    parts = [
        _box((0.44, 0.44, 0.04), (0.0, 0.0, 0.45), frame),
        *_legs(0.19, 0.19, 0.43, 0.02, frame, round_legs=False),
        _box((0.04, 0.04, 0.5), (-0.2, 0.2, 0.72), frame),
        _box((0.04, 0.04, 0.5), (-0.2, -0.2, 0.72), frame),
    ]
    for k, z in enumerate((0.62, 0.76, 0.9)):
        if variant == "part" and k == 1:
            continue
        parts.append(_box((0.03, 0.38, 0.07), (-0.2, 0.0, z), frame))
    if variant == "detail":
        parts.append(_box((0.36, 0.36, 0.02), (0.02, 0.0, 0.48), _DETAIL[colour]))
    return tuple(parts)


def _stool(colour: str, variant: str | None) -> tuple[Part, ...]:
    """A round-seated stool; ``part`` adds a low backrest, ``detail`` a contrasting footrest bar."""
    seat = PALETTE[colour]
    parts = [_cyl(0.19, 0.05, (0.0, 0.0, 0.625), seat), *_legs(0.13, 0.13, 0.6, 0.016, _STEEL)]
    parts.append(_box((0.3, 0.03, 0.03), (0.0, 0.13, 0.22), _STEEL))
    parts.append(_box((0.3, 0.03, 0.03), (0.0, -0.13, 0.22), _DETAIL[colour] if variant == "detail" else _STEEL))
    if variant == "part":
        parts.append(_box((0.04, 0.3, 0.16), (-0.16, 0.0, 0.78), seat))
    return tuple(parts)


def _mug(colour: str, handle: bool) -> tuple[Part, ...]:
    parts = [_cyl(0.06, 0.12, (0.0, 0.0, 0.06), PALETTE[colour])]
    if handle:
        parts.append(_box((0.05, 0.02, 0.07), (0.08, 0.0, 0.065), PALETTE[colour]))
    return tuple(parts)


def _identity_assets() -> list[ObjectType]:
    """The assets of the identity scene family: palette chairs with variants, desks, mugs, books, plants."""
    builders = {"dchair": _dining_variant, "slat": _slat_chair, "stool": _stool}
    out = []
    for design, build in builders.items():
        for colour in PALETTE:
            for variant in (None, *VARIANTS):
                label = "stool" if design == "stool" else "chair"
                out.append(ObjectType(chair_type(design, colour, variant), label, build(colour, variant)))
    for colour in DESK_COLOURS:
        out.append(
            ObjectType(
                f"desk_{colour}",
                "table",
                (
                    _box((1.2, 0.7, 0.04), (0.0, 0.0, 0.74), PALETTE[colour]),
                    *_legs(0.55, 0.3, 0.72, 0.025, _STEEL),
                ),
            )
        )
    for colour in MUG_COLOURS:
        out.append(ObjectType(f"mug_{colour}", "mug", _mug(colour, handle=True), mount="top"))
        out.append(ObjectType(f"cup_{colour}", "mug", _mug(colour, handle=False), mount="top"))
    for k, colour in enumerate(("red", "blue", "green", "purple"), start=1):
        out.append(
            ObjectType(
                f"book_{k}",
                "book",
                (
                    _box((0.16, 0.24, 0.04), (0.0, 0.0, 0.02), PALETTE[colour]),
                    _box((0.161, 0.05, 0.041), (0.0, 0.06, 0.02), (0.95, 0.95, 0.9, 1.0)),
                ),
                mount="top",
            )
        )
    out.append(
        ObjectType(
            "plant_1",
            "plant",
            (
                _cyl(0.08, 0.14, (0.0, 0.0, 0.07), (0.7, 0.35, 0.2, 1.0)),
                _cyl(0.12, 0.18, (0.0, 0.0, 0.23), (0.15, 0.5, 0.2, 1.0), "fabric"),
            ),
            mount="top",
        )
    )
    out.append(
        ObjectType(
            "bin_1",
            "bin",
            (_cyl(0.16, 0.4, (0.0, 0.0, 0.2), (0.3, 0.3, 0.32, 1.0)), _cyl(0.165, 0.03, (0.0, 0.0, 0.39), _BLACK)),
        )
    )
    return out


CATALOG: Mapping[str, ObjectType] = _catalog()


def object_type(name: str) -> ObjectType:
    """The catalog entry ``name``; raises :class:`SceneSpecError` listing the known types otherwise."""
    try:
        return CATALOG[name]
    except KeyError:
        raise SceneSpecError(f"object type {name!r} is unknown; known: {', '.join(sorted(CATALOG))}") from None

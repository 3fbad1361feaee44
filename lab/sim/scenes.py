"""Scene specifications: rooms, what stands where in each session, and the four replicas of the paper.

A :class:`SceneSpec` is pure data: a room, a robot path, and for each session the :class:`Placement` of every
physical object present. An object's ``instance`` key (``"chair_1#07"``) is its identity across sessions,
which is the instance-level ground truth; its ``type_name`` says which objects look identical (the
cluster-level ground truth of the reference evaluator).

The replicas follow Table I of the paper exactly: the same counts per type in session 1, the
same new and absent objects in session 2. Every other object moves by a small, realistic amount (chairs most,
beds and pictures least), a few identical instances swap places, and objects standing on a table move with it.
Session 3 onwards (``sessions > 2``) evolves by :func:`evolve` with seeded random moves, additions, removals
and returns.

The generator has two families: ``furnished`` (:func:`generate`, random furniture and random changes) and
``identity`` (:func:`identity_scene`, ``generated:family=identity,seed=N``): scenes built to test object
identities, with near-identical variants that appear late, twins removed and added elsewhere, swaps, an object
that leaves and returns elsewhere, small objects changing tables and partial walks (a :class:`Walk` per
session, whose ``region`` is the session's covered region).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from lab.sim.library import CHAIR_DESIGNS, DESK_COLOURS, MUG_COLOURS, PALETTE, chair_type, object_type
from react_sg_client.errors import SceneSpecError

logger = logging.getLogger(__name__)

REPLICAS = ("flat", "lab_front", "coffee_room", "study_hall")
#: The robot walks a loop this far inside the walls; layouts keep floor furniture off it.
PATH_INSET = 1.1


@dataclass(frozen=True)
class Placement:
    """Where one physical object stands in one session: world (x, y, z) of its origin and its yaw (radians).

    ``on`` is the instance it stands on (journals on tables), kept so that moves carry it along.
    """

    instance: str
    type_name: str
    x: float
    y: float
    z: float = 0.0
    yaw: float = 0.0
    on: str | None = None

    @property
    def semantic_label(self) -> str:
        """Semantic label of the placement's type."""
        return object_type(self.type_name).semantic_label


@dataclass(frozen=True)
class Room:
    """A rectangular room from (0, 0) to (width, depth) with walls of ``wall_height``; metres."""

    width: float
    depth: float
    wall_height: float = 2.6
    wall_rgba: tuple[float, float, float, float] = (0.86, 0.84, 0.78, 1.0)
    floor_rgba: tuple[float, float, float, float] = (0.55, 0.52, 0.47, 1.0)


@dataclass(frozen=True)
class Walk:
    """How the robot walks one session: waypoints (x, y), the point its cameras turn towards, what it maps.

    ``closed`` paths return to their first waypoint. ``look_at`` defaults to the room's centre. ``region``, a
    floor polygon ((x, y), ...), makes a partial session: the robot maps only objects whose centre lies inside
    it and reports it as the session's covered region (else the region is what its cameras saw).
    """

    path: tuple[tuple[float, float], ...]
    closed: bool = True
    look_at: tuple[float, float] | None = None
    region: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class SceneSpec:
    """A simulated map: a room, the robot's closed path (waypoints (x, y)), and one layout per session.

    ``walks`` gives each session its own :class:`Walk`; empty (the replicas, the furnished generator), every
    session walks ``path`` looking at the room's centre.
    """

    name: str
    room: Room
    path: tuple[tuple[float, float], ...]
    sessions: tuple[tuple[Placement, ...], ...]
    seed: int
    walks: tuple[Walk, ...] = ()

    def walk(self, index: int) -> Walk:
        """The walk of session ``index`` (0-based)."""
        return self.walks[index] if self.walks else Walk(self.path)

    def __post_init__(self) -> None:
        if self.walks and len(self.walks) != len(self.sessions):
            raise SceneSpecError(f"scene {self.name}: {len(self.walks)} walks for {len(self.sessions)} sessions")
        for index, session in enumerate(self.sessions):
            keys = [p.instance for p in session]
            if len(set(keys)) != len(keys):
                raise SceneSpecError(f"scene {self.name}: session {index + 1} lists an instance twice")
            for placement in session:
                object_type(placement.type_name)
        types: dict[str, str] = {}
        for session in self.sessions:
            for placement in session:
                if types.setdefault(placement.instance, placement.type_name) != placement.type_name:
                    raise SceneSpecError(f"scene {self.name}: instance {placement.instance} changes type")


def perimeter_path(room: Room, inset: float) -> tuple[tuple[float, float], ...]:
    """A closed rectangular path ``inset`` metres inside the walls, counter-clockwise from the (0, 0) corner."""
    w, d = room.width - inset, room.depth - inset
    return ((inset, inset), (w, inset), (w, d), (inset, d))


# -- layout helpers ---------------------------------------------------------------------------------------------


class _Layout:
    """Mutable builder of one session's placements; children on supports are stored relative to the support."""

    def __init__(self) -> None:
        self.items: dict[str, Placement] = {}
        self.local: dict[str, tuple[float, float, float]] = {}  # child instance -> (dx, dy, dyaw) on its support
        self._counts: dict[str, int] = {}

    def key(self, type_name: str) -> str:
        self._counts[type_name] = self._counts.get(type_name, 0) + 1
        return f"{type_name}#{self._counts[type_name]:02d}"

    def add(self, type_name: str, x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> str:
        instance = self.key(type_name)
        self.items[instance] = Placement(instance, type_name, x, y, z, yaw)
        return instance

    def wall(self, type_name: str, room: Room, side: str, along: float, height: float = 1.5) -> str:
        """Hang a wall object on ``side`` (``south`` y=0, ``north``, ``west`` x=0, ``east``) at ``along`` metres."""
        poses = {
            "south": (along, 0.0, math.pi / 2),
            "north": (along, room.depth, -math.pi / 2),
            "west": (0.0, along, 0.0),
            "east": (room.width, along, math.pi),
        }
        x, y, yaw = poses[side]
        return self.add(type_name, x, y, yaw, height)

    def on(self, type_name: str, support: str, dx: float, dy: float, dyaw: float = 0.0) -> str:
        instance = self.key(type_name)
        self.local[instance] = (dx, dy, dyaw)
        self.items[instance] = Placement(instance, type_name, 0.0, 0.0, 0.0, 0.0, on=support)
        return instance

    def around_table(self, chair: str | Sequence[str], table: str, seats: Sequence[tuple[float, float]]) -> list[str]:
        """Chairs facing the table at table-frame offsets ``seats``; ``chair`` is one type or one per seat."""
        t = self.items[table]
        kinds = [chair] * len(seats) if isinstance(chair, str) else list(chair)
        out = []
        for kind, (sx, sy) in zip(kinds, seats, strict=True):
            c, s = math.cos(t.yaw), math.sin(t.yaw)
            x, y = t.x + c * sx - s * sy, t.y + s * sx + c * sy
            out.append(self.add(kind, x, y, math.atan2(t.y - y, t.x - x)))
        return out

    def resolved(self) -> tuple[Placement, ...]:
        """Placements with children put in world coordinates on top of their support."""
        out = []
        for placement in self.items.values():
            if placement.on is not None:
                base = self.items[placement.on]
                dx, dy, dyaw = self.local[placement.instance]
                c, s = math.cos(base.yaw), math.sin(base.yaw)
                placement = replace(
                    placement,
                    x=base.x + c * dx - s * dy,
                    y=base.y + s * dx + c * dy,
                    z=base.z + object_type(base.type_name).height,
                    yaw=base.yaw + dyaw,
                )
            out.append(placement)
        return tuple(sorted(out, key=lambda p: p.instance))


# Move scales per semantic label: (max translation m, max rotation rad). Pictures hang on walls, beds are heavy.
_MOVE_SCALE = {
    "chair": (0.3, 0.45),
    "table": (0.12, 0.08),
    "couch": (0.12, 0.05),
    "bed": (0.05, 0.02),
    "picture": (0.0, 0.0),
    "lamp": (0.25, 0.3),
    "journal": (0.08, 0.5),
    "laptop": (0.06, 0.3),
    "coffee_machine": (0.05, 0.2),
    "stool": (0.3, 0.6),
    "mug": (0.06, 0.8),
    "book": (0.06, 0.4),
    "plant": (0.04, 0.3),
    "bin": (0.2, 0.3),
}
_TABLE_LOCAL = {
    "table_1": (0.55, 0.28),
    "table_2": (0.25, 0.25),
    "table_3": (0.3, 0.15),
    **{f"desk_{colour}": (0.45, 0.22) for colour in DESK_COLOURS},
}


def _jitter(layout: _Layout, rng: np.random.Generator, keep_still: frozenset[str] = frozenset()) -> None:
    """Move every object a little (children on their support), avoiding overlaps between floor objects."""
    floor = [k for k, p in layout.items.items() if p.on is None and object_type(p.type_name).mount == "floor"]
    for instance in sorted(layout.items):
        placement = layout.items[instance]
        if instance in keep_still:
            continue
        step, turn = _MOVE_SCALE[placement.semantic_label]
        if placement.on is not None:
            dx, dy, dyaw = layout.local[instance]
            half = _TABLE_LOCAL.get(layout.items[placement.on].type_name, (0.1, 0.1))
            dx = float(np.clip(dx + rng.uniform(-step, step), -half[0], half[0]))
            dy = float(np.clip(dy + rng.uniform(-step, step), -half[1], half[1]))
            layout.local[instance] = (dx, dy, dyaw + rng.uniform(-turn, turn))
            continue
        if step == 0.0:
            continue
        for _ in range(20):  # rejection: a chair pushed into a table is not a realistic move
            angle, dist = rng.uniform(0, 2 * math.pi), rng.uniform(0.3, 1.0) * step
            x, y = placement.x + dist * math.cos(angle), placement.y + dist * math.sin(angle)
            if all(other == instance or not _closer(layout, instance, other, x, y) for other in floor):
                layout.items[instance] = replace(placement, x=x, y=y, yaw=placement.yaw + rng.uniform(-turn, turn))
                break


def _closer(layout: _Layout, moved: str, other: str, x: float, y: float) -> bool:
    """Whether moving ``moved`` to (x, y) brings it too close to ``other``.

    Too close means nearer than both the footprint limit and the current distance: chairs already tucked
    under a table may slide along it, but never further in.
    """
    pa, pb = layout.items[moved], layout.items[other]
    limit = 0.8 * (object_type(pa.type_name).footprint_radius + object_type(pb.type_name).footprint_radius)
    now = math.hypot(pa.x - pb.x, pa.y - pb.y)
    return math.hypot(x - pb.x, y - pb.y) < min(limit, now - 0.02)


def _swap(layout: _Layout, a: str, b: str) -> None:
    """Exchange the poses of two identical instances (someone swapped two chairs)."""
    pa, pb = layout.items[a], layout.items[b]
    if pa.type_name != pb.type_name:
        raise SceneSpecError(f"swap: {a} and {b} are not of the same type")
    layout.items[a] = replace(pa, x=pb.x, y=pb.y, yaw=pb.yaw)
    layout.items[b] = replace(pb, x=pa.x, y=pa.y, yaw=pa.yaw)


def _remove(layout: _Layout, *instances: str) -> None:
    for instance in instances:
        for child in [k for k, p in layout.items.items() if p.on == instance]:
            raise SceneSpecError(f"remove: {instance} still carries {child}")
        del layout.items[instance]
        layout.local.pop(instance, None)


def _copy(layout: _Layout) -> _Layout:
    out = _Layout()
    out.items = dict(layout.items)
    out.local = dict(layout.local)
    out._counts = dict(layout._counts)
    return out


# -- the four replicas ---------------------------------------------------------------------------------------------

_LONG_SIDES = ((-0.35, 0.72), (0.35, 0.72), (-0.35, -0.72), (0.35, -0.72))


def _flat(rng: np.random.Generator) -> tuple[Room, list[_Layout]]:
    room = Room(7.0, 6.0)
    s1 = _Layout()
    table_1 = s1.add("table_1", 2.2, 3.6)
    table_2 = s1.add("table_2", 4.0, 1.9)
    chairs = s1.around_table("chair_1", table_1, [(0.0, 0.75), (0.0, -0.75)])
    s1.add("bed_1", 4.6, 3.6, math.pi)
    s1.add("lamp_1", 6.5, 0.6)
    for type_name, side, along in (
        ("picture_1", "north", 1.5),
        ("picture_1", "north", 3.0),
        ("picture_2", "west", 1.6),
        ("picture_2", "west", 3.9),
        ("picture_3", "south", 1.6),
        ("picture_4", "south", 3.3),
        ("picture_5", "east", 1.2),
    ):
        s1.wall(type_name, room, side, along)
    s1.on("journal_1", table_1, 0.3, 0.1, 0.3)
    journal_2 = s1.on("journal_2", table_2, -0.1, 0.1, -0.4)

    s2 = _copy(s1)
    _remove(s2, journal_2, "bed_1#01")
    _swap(s2, *chairs)
    _jitter(s2, rng)
    s2.add("bed_2", 4.6, 3.55, math.pi)
    s2.add("chair_2", 5.0, 1.9, math.pi)
    s2.add("table_3", 2.0, 1.9, 0.1)
    s2.on("journal_3", "table_3#01", 0.1, 0.0, 0.2)
    s2.on("laptop_1", table_1, -0.2, -0.1, 0.0)
    s2.on("coffee_machine_1", table_2, 0.15, -0.1, math.pi)
    return room, [s1, s2]


def _lab_front(rng: np.random.Generator) -> tuple[Room, list[_Layout]]:
    room = Room(9.0, 6.5)
    s1 = _Layout()
    seats = [*_LONG_SIDES, (-1.0, 0.0)]
    chairs: list[str] = []
    for k, x in enumerate((2.5, 4.5, 6.5)):
        table = s1.add("table_1", x, 3.25, math.pi / 2)  # long side along y: rows of desks
        chairs += s1.around_table("chair_1", table, seats if k != 1 else [*_LONG_SIDES, (1.0, 0.0)])
    s2 = _copy(s1)
    _remove(s2, chairs[2], chairs[8], chairs[14])
    _swap(s2, chairs[0], chairs[6])
    _swap(s2, chairs[11], chairs[13])
    _jitter(s2, rng)
    s2.add("chair_2", 1.8, 4.7, -0.6)
    s2.add("chair_3", 7.3, 1.8, 2.5)
    s2.add("chair_4", 5.5, 4.9, -1.8)
    return room, [s1, s2]


def _coffee_room(rng: np.random.Generator) -> tuple[Room, list[_Layout]]:
    room = Room(7.5, 6.5)
    s1 = _Layout()
    table_1 = s1.add("table_1", 2.6, 2.3)
    table_2 = s1.add("table_2", 5.2, 2.2)
    table_3 = s1.add("table_3", 3.7, 4.7)
    chairs_1 = s1.around_table("chair_1", table_1, [*_LONG_SIDES, (-1.0, 0.0)])
    chairs_1 += s1.around_table("chair_1", table_2, [(0.0, 0.8), (0.0, -0.8)])
    s1.around_table("chair_2", table_2, [(0.8, 0.0)])
    chairs_3 = s1.around_table("chair_3", table_3, [(-0.85, 0.0), (0.85, 0.0)])
    s1.add("couch_1", 1.8, 5.95, -math.pi / 2)
    s1.add("couch_1", 0.5, 3.9, 0.0)
    s2 = _copy(s1)
    _remove(s2, chairs_1[5], chairs_3[1])
    _swap(s2, chairs_1[0], chairs_1[3])
    _jitter(s2, rng)
    s2.add("chair_4", 5.8, 4.4, -2.4)
    s2.add("chair_5", 4.4, 3.4, 2.0)
    return room, [s1, s2]


def _study_hall(rng: np.random.Generator) -> tuple[Room, list[_Layout]]:
    room = Room(15.0, 10.5)
    s1 = _Layout()
    tables = [s1.add("table_1", x, y) for y in (3.6, 6.9) for x in (3.0, 5.4, 7.8, 10.2, 12.6)]
    # 30 seats round the 10 desks (3 each, alternating sides), 25 blue, 3 red armchairs, 2 blue with armrests.
    kinds = ["chair_1"] * 25 + ["chair_2"] * 3 + ["chair_3"] * 2
    order = rng.permutation(len(kinds))
    seat_sets = [[(-0.35, 0.72), (0.35, 0.72), (0.0, -0.72)], [(0.0, 0.72), (-0.35, -0.72), (0.35, -0.72)]]
    chairs: list[str] = []
    for k, table in enumerate(tables):
        chosen = [kinds[i] for i in order[3 * k : 3 * k + 3]]
        chairs += s1.around_table(chosen, table, seat_sets[k % 2])
    s1.add("table_2", 12.9, 8.6)
    s1.add("couch_1", 0.5, 8.8, 0.0)
    s1.add("couch_1", 0.5, 6.3, 0.0)
    s2 = _copy(s1)
    by_type: dict[str, list[str]] = {}
    for chair in chairs:
        by_type.setdefault(s1.items[chair].type_name, []).append(chair)
    _remove(s2, by_type["chair_2"][0], *by_type["chair_3"], tables[7], "couch_1#02")
    blue = by_type["chair_1"]
    _swap(s2, blue[1], blue[12])
    _swap(s2, blue[5], blue[20])
    _jitter(s2, rng)
    s2.add("chair_1", 13.2, 1.9, 2.3)
    s2.add("chair_1", 8.7, 8.6, -1.2)
    s2.add("chair_4", 11.6, 8.7, -2.0)
    return room, [s1, s2]


_BUILDERS: dict[str, Callable[[np.random.Generator], tuple[Room, list[_Layout]]]] = {
    "flat": _flat,
    "lab_front": _lab_front,
    "coffee_room": _coffee_room,
    "study_hall": _study_hall,
}
#: Default seed per replica, so that ``replica("flat")`` is the same scene everywhere.
DEFAULT_SEEDS = {"flat": 11, "lab_front": 12, "coffee_room": 13, "study_hall": 14}


def replica(name: str, *, sessions: int = 2, seed: int | None = None) -> SceneSpec:
    """One of the paper's four scenes; sessions 1 and 2 follow Table I, later ones evolve at random."""
    if name not in _BUILDERS:
        raise SceneSpecError(f"scene {name!r} is unknown; replicas are {', '.join(REPLICAS)}")
    if sessions < 1:
        raise SceneSpecError(f"sessions must be ≥ 1, got {sessions}")
    seed = DEFAULT_SEEDS[name] if seed is None else seed
    rng = np.random.default_rng(seed)
    room, layouts = _BUILDERS[name](rng)
    while len(layouts) < sessions:
        layouts.append(evolve(layouts[-1], rng, room=room, removed=_removed(layouts)))
    return SceneSpec(
        name=name,
        room=room,
        path=perimeter_path(room, PATH_INSET),
        sessions=tuple(layout.resolved() for layout in layouts[:sessions]),
        seed=seed,
    )


def _removed(layouts: Sequence[_Layout]) -> dict[str, Placement]:
    """Objects seen in an earlier session and absent from the latest, with their last placement."""
    last: dict[str, Placement] = {}
    for layout in layouts:
        last.update(layout.items)
    return {k: v for k, v in last.items() if k not in layouts[-1].items}


# -- random evolution and the generator -------------------------------------------------------------------------

FLOOR_TYPES = (
    "chair_1",
    "chair_2",
    "chair_3",
    "chair_4",
    "chair_5",
    "table_1",
    "table_2",
    "table_3",
    "couch_1",
    "lamp_1",
)
TOP_TYPES = ("journal_1", "journal_2", "journal_3", "laptop_1", "coffee_machine_1")
WALL_TYPES = ("picture_1", "picture_2", "picture_3", "picture_4", "picture_5")


def _free_spot(
    layout: _Layout, room: Room, rng: np.random.Generator, type_name: str, margin: float
) -> tuple[float, float] | None:
    radius = object_type(type_name).footprint_radius
    low_x, low_y = margin + radius, margin + radius
    high_x, high_y = room.width - margin - radius, room.depth - margin - radius
    if low_x >= high_x or low_y >= high_y:
        return None
    for _ in range(60):
        x, y = rng.uniform(low_x, high_x), rng.uniform(low_y, high_y)
        if all(
            p.on is not None
            or object_type(p.type_name).mount != "floor"
            or math.hypot(x - p.x, y - p.y) > radius + object_type(p.type_name).footprint_radius
            for p in layout.items.values()
        ):
            return x, y
    return None


def _add_random(layout: _Layout, room: Room, rng: np.random.Generator, type_name: str, margin: float) -> str | None:
    kind = object_type(type_name).mount
    if kind == "top":
        supports = sorted(k for k, p in layout.items.items() if p.type_name in _TABLE_LOCAL)
        if not supports:
            return None
        support = supports[int(rng.integers(len(supports)))]
        half = _TABLE_LOCAL[layout.items[support].type_name]
        return layout.on(
            type_name, support, rng.uniform(-half[0], half[0]), rng.uniform(-half[1], half[1]), rng.uniform(-3, 3)
        )
    if kind == "wall":
        side = ("south", "north", "west", "east")[int(rng.integers(4))]
        length = room.width if side in ("south", "north") else room.depth
        return layout.wall(type_name, room, side, rng.uniform(0.8, length - 0.8), rng.uniform(1.3, 1.7))
    spot = _free_spot(layout, room, rng, type_name, margin)
    if spot is None:
        return None
    return layout.add(type_name, spot[0], spot[1], rng.uniform(-math.pi, math.pi))


def evolve(
    layout: _Layout,
    rng: np.random.Generator,
    *,
    room: Room,
    removed: dict[str, Placement] | None = None,
    p_remove: float = 0.1,
    p_return: float = 0.3,
    additions: float = 2.0,
    margin: float = 1.3,
) -> _Layout:
    """The next session: jitter everything, remove some objects, bring some absent ones back, add new ones.

    Removals never take a table that still carries something; a returning object comes back near where it
    was last seen (instance identity kept); the number of new objects is Poisson(``additions``).
    """
    nxt = _copy(layout)
    _jitter(nxt, rng)
    carriers = {p.on for p in nxt.items.values() if p.on is not None}
    for instance in sorted(nxt.items):
        if instance not in carriers and rng.random() < p_remove:
            _remove(nxt, instance)
    for instance, placement in sorted((removed or {}).items()):
        if placement.on is None and rng.random() < p_return:
            nxt.items[instance] = placement
    for _ in range(int(rng.poisson(additions))):
        pool = FLOOR_TYPES + TOP_TYPES + WALL_TYPES
        _add_random(nxt, room, rng, pool[int(rng.integers(len(pool)))], margin)
    return nxt


#: The generator families: ``furnished`` (random furniture, random changes) and ``identity`` (the identity
#: phenomena of :func:`identity_scene`).
FAMILIES = ("furnished", "identity")


@dataclass(frozen=True)
class GeneratorSpec:
    """Parameters of a generated scene: ``objects`` in session 1, ``sessions`` in all, room size, seed.

    A room size of None is the family's default: 10 × 8 m when furnished, drawn from the seed for identity.
    """

    objects: int = 30
    sessions: int = 3
    width: float | None = None
    depth: float | None = None
    seed: int = 0
    p_remove: float = 0.1
    additions: float = 2.0
    family: str = "furnished"


def parse_generator_spec(text: str, *, sessions: int | None = None, seed: int | None = None) -> GeneratorSpec:
    """Parse ``generated[:objects=40,size=10x8,seed=3,p_remove=0.1,additions=2,family=identity]``; CLI flags
    override."""
    if text != "generated" and not text.startswith("generated:"):
        raise SceneSpecError(f"scene {text!r}: expected one of {', '.join(REPLICAS)} or 'generated[:key=value,...]'")
    fields: dict[str, float | int | str] = {}
    body = text.partition(":")[2]
    for item in filter(None, body.split(",")):
        key, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError("missing '='")
            if key == "size":
                width, _, depth = value.partition("x")
                fields["width"], fields["depth"] = float(width), float(depth)
            elif key in ("objects", "sessions", "seed"):
                fields[key] = int(value)
            elif key in ("p_remove", "additions"):
                fields[key] = float(value)
            elif key == "family":
                if value not in FAMILIES:
                    raise ValueError(f"family must be one of {', '.join(FAMILIES)}")
                fields[key] = value
            else:
                raise ValueError("unknown key")
        except ValueError as exc:
            raise SceneSpecError(f"scene spec {text!r}: bad item {item!r} ({exc})") from exc
    spec = GeneratorSpec(**fields)  # type: ignore[arg-type]
    spec = replace(
        spec, sessions=spec.sessions if sessions is None else sessions, seed=spec.seed if seed is None else seed
    )
    if spec.objects < 1 or spec.sessions < 1 or (spec.width or 10.0) < 4 or (spec.depth or 8.0) < 4:
        raise SceneSpecError(f"scene spec {text!r}: needs objects ≥ 1, sessions ≥ 1 and a room of at least 4×4 m")
    return spec


def generate(spec: GeneratorSpec, *, name: str = "generated") -> SceneSpec:
    """A random furnished room with ``spec.objects`` objects in session 1 and random changes afterwards."""
    if spec.family == "identity":
        return identity_scene(spec, name=None if name == "generated" else name)
    rng = np.random.default_rng(spec.seed)
    room = Room(spec.width or 10.0, spec.depth or 8.0)
    first = _Layout()
    margin = PATH_INSET + 0.2  # floor objects keep clear of the robot's path ring
    target = spec.objects
    tables = max(1, target // 8)
    for _ in range(tables):
        _add_random(first, room, rng, ("table_1", "table_2", "table_3")[int(rng.integers(3))], margin)
    attempts = 0
    while len(first.items) < target and attempts < 20 * target:
        attempts += 1
        roll = rng.random()
        pool = TOP_TYPES if roll < 0.15 else WALL_TYPES if roll < 0.3 else FLOOR_TYPES
        _add_random(first, room, rng, pool[int(rng.integers(len(pool)))], margin)
    if len(first.items) < target:
        logger.warning("generated scene: room full after %d of %d objects", len(first.items), target)
    layouts = [first]
    while len(layouts) < spec.sessions:
        layouts.append(
            evolve(
                layouts[-1],
                rng,
                room=room,
                removed=_removed(layouts),
                p_remove=spec.p_remove,
                additions=spec.additions,
                margin=margin,
            )
        )
    return SceneSpec(
        name, room, perimeter_path(room, PATH_INSET), tuple(layout.resolved() for layout in layouts), spec.seed
    )


def scene_from_name(text: str, *, sessions: int = 2, seed: int | None = None) -> SceneSpec:
    """A replica by name or a generated scene from its spec string (see :func:`parse_generator_spec`)."""
    if text in _BUILDERS:
        return replica(text, sessions=sessions, seed=seed)
    return generate(parse_generator_spec(text, sessions=sessions, seed=seed))


# -- the identity family ----------------------------------------------------------------------------------------

#: Floor objects of the identity family keep this far from the walls: clear of every walk's path ring.
IDENTITY_MARGIN = 1.6
_WALL_COLOURS = ((0.86, 0.84, 0.78, 1.0), (0.78, 0.84, 0.88, 1.0), (0.9, 0.86, 0.8, 1.0), (0.8, 0.8, 0.8, 1.0))
_FLOOR_COLOURS = ((0.55, 0.52, 0.47, 1.0), (0.42, 0.36, 0.3, 1.0), (0.6, 0.6, 0.62, 1.0), (0.5, 0.45, 0.52, 1.0))
#: Seats round each chair table, table frame (x along the long side).
_SEATS = {
    "table_1": (*_LONG_SIDES, (-1.0, 0.0), (1.0, 0.0)),
    "table_2": ((0.8, 0.0), (-0.8, 0.0), (0.0, 0.8), (0.0, -0.8)),
    **{f"desk_{c}": ((-0.3, 0.65), (0.3, 0.65), (-0.3, -0.65), (0.3, -0.65)) for c in DESK_COLOURS},
}
_UNIQUE_FLOOR = ("lamp_1", "bin_1", "chair_2", "chair_4", "chair_5")


@dataclass(frozen=True)
class IdentityPlan:
    """Which instances of an identity scene carry which phenomenon (all instance keys; None: not in it).

    Kept so that tests and the benchmark can name what each session is meant to exercise.
    """

    main_type: str
    variants: tuple[str, ...]
    swapped: tuple[tuple[str, str], ...]
    twin_removed: str
    twin_added: str
    leaver: str
    moved_between_tables: tuple[str, ...]
    partial_session: int | None


def _spot(
    layout: _Layout,
    room: Room,
    rng: np.random.Generator,
    radius: float,
    *,
    margin: float = IDENTITY_MARGIN,
    away: tuple[float, float, float] | None = None,
    within: tuple[float, float, float, float] | None = None,
) -> tuple[float, float] | None:
    """A free floor point for a footprint of ``radius``: inside the margin, clear of floor objects.

    ``away`` = (x, y, d) keeps it at least d from (x, y); ``within`` = (x0, y0, x1, y1) keeps it in a box.
    """
    x0, y0, x1, y1 = within or (0.0, 0.0, room.width, room.depth)
    low_x, low_y = max(margin, x0) + radius, max(margin, y0) + radius
    high_x, high_y = min(room.width - margin, x1) - radius, min(room.depth - margin, y1) - radius
    if low_x >= high_x or low_y >= high_y:
        return None
    floor = [p for p in layout.items.values() if p.on is None and object_type(p.type_name).mount == "floor"]
    for _ in range(200):
        x, y = float(rng.uniform(low_x, high_x)), float(rng.uniform(low_y, high_y))
        if away is not None and math.hypot(x - away[0], y - away[1]) < away[2]:
            continue
        if all(math.hypot(x - p.x, y - p.y) > radius + object_type(p.type_name).footprint_radius for p in floor):
            return x, y
    return None


def _walk_ring(room: Room, inset: float, rng: np.random.Generator) -> Walk:
    """A closed ring ``inset`` inside the walls, in a random direction from a random corner."""
    ring = list(perimeter_path(room, inset))
    if rng.random() < 0.5:
        ring.reverse()
    start = int(rng.integers(len(ring)))
    look = (room.width / 2 + rng.uniform(-0.5, 0.5), room.depth / 2 + rng.uniform(-0.4, 0.4))
    return Walk(tuple(ring[start:] + ring[:start]), look_at=(round(look[0], 3), round(look[1], 3)))


def _partial_walk(room: Room, side: str, fraction: float) -> tuple[Walk, tuple[float, float, float, float]]:
    """An open walk along the walls of one part of the room (``fraction`` of it on ``side``), mapping that part."""
    w, d, i = room.width, room.depth, PATH_INSET
    if side == "west":
        box = (0.0, 0.0, round(fraction * w, 2), d)
        path = ((box[2] - 0.3, i), (i, i), (i, d - i), (box[2] - 0.3, d - i))
    elif side == "east":
        box = (round((1 - fraction) * w, 2), 0.0, w, d)
        path = ((box[0] + 0.3, d - i), (w - i, d - i), (w - i, i), (box[0] + 0.3, i))
    elif side == "south":
        box = (0.0, 0.0, w, round(fraction * d, 2))
        path = ((w - i, box[3] - 0.3), (w - i, i), (i, i), (i, box[3] - 0.3))
    else:
        box = (0.0, round((1 - fraction) * d, 2), w, d)
        path = ((i, box[1] + 0.3), (i, d - i), (w - i, d - i), (w - i, box[1] + 0.3))
    x0, y0, x1, y1 = box
    region = ((x0, y0), (x1, y0), (x1, y1), (x0, y1))
    return Walk(path, closed=False, look_at=((x0 + x1) / 2, (y0 + y1) / 2), region=region), box


def _move_to_table(layout: _Layout, rng: np.random.Generator, instance: str, tables: Sequence[str]) -> bool:
    """Put a small object onto another table than the one it stands on; False when there is none."""
    placement = layout.items[instance]
    others = [t for t in tables if t != placement.on and t in layout.items]
    if not others:
        return False
    target = others[int(rng.integers(len(others)))]
    half = _TABLE_LOCAL[layout.items[target].type_name]
    layout.items[instance] = replace(placement, on=target)
    layout.local[instance] = (
        float(rng.uniform(-half[0], half[0])),
        float(rng.uniform(-half[1], half[1])),
        float(rng.uniform(-3, 3)),
    )
    return True


def _add_at(layout: _Layout, type_name: str, spot: tuple[float, float] | None, rng: np.random.Generator) -> str:
    if spot is None:
        raise SceneSpecError(f"identity scene: no free floor spot left for {type_name}")
    return layout.add(type_name, spot[0], spot[1], float(rng.uniform(-math.pi, math.pi)))


def identity_plan(spec: GeneratorSpec) -> IdentityPlan:
    """The phenomena of the identity scene of ``spec`` (see :func:`identity_scene`)."""
    return _identity(spec, None)[1]


def identity_scene(spec: GeneratorSpec, *, name: str | None = None) -> SceneSpec:
    """A scene made to test object identities over sessions, from assets, colours and room drawn from the seed.

    Session 1: chair tables of one *main* chair type (several identical chairs), a pair of another chair
    type, one unique floor object, small objects (identical mugs, a book, a plant) on tables, pictures.
    Session 2: two main chairs swap places; one main chair is removed and an identical one added elsewhere;
    the unique object leaves; a small object moves to another table; a near-identical variant of the main
    chair (a part added or removed) appears; a book is removed and a cup (a mug without handle) appears.
    Session 3: the unique object comes back elsewhere; a second variant (a colour detail) appears; another
    small object changes tables; two more main chairs swap. Every other session, drawn from the seed, the
    robot walks only one part of the room in session 3 and maps that part alone (its covered region).
    Every walk has its own inset, direction, start and gaze. Sessions after 3 evolve at random.
    """
    return _identity(spec, name)[0]


def _identity(spec: GeneratorSpec, name: str | None) -> tuple[SceneSpec, IdentityPlan]:
    rng = np.random.default_rng([spec.seed, 1013])  # a stream of its own: seed k is not furnished seed k
    width = spec.width if spec.width is not None else round(float(rng.uniform(8.0, 12.0)), 1)
    depth = spec.depth if spec.depth is not None else round(float(rng.uniform(6.5, 9.5)), 1)
    room = Room(
        width,
        depth,
        wall_rgba=_WALL_COLOURS[int(rng.integers(len(_WALL_COLOURS)))],
        floor_rgba=_FLOOR_COLOURS[int(rng.integers(len(_FLOOR_COLOURS)))],
    )
    colours = sorted(PALETTE)
    design = CHAIR_DESIGNS[int(rng.integers(len(CHAIR_DESIGNS)))]
    colour = colours[int(rng.integers(len(colours)))]
    main = chair_type(design, colour)
    other_design = CHAIR_DESIGNS[int(rng.integers(len(CHAIR_DESIGNS)))]
    other_colour = colours[int(rng.integers(len(colours)))]
    if (other_design, other_colour) == (design, colour):
        other_colour = colours[(colours.index(colour) + 1) % len(colours)]
    other = chair_type(other_design, other_colour)
    target = int(np.clip(spec.objects, 12, 30))

    chair_tables = [f"desk_{c}" for c in DESK_COLOURS] + ["table_1", "table_2"]
    n_tables = int(np.clip(round(target / 8), 2, 4))
    # A drawn room that holds fewer than 2 tables grows by 1 m a side and is furnished again (seed 1047 drew
    # 8.5 × 6.7 m); rooms that hold them draw exactly what they always drew.
    for _attempt in range(3):
        s1 = _Layout()
        tables: list[str] = []
        for k in range(n_tables):
            last = k == n_tables - 1 and n_tables > 2
            kind = "table_3" if last else chair_tables[int(rng.integers(len(chair_tables)))]
            reach = object_type(kind).footprint_radius + (0.75 if kind != "table_3" else 0.1)
            spot = _spot(s1, room, rng, reach, margin=IDENTITY_MARGIN - 0.4)
            if spot is None:
                continue
            yaw = float(rng.choice([0.0, math.pi / 2])) + float(rng.uniform(-0.1, 0.1))
            tables.append(s1.add(kind, spot[0], spot[1], yaw))
            # Chairs stand round the table: reserve the ring by a stand-in radius as later spots are drawn.
        if len(tables) >= 2:
            break
        if spec.width is not None or spec.depth is not None:
            break  # a room the caller sized is not resized
        room = replace(room, width=room.width + 1.0, depth=room.depth + 1.0)
    if len(tables) < 2:
        raise SceneSpecError(
            f"identity scene seed {spec.seed}: room {room.width}×{room.depth} m holds fewer than 2 tables"
        )
    n_small = int(np.clip(round(target * 0.2), 3, 6))
    n_main = int(np.clip(round(target * 0.4), 5, 12))
    seats = [(t, seat) for t in tables if s1.items[t].type_name in _SEATS for seat in _SEATS[s1.items[t].type_name]]
    order = rng.permutation(len(seats))
    chosen = [seats[i] for i in order[: n_main + 2]]
    mains: list[str] = []
    others: list[str] = []
    for k, (table, seat) in enumerate(chosen):
        kind = other if k >= n_main else main
        (mains if kind == main else others).extend(s1.around_table(kind, table, [seat]))
    while len(others) < 2:  # too few seats: the pair of the other type stands free
        others.append(_add_at(s1, other, _spot(s1, room, rng, 0.35), rng))
    unique = _UNIQUE_FLOOR[int(rng.integers(len(_UNIQUE_FLOOR)))]
    leaver = _add_at(s1, unique, _spot(s1, room, rng, object_type(unique).footprint_radius), rng)
    mug = f"mug_{MUG_COLOURS[int(rng.integers(len(MUG_COLOURS)))]}"
    smalls = [mug, mug, f"book_{int(rng.integers(1, 5))}", "plant_1", mug, "book_1"][:n_small]
    small_keys = []
    for k, kind in enumerate(smalls):
        table = tables[k % len(tables)]
        half = _TABLE_LOCAL[s1.items[table].type_name]
        small_keys.append(
            s1.on(kind, table, rng.uniform(-half[0], half[0]), rng.uniform(-half[1], half[1]), rng.uniform(-3, 3))
        )
    sides = ["south", "north", "west", "east"]
    while len(s1.items) < target:
        if rng.random() < 0.5:
            side = sides[int(rng.integers(4))]
            length = room.width if side in ("south", "north") else room.depth
            s1.wall(f"picture_{int(rng.integers(1, 6))}", room, side, rng.uniform(0.8, length - 0.8))
            continue
        kind = ("lamp_1", "bin_1", main)[int(rng.integers(3))]
        spot = _spot(s1, room, rng, object_type(kind).footprint_radius)
        if spot is None:
            side = sides[int(rng.integers(4))]
            length = room.width if side in ("south", "north") else room.depth
            s1.wall(f"picture_{int(rng.integers(1, 6))}", room, side, rng.uniform(0.8, length - 0.8))
        else:
            key = _add_at(s1, kind, spot, rng)
            if kind == main:
                mains.append(key)

    # Session 2.
    s2 = _copy(s1)
    _jitter(s2, rng, keep_still=frozenset(tables))
    pick = [mains[i] for i in rng.permutation(len(mains))]
    swap_1 = (pick[0], pick[1])
    _swap(s2, *swap_1)
    removed_twin = pick[2]
    gone = s2.items[removed_twin]
    _remove(s2, removed_twin)
    twin_added = _add_at(s2, main, _spot(s2, room, rng, 0.35, away=(gone.x, gone.y, 2.5)), rng)
    left = s2.items[leaver]
    _remove(s2, leaver)
    moved = [small_keys[0]]
    _move_to_table(s2, rng, small_keys[0], tables)
    variant_1 = _add_at(s2, chair_type(design, colour, "part"), _spot(s2, room, rng, 0.35), rng)
    book = next((k for k in small_keys if s2.items[k].type_name.startswith("book_")), None)
    if book is not None:
        _remove(s2, book)
    s2.on(f"cup_{mug.partition('_')[2]}", tables[-1], 0.05, -0.05, 0.4)

    # Session 3.
    layouts = [s1, s2]
    walks = [Walk(perimeter_path(room, PATH_INSET)), _walk_ring(room, round(float(rng.uniform(0.9, 1.3)), 2), rng)]
    partial: int | None = None
    variant_2 = ""
    swap_2: tuple[str, str] | None = None
    if spec.sessions >= 3:
        s3 = _copy(s2)
        _jitter(s3, rng, keep_still=frozenset(tables))
        box: tuple[float, float, float, float] | None = None
        if rng.random() < 0.5:
            side = sides[int(rng.integers(4))]
            walk, box = _partial_walk(room, side, round(float(rng.uniform(0.55, 0.7)), 2))
            partial = 2
        else:
            walk = _walk_ring(room, round(float(rng.uniform(0.9, 1.3)), 2), rng)
        inner = None if box is None else (box[0] + 0.3, box[1] + 0.3, box[2] - 0.3, box[3] - 0.3)
        radius = object_type(left.type_name).footprint_radius
        spot = _spot(s3, room, rng, radius, away=(left.x, left.y, 1.5), within=inner)
        spot = spot or _spot(s3, room, rng, radius, within=inner) or _spot(s3, room, rng, radius)
        if spot is None:
            raise SceneSpecError(f"identity scene seed {spec.seed}: no spot for {leaver} to come back to")
        s3.items[leaver] = replace(left, x=spot[0], y=spot[1], yaw=float(rng.uniform(-math.pi, math.pi)))
        variant_2 = _add_at(
            s3,
            chair_type(design, colour, "detail"),
            _spot(s3, room, rng, 0.35, within=inner) or _spot(s3, room, rng, 0.35),
            rng,
        )
        second = next((k for k in small_keys[1:] if k in s3.items), None)
        if second is not None and _move_to_table(s3, rng, second, tables):
            moved.append(second)
        still = [k for k in pick[3:] if k in s3.items]
        if len(still) >= 2:
            swap_2 = (still[0], still[1])
            _swap(s3, *swap_2)
        layouts.append(s3)
        walks.append(walk)
    while len(layouts) < spec.sessions:
        layouts.append(
            evolve(layouts[-1], rng, room=room, removed=_removed(layouts), additions=1.0, margin=IDENTITY_MARGIN)
        )
        walks.append(_walk_ring(room, round(float(rng.uniform(0.9, 1.3)), 2), rng))
    layouts, walks = layouts[: spec.sessions], walks[: spec.sessions]
    scene = SceneSpec(
        name or f"identity_{spec.seed:03d}",
        room,
        perimeter_path(room, PATH_INSET),
        tuple(layout.resolved() for layout in layouts),
        spec.seed,
        walks=tuple(walks),
    )
    plan = IdentityPlan(
        main_type=main,
        variants=tuple(v for v in (variant_1, variant_2) if v),
        swapped=tuple(s for s in (swap_1, swap_2) if s is not None),
        twin_removed=removed_twin,
        twin_added=twin_added,
        leaver=leaver,
        moved_between_tables=tuple(moved),
        partial_session=partial,
    )
    return scene, plan

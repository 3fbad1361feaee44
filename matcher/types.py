"""Value types of the REACT matcher: what goes in (observations, the map state) and what comes out (a change set).

Everything here is a frozen dataclass over NumPy arrays; nothing knows about databases or networks. Identifiers
are strings: an observation's ``id`` is its node symbol inside one session (``"O(12)"``), an object's ``id`` is
its stable identity across sessions (a UUID string chosen by whoever stores it), a cluster's ``id`` likewise.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from enum import StrEnum
from numbers import Real

import numpy as np
from numpy.typing import NDArray

from matcher.errors import InvalidInputError

FloatArray = NDArray[np.float64]


class ObjectState(StrEnum):
    """Where an object of the map stands after the latest session that could have seen it."""

    PRESENT = "present"
    ABSENT = "absent"
    UNOBSERVED = "unobserved"


class DecisionKind(StrEnum):
    """The outcome recorded for one object or observation in a change set."""

    MATCHED = "matched"
    ABSENT = "absent"
    NEW = "new"
    UNOBSERVED = "unobserved"


@dataclass(frozen=True)
class BoundingBox:
    """Axis-aligned box; ``min`` and ``max`` have shape (3,).

    ``oriented_size`` (3,), when the mapper measured one, is the object's own box: the sides of its footprint
    rectangle turned with the object, then its height (a Hydra OBB's dimensions). Unlike the axis-aligned sides
    it does not change as the object turns, so a mug's handle shows in it at any yaw.
    """

    min: FloatArray
    max: FloatArray
    oriented_size: FloatArray | None = None


@dataclass(frozen=True)
class Observation:
    """One object node of one session.

    ``position`` has shape (3,). ``embedding`` has shape (d,): the element-wise median of the node's view
    embeddings, or None for sessions without images (then only class and travel distance decide).
    ``view_embeddings`` (k, d), optional, are the views themselves: react-sg's novelty cue compares them.
    """

    id: str
    semantic_label: str
    position: FloatArray
    embedding: FloatArray | None = None
    view_count: int = 1
    bbox: BoundingBox | None = None
    view_embeddings: FloatArray | None = None


@dataclass(frozen=True)
class MapObject:
    """One physical object of the map as it stands before a session is matched.

    ``position`` (3,) is the last known position; ``embedding`` (d,) the object's own node embedding from the
    last session that saw it (None when it was never seen with images). ``extent`` (3,) is the side lengths of
    its bounding box when last seen (None when no session gave one), ``oriented_size`` (3,) that box's own sides
    when the mapper measured them (``BoundingBox.oriented_size``); react-sg compares sizes with them.
    """

    id: str
    cluster_id: str
    semantic_label: str
    position: FloatArray
    state: ObjectState = ObjectState.PRESENT
    embedding: FloatArray | None = None
    view_count: int = 1
    extent: FloatArray | None = None
    oriented_size: FloatArray | None = None


def bbox_extent(box: BoundingBox | None) -> FloatArray | None:
    """The (3,) side lengths of an axis-aligned box (None without one): what ``MapObject.extent`` keeps."""
    if box is None:
        return None
    extent: FloatArray = np.asarray(box.max, dtype=np.float64) - np.asarray(box.min, dtype=np.float64)
    return extent


@dataclass(frozen=True)
class MapCluster:
    """An instance cluster of the map: identical-looking objects sharing attributes.

    ``embedding`` (d,) is the view-count-weighted mean of the members' embeddings (None without images).
    """

    id: str
    semantic_label: str
    embedding: FloatArray | None
    view_count: int


@dataclass(frozen=True)
class MapState:
    """The current map: every object ever seen (absent ones included) and the clusters they belong to."""

    objects: tuple[MapObject, ...] = ()
    clusters: tuple[MapCluster, ...] = ()


@dataclass(frozen=True)
class CoveredRegion:
    """The part of the map a session could have seen; objects outside it become *unobserved*, not absent.

    A point is covered when it lies inside any of ``boxes`` (closed, axis-aligned), inside any of ``polygons``
    (each shape (k, 2), a floor outline in x, y; even-odd rule) or within ``radius`` of any point of
    ``trajectory`` (shape (k, 3), the robot's path). ``planar`` makes box and trajectory tests ignore z, which is
    what a floor-plan region usually means; polygons always ignore z.
    """

    boxes: tuple[BoundingBox, ...] = ()
    trajectory: FloatArray | None = None
    radius: float = 0.0
    planar: bool = False
    polygons: tuple[FloatArray, ...] = ()

    def contains(self, points: FloatArray) -> NDArray[np.bool_]:
        """Which of ``points`` (shape (n, 3)) are covered; returns shape (n,)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        axes = 2 if self.planar else 3
        inside = np.zeros(pts.shape[0], dtype=bool)
        for box in self.boxes:
            lo = np.asarray(box.min, dtype=np.float64)[:axes]
            hi = np.asarray(box.max, dtype=np.float64)[:axes]
            inside |= np.all((pts[:, :axes] >= lo) & (pts[:, :axes] <= hi), axis=1)
        if self.trajectory is not None and len(self.trajectory) > 0 and self.radius > 0:
            # Imported here so that building a region stays cheap; cdist is only needed for the test.
            from scipy.spatial.distance import cdist

            path = np.asarray(self.trajectory, dtype=np.float64).reshape(-1, 3)
            near = cdist(pts[:, :axes], path[:, :axes]).min(axis=1) <= self.radius
            inside |= near
        for polygon in self.polygons:
            inside |= _inside_polygon(pts[:, :2], np.asarray(polygon, dtype=np.float64).reshape(-1, 2))
        return inside


def _inside_polygon(xy: FloatArray, polygon: FloatArray) -> NDArray[np.bool_]:
    """Even-odd rule: a point is inside when a ray to +x crosses the outline an odd number of times."""
    inside = np.zeros(xy.shape[0], dtype=bool)
    ring = np.vstack([polygon, polygon[:1]])
    for (x0, y0), (x1, y1) in itertools.pairwise(ring):
        crosses = (y0 > xy[:, 1]) != (y1 > xy[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = x0 + (xy[:, 1] - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (xy[:, 0] < x_at)
    return inside


class MatchMethod(StrEnum):
    """Which matcher runs: the paper's REACT exactly, or REACT with this project's extra cues."""

    PAPER = "paper"
    REACT_SG = "react-sg"


@dataclass(frozen=True)
class MatchParameters:
    """Tunable parameters of one matching run; recorded with the change set so a decision can be audited.

    ``visual_threshold`` is γ, the largest visual difference ``V = ||f_k - f_l||`` for two clusters (or, in the
    greedy baseline, two nodes) to count as the same kind of object. It depends on the embedding model: the
    paper used 1.0-2.5. ``max_travel_distance`` (metres) forbids any match that would have the object travel
    farther. ``planar`` measures Euclidean travel in the xy plane only (useful when z is noisy).

    ``method`` picks the algorithm. ``"paper"`` is the paper's method exactly and ignores the two cues below.
    ``"react-sg"`` (the default) adds those that are switched on. Here every cue is off by default, so that
    the library's plain call is REACT; the service turns on whitening and the large objects' cost
    (``service.settings.MatchingSettings``, chosen on the identity benchmark's tuning scenes), while the size
    cue and novelty stay off (they did not help, and a size gate risks splitting one object whose boxes a
    robot saw from different sides; docs/evaluation.md):

    - ``unmatched_cost`` (metres, None: off): what leaving an object Absent costs, and likewise an observation
      New, in the travel assignment (dummy rows and columns). A pair is kept only when its travel distance is
      less than the two together, so a twin removed and another added far away is Absent + New, not one long
      move. ``unmatched_cost_by_class`` overrides it per semantic class (pairs ``(label, metres)``), and
      ``unmatched_cost_large`` sets it for every class of *large* objects, label-free: a class whose boxes'
      largest side (the median over the map's and the session's objects of that class) is at least
      ``large_extent`` metres. Furniture jitters where it stands while cups and books travel between tables,
      so the cost is for the classes whose far moves are rather a twin removed and another added. An object
      already absent that is the only one of its kind on both sides is exempt: it left, so it may come back
      anywhere, and no twin is there to have been replaced.
    - ``size_tolerance`` (relative, None: off): observations and objects whose bounding boxes differ by more
      than this (height, and the yaw-invariant bounds on the footprint an axis-aligned box allows) are never
      the same object, never one instance cluster, and session and map clusters of different sizes never match.
    - ``novelty_ratio`` (None: off): inside a session cluster of at least three observations with view
      embeddings, each member's *view novelty* is the median, over its views, of the distance to the nearest
      view of any other member. Views of identical objects seen from one side are near duplicates, so this
      ignores viewpoint, which node medians do not. A member whose novelty exceeds ``novelty_ratio`` times
      the cluster's median novelty is a variant: it leaves the cluster and is matched on its own.
    - ``whitening`` (a regulariser > 0, None: off) with ``calibrated_threshold`` (γ in units of σ): every
      embedding, the map's included, is compared after *viewpoint whitening* (``matcher.whitening``): the
      scatter of each node's views around the node's mean, pooled over the session, is what viewpoint adds,
      and it is whitened away (each eigenvalue plus ``whitening`` times their mean); distances are then divided
      by the session's split-half spread σ, and γ is ``calibrated_threshold`` (``visual_threshold`` when that
      is None) in those units. Needs the session's view embeddings; without them (or with too few views to
      measure σ) the match runs on raw embeddings and ``visual_threshold``. The change set records σ
      (``visual_scale``), and every V it reports is in units of σ.
    - ``in_place_radius`` (metres, None: off) with ``in_place_factor``: after the steps above, an observation
      left over that stands within the radius of a free, present object of its class and looks like it (object
      embedding, not cluster) within ``in_place_factor`` times γ is that object. Medians of views from other
      sides can put an object that never moved just beyond γ of its cluster (a table, a bin by the wall); travel
      says it stayed. Pairs are assigned by least total travel, as inside clusters. With
      ``in_place_size_tolerance`` (relative) both boxes must be known and agree within it (as for
      ``size_tolerance``): an object replaced where it stood by another of its class but of another size (a
      bed for a lower one) is not the old one.
    - ``rematch_factor`` (None: off): last, an observation still left over is a free object of its class whose
      own embedding is within ``rematch_factor`` times γ of its own, by least total travel with boxes agreeing
      within ``size_tolerance``: for classes without an Absent/New cost any free object (present, absent or
      unobserved), then for every class, at any travel, an absent object that is the observation's nearest
      look-alike among all objects of its class (taken ones included). One session's clustering can split
      identical objects into map clusters of their own (two mugs seen from different sides), and cluster
      matching is one-to-one, so a mug that moved to another table can be left without its old object, which
      another cluster holds; a unique object that left and came back is the same case. Large classes get no
      first pass: their objects jitter where they stand (the in-place rematch), and a look-alike a metre from a
      free one is rather a replacement.
    """

    visual_threshold: float = 1.0
    max_travel_distance: float | None = None
    planar: bool = False
    method: MatchMethod = MatchMethod.REACT_SG
    # Off here; the service's settings choose which are on (docs/evaluation.md, "The default").
    unmatched_cost: float | None = None
    unmatched_cost_by_class: tuple[tuple[str, float], ...] = ()
    unmatched_cost_large: float | None = None
    large_extent: float = 0.5
    size_tolerance: float | None = None
    novelty_ratio: float | None = None
    whitening: float | None = None
    calibrated_threshold: float | None = None
    in_place_radius: float | None = None
    in_place_factor: float = 1.2
    in_place_size_tolerance: float | None = 0.2
    rematch_factor: float | None = None

    def __post_init__(self) -> None:
        # Parameters arrive from settings files and HTTP requests: refuse bad ones here, once, so the core
        # can trust them.
        gamma = self.visual_threshold
        if not isinstance(gamma, Real) or not math.isfinite(gamma) or gamma < 0:
            raise InvalidInputError(f"visual_threshold must be a finite number >= 0, got {gamma!r}")
        gate = self.max_travel_distance
        if gate is not None and (not isinstance(gate, Real) or math.isnan(gate) or gate <= 0):
            raise InvalidInputError(f"max_travel_distance must be a number > 0 or None, got {gate!r}")
        try:
            object.__setattr__(self, "method", MatchMethod(self.method))
        except ValueError:
            choices = ", ".join(repr(m.value) for m in MatchMethod)
            raise InvalidInputError(f"method must be one of {choices}, got {self.method!r}") from None
        for name, cost in (
            ("unmatched_cost", self.unmatched_cost),
            ("unmatched_cost_large", self.unmatched_cost_large),
            ("large_extent", self.large_extent),
            ("size_tolerance", self.size_tolerance),
            ("novelty_ratio", self.novelty_ratio),
            ("whitening", self.whitening),
            ("calibrated_threshold", self.calibrated_threshold),
            ("in_place_radius", self.in_place_radius),
            ("in_place_factor", self.in_place_factor),
            ("in_place_size_tolerance", self.in_place_size_tolerance),
            ("rematch_factor", self.rematch_factor),
        ):
            if cost is not None and (not isinstance(cost, Real) or not math.isfinite(cost) or cost <= 0):
                raise InvalidInputError(f"{name} must be a finite number > 0 or None, got {cost!r}")
        for entry in self.unmatched_cost_by_class:
            label, cost = entry if isinstance(entry, tuple) and len(entry) == 2 else (None, None)
            if not isinstance(label, str) or not isinstance(cost, Real) or not math.isfinite(cost) or cost <= 0:
                raise InvalidInputError(f"unmatched_cost_by_class entries must be (label, metres > 0), got {entry!r}")
        if self.novelty_ratio is not None and self.novelty_ratio <= 1:
            # At or below 1 the median member itself would count as a variant.
            raise InvalidInputError(f"novelty_ratio must be > 1 or None, got {self.novelty_ratio!r}")

    @property
    def paper(self) -> bool:
        """True when the paper's method runs exactly, without this project's cues."""
        return self.method == MatchMethod.PAPER

    def unmatched_cost_for(self, semantic_label: str, extent: float | None = None) -> float | None:
        """The Absent (or New) cost of one class in react-sg mode; None when the cue is off or in paper mode.

        ``extent`` is the class's typical largest box side (metres; None: unknown), which decides whether
        ``unmatched_cost_large`` applies. A cost named for the class wins over both.
        """
        if self.paper:
            return None
        for label, cost in self.unmatched_cost_by_class:
            if label == semantic_label:
                return float(cost)
        if self.unmatched_cost_large is not None and extent is not None and extent >= self.large_extent:
            return float(self.unmatched_cost_large)
        return None if self.unmatched_cost is None else float(self.unmatched_cost)

    def size_tolerance_in_use(self) -> float | None:
        """The size tolerance react-sg applies; None when the cue is off or in paper mode."""
        return None if self.paper or self.size_tolerance is None else float(self.size_tolerance)

    def whitening_in_use(self) -> float | None:
        """The whitening regulariser react-sg applies; None when the cue is off or in paper mode."""
        return None if self.paper or self.whitening is None else float(self.whitening)

    def in_place_radius_in_use(self) -> float | None:
        """The radius of react-sg's in-place rematch; None when the cue is off or in paper mode."""
        return None if self.paper or self.in_place_radius is None else float(self.in_place_radius)

    def rematch_factor_in_use(self) -> float | None:
        """The look factor of react-sg's last rematch; None when it is off or in paper mode."""
        return None if self.paper or self.rematch_factor is None else float(self.rematch_factor)

    def novelty_ratio_in_use(self) -> float | None:
        """The novelty ratio react-sg applies; None when the cue is off or in paper mode."""
        return None if self.paper or self.novelty_ratio is None else float(self.novelty_ratio)


@dataclass(frozen=True)
class Match:
    """An observation recognised as an existing object (it may have moved)."""

    observation_id: str
    object_id: str
    travel_distance: float
    visual_distance: float | None


@dataclass(frozen=True)
class NewObject:
    """An observation that starts a new object; it joins the cluster named by ``cluster_key``."""

    observation_id: str
    cluster_key: str


@dataclass(frozen=True)
class ClusterUpdate:
    """One session cluster after matching, and what it does to the map's clusters.

    ``key`` is the map cluster id when the session cluster matched one (``map_cluster_id`` is then the same),
    otherwise a fresh key such as ``"new:3"`` for a cluster the store must create. ``embedding`` (d,) and
    ``view_count`` are the cluster's values after this session (weighted mean of old and new members).
    """

    key: str
    map_cluster_id: str | None
    semantic_label: str
    observation_ids: tuple[str, ...]
    embedding: FloatArray | None
    view_count: int
    visual_distance: float | None


@dataclass(frozen=True)
class Decision:
    """One audited decision: what was decided for which observation/object, and the numbers behind it.

    The last four fields are react-sg's cues (None in paper mode, or where the cue had nothing to compare):
    ``size_difference`` is the relative size mismatch between the observation and the object (matched) or the
    nearest candidate turned down (new); ``unmatched_cost`` the Absent (or New) cost its assignment used;
    ``nearest_travel_distance`` how far the nearest candidate object was for an observation left new; and
    ``novelty`` the observation's view novelty over its session cluster's median (see ``MatchParameters``).
    """

    kind: DecisionKind
    observation_id: str | None
    object_id: str | None
    visual_distance: float | None = None
    travel_distance: float | None = None
    cost: float | None = None
    reason: str = ""
    size_difference: float | None = None
    unmatched_cost: float | None = None
    nearest_travel_distance: float | None = None
    novelty: float | None = None


@dataclass(frozen=True)
class ChangeSet:
    """The result of matching one session against the map: Matched, Absent, New (and Unobserved).

    ``cluster_merges`` lists ``(absorbed_cluster_id, into_cluster_id)`` pairs of map clusters that the session
    showed to be the same kind of object.

    ``absent`` and ``unobserved`` list state *changes* only: an object already absent that is still not seen
    is not listed again, and an object outside the covered region goes from present to unobserved (an absent
    or unobserved object outside it keeps its state). ``matched`` and ``new`` together hold every observation
    of the session exactly once. ``max_travel_distance`` is the gate the run used (None: no gate).
    ``visual_scale`` is σ when react-sg's viewpoint whitening ran (then ``visual_threshold`` and every V are
    whitened distances in units of σ; ``MatchParameters.whitening``), None when V is the raw distance.
    """

    matched: tuple[Match, ...]
    absent: tuple[str, ...]
    new: tuple[NewObject, ...]
    unobserved: tuple[str, ...]
    clusters: tuple[ClusterUpdate, ...]
    visual_threshold: float
    cluster_merges: tuple[tuple[str, str], ...] = ()
    decisions: tuple[Decision, ...] = field(default=())
    max_travel_distance: float | None = None
    visual_scale: float | None = None

    @property
    def total_travel_distance(self) -> float:
        """ΣD of the paper: the summed travel distance of all matched objects."""
        return float(sum(m.travel_distance for m in self.matched))

"""Value types of the REACT matcher: what goes in (observations, the map state) and what comes out (a change set).

Everything here is a frozen dataclass over NumPy arrays; nothing knows about databases or networks. Identifiers
are strings: an observation's ``id`` is its node symbol inside one session (``"O(12)"``), an object's ``id`` is
its stable identity across sessions (a UUID string chosen by whoever stores it), a cluster's ``id`` likewise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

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
    """Axis-aligned box; ``min`` and ``max`` have shape (3,)."""

    min: FloatArray
    max: FloatArray


@dataclass(frozen=True)
class Observation:
    """One object node of one session.

    ``position`` has shape (3,). ``embedding`` has shape (d,): the element-wise median of the node's view
    embeddings, or None for sessions without images (then only class and travel distance decide).
    """

    id: str
    semantic_label: str
    position: FloatArray
    embedding: FloatArray | None = None
    view_count: int = 1
    bbox: BoundingBox | None = None


@dataclass(frozen=True)
class MapObject:
    """One physical object of the map as it stands before a session is matched.

    ``position`` (3,) is the last known position; ``embedding`` (d,) the object's own node embedding from the
    last session that saw it (None when it was never seen with images).
    """

    id: str
    cluster_id: str
    semantic_label: str
    position: FloatArray
    state: ObjectState = ObjectState.PRESENT
    embedding: FloatArray | None = None
    view_count: int = 1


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
    """One audited decision: what was decided for which observation/object, and the numbers behind it."""

    kind: DecisionKind
    observation_id: str | None
    object_id: str | None
    visual_distance: float | None = None
    travel_distance: float | None = None
    cost: float | None = None
    reason: str = ""


@dataclass(frozen=True)
class ChangeSet:
    """The result of matching one session against the map: Matched, Absent, New (and Unobserved).

    ``cluster_merges`` lists ``(absorbed_cluster_id, into_cluster_id)`` pairs of map clusters that the session
    showed to be the same kind of object.
    """

    matched: tuple[Match, ...]
    absent: tuple[str, ...]
    new: tuple[NewObject, ...]
    unobserved: tuple[str, ...]
    clusters: tuple[ClusterUpdate, ...]
    visual_threshold: float
    cluster_merges: tuple[tuple[str, str], ...] = ()
    decisions: tuple[Decision, ...] = field(default=())

    @property
    def total_travel_distance(self) -> float:
        """ΣD of the paper: the summed travel distance of all matched objects."""
        return float(sum(m.travel_distance for m in self.matched))

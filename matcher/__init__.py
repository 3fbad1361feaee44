"""REACT matcher: pure clustering, cluster matching and travel-distance assignment (numpy + scipy only).

Torch lives only in ``matcher.embedding``; importing this package must not pull it in.
"""

from matcher.types import (
    BoundingBox,
    ChangeSet,
    ClusterUpdate,
    Decision,
    DecisionKind,
    MapCluster,
    MapObject,
    MapState,
    Match,
    NewObject,
    Observation,
    ObjectState,
)

__all__ = [
    "BoundingBox",
    "ChangeSet",
    "ClusterUpdate",
    "Decision",
    "DecisionKind",
    "MapCluster",
    "MapObject",
    "MapState",
    "Match",
    "NewObject",
    "ObjectState",
    "Observation",
]

"""REACT matcher: pure clustering, cluster matching and travel-distance assignment (numpy + scipy only).

Torch lives only in ``matcher.embedding``; importing this package must not pull it in (nor matplotlib,
networkx or PyYAML, which the few functions that need them import when called).

Where things are: ``clustering`` (instance clusters), ``matching`` (a session against the map),
``assignment`` (gated linear sum assignment), ``geometry`` (the size cue), ``travel`` (D: Euclidean or places
graph), ``greedy`` (the paper's baseline), ``map_update`` (apply a change set in memory), ``evaluation``
and ``ground_truth`` (the paper's metrics), ``synthetic`` (scenes with known truth), ``embeddings`` (median /
weighted mean).
"""

from matcher.assignment import assign_pairs, assign_sparse
from matcher.clustering import ObservationCluster, cluster_embeddings, cluster_observations
from matcher.embeddings import median_embedding, weighted_mean_embedding
from matcher.errors import InvalidInputError, MatcherError
from matcher.evaluation import (
    SWEEP_THRESHOLDS,
    SessionScore,
    SetScore,
    SweepPoint,
    format_sweep_table,
    match_with,
    plot_sweep,
    score_instances,
    score_reference,
    sweep_visual_threshold,
)
from matcher.greedy import greedy_match_session
from matcher.ground_truth import (
    InstanceTruth,
    ReferenceGroundTruth,
    dump_instance_truth,
    load_instance_truth,
    load_reference_ground_truth,
    parse_instance_truth,
    parse_reference_ground_truth,
)
from matcher.map_update import apply_to_map_state, build_map_state
from matcher.matching import match_session
from matcher.synthetic import SyntheticScene, scene_from_reference_ground_truth
from matcher.travel import EuclideanTravel, PlacesGraph, TravelMetric
from matcher.types import (
    BoundingBox,
    ChangeSet,
    ClusterUpdate,
    CoveredRegion,
    Decision,
    DecisionKind,
    MapCluster,
    MapObject,
    MapState,
    Match,
    MatchMethod,
    MatchParameters,
    NewObject,
    ObjectState,
    Observation,
    bbox_extent,
)

__all__ = [
    "SWEEP_THRESHOLDS",
    "BoundingBox",
    "ChangeSet",
    "ClusterUpdate",
    "CoveredRegion",
    "Decision",
    "DecisionKind",
    "EuclideanTravel",
    "InstanceTruth",
    "InvalidInputError",
    "MapCluster",
    "MapObject",
    "MapState",
    "Match",
    "MatchMethod",
    "MatchParameters",
    "MatcherError",
    "NewObject",
    "ObjectState",
    "Observation",
    "ObservationCluster",
    "PlacesGraph",
    "ReferenceGroundTruth",
    "SessionScore",
    "SetScore",
    "SweepPoint",
    "SyntheticScene",
    "TravelMetric",
    "apply_to_map_state",
    "assign_pairs",
    "assign_sparse",
    "bbox_extent",
    "build_map_state",
    "cluster_embeddings",
    "cluster_observations",
    "dump_instance_truth",
    "format_sweep_table",
    "greedy_match_session",
    "load_instance_truth",
    "load_reference_ground_truth",
    "match_session",
    "match_with",
    "median_embedding",
    "parse_instance_truth",
    "parse_reference_ground_truth",
    "plot_sweep",
    "scene_from_reference_ground_truth",
    "score_instances",
    "score_reference",
    "sweep_visual_threshold",
    "weighted_mean_embedding",
]

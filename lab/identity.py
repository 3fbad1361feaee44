"""The held-out identity benchmark: scenes of the identity family, run through what the service does, scored.

Seeds are fixed here, before any tuning: :data:`TUNING_SEEDS` are for choosing anything, :data:`HELDOUT_SEEDS`
only for reporting. A scene of the family (``lab.sim.scenes.identity_scene``) has three sessions with
near-identical variants appearing late, twins removed and added elsewhere, swaps of identical objects, an
object that leaves and comes back elsewhere, small objects changing tables and, in about half the scenes, a
last session that maps only part of the room.

What runs, per scene and per method, is what the service does to a map's sessions: every view embedded with
one model (cached per render and model), node embedding = median of its views, session 1 matched against an
empty map (all New) and applied with ``matcher.apply_to_map_state``, then session 2 against that map, applied,
then session 3. A *method* is a name and a function from one session's :class:`SessionInput` (per-view
embeddings and camera poses included) and the :class:`MapSoFar` to a change set, so a new matcher plugs in
without touching the scoring. The paper's method (:func:`paper_method`) is the baseline.

Scoring, per session against the map before it (``score_session``):

* *type level* with the reference evaluator's counting (``matcher.score_reference``): map objects in play
  (not already absent, inside the covered region, or seen again) against the session's nodes, clustered by
  object type; ``F1_all`` pools Matched, New and Absent;
* *instance level*: a pair is right when the map object is the same physical object as the node. A pair
  between two truly identical objects that are both in the room is a swap no observer can tell: it is left
  out of pair accuracy and counted apart. A pair across types, to a removed object, or of a new object counts
  as wrong, and so does a true pair left unmatched. Absent is scored on objects inside the covered region
  only (outside it the session cannot know); an object that is still in the room but unmapped, marked absent,
  is wrong;
* ΣD against the true ΣD (each object's last sighting to its node, straight line).
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from lab.evaluation import session_places
from lab.sim.output import SimulatedScene, cache_key, simulate_scene
from lab.sim.robot import RobotSettings
from lab.sim.scenes import REPLICAS, GeneratorSpec, SceneSpec, identity_scene, replica
from matcher import (
    BoundingBox,
    ChangeSet,
    CoveredRegion,
    MapObject,
    MapState,
    Match,
    MatchMethod,
    MatchParameters,
    NewObject,
    ObjectState,
    Observation,
    PlacesGraph,
    ReferenceGroundTruth,
    SessionScore,
    SetScore,
    apply_to_map_state,
    match_session,
    median_embedding,
    score_reference,
)
from react_sg_client.session import SessionData
from service.convert import matcher_region, region_json

if TYPE_CHECKING:
    from matcher.embedding import Embedder

logger = logging.getLogger(__name__)

Float32Array = NDArray[np.float32]

#: Seeds for choosing anything (thresholds, weights, designs). Fixed before any tuning.
TUNING_SEEDS = range(0, 100)
#: Seeds whose scenes are only ever reported on. Fixed before any tuning; disjoint from TUNING_SEEDS.
HELDOUT_SEEDS = range(1000, 1100)
SETS: Mapping[str, range] = {"tuning": TUNING_SEEDS, "heldout": HELDOUT_SEEDS}
#: A benchmark scene: a seed of the identity family, or the name of one of the paper's four replicas (which
#: the settings must keep at F1 = 1, so they run through the same methods; they are neither set).
Scene = int | str
SET_NAMES: tuple[str, ...] = (*SETS, "replicas")
DEFAULT_SCENES = 20
#: Objects in session 1 of each benchmark scene, and sessions per scene.
SCENE_OBJECTS = 20
SCENE_SESSIONS = 3
#: γ of the paper baseline: the service's default γ of new maps when this benchmark was written (0.38). Kept
#: here as a constant so the baseline does not drift when the service's default changes.
PAPER_GAMMA = 0.38
#: The fixed γ grid: 0 to 0.8 in steps of 0.02 (41 values; node distances of L2-normalised views lie in [0, 2]).
GAMMA_GRID: tuple[float, ...] = tuple(round(0.02 * k, 2) for k in range(41))
#: The issue's goals on the held-out set.
GOAL_PAIR_ACCURACY = 0.98
GOAL_NEW_F1 = 0.95
GOAL_ABSENT_F1 = 0.95
GOAL_F1_ALL = 0.99
#: Bump when view embeddings are computed or stored differently.
VIEW_CACHE_VERSION = 1


def scene_spec(seed: Scene) -> SceneSpec:
    """The benchmark scene of ``seed``: the identity family, :data:`SCENE_OBJECTS` objects, 3 sessions; or, for
    a replica's name (:data:`lab.sim.scenes.REPLICAS`), that replica's two sessions."""
    if isinstance(seed, str):
        if seed not in REPLICAS:
            raise ValueError(f"scene must be a seed or one of {', '.join(REPLICAS)}, got {seed!r}")
        return replica(seed, sessions=2)
    return identity_scene(GeneratorSpec(objects=SCENE_OBJECTS, sessions=SCENE_SESSIONS, seed=seed, family="identity"))


def seeds_of(set_name: str, scenes: int) -> list[Scene]:
    """The first ``scenes`` seeds of ``tuning`` or ``heldout``; for ``replicas``, the four replicas (at most)."""
    if set_name == "replicas":
        replicas: list[Scene] = list(REPLICAS)
        return replicas[: max(1, scenes)]
    if set_name not in SETS:
        raise ValueError(f"set must be one of {', '.join(SET_NAMES)}, got {set_name!r}")
    seeds = SETS[set_name]
    if not 1 <= scenes <= len(seeds):
        raise ValueError(f"scenes must be 1..{len(seeds)}, got {scenes}")
    return list(seeds[:scenes])


# --- what a method sees ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SessionInput:
    """One session as the service holds it once embedded.

    ``data`` has the frames (camera poses ``world_T_camera``, intrinsics) and the object layer (bounding boxes,
    views). ``observations`` are what the service hands the matcher: node embedding = median of the views.
    ``view_embeddings[symbol]`` is (v, d) float32, one row per view of the node that has pixels, in the node's
    view order; ``view_frames[symbol]`` the frame id of each row.
    """

    index: int
    data: SessionData
    observations: tuple[Observation, ...]
    view_embeddings: Mapping[str, Float32Array]
    view_frames: Mapping[str, tuple[int, ...]]
    covered_region: CoveredRegion | None
    travel: PlacesGraph | None


@dataclass(frozen=True)
class MapSoFar:
    """The map before a session: its state, and every earlier session with its change set.

    ``sightings[object_id]`` lists ``(session index, symbol)`` of every node the map took for that object,
    oldest first, so a method can reach any object's earlier views and poses.
    """

    state: MapState
    sessions: tuple[SessionInput, ...] = ()
    change_sets: tuple[ChangeSet, ...] = ()
    sightings: Mapping[str, tuple[tuple[int, str], ...]] = field(default_factory=dict)


MatchFunction = Callable[[SessionInput, MapSoFar], ChangeSet]


@dataclass(frozen=True)
class Method:
    """A matcher under test: a name, its match function, and (optionally) the same method at any γ for the sweep."""

    name: str
    match: MatchFunction
    at_gamma: Callable[[float], MatchFunction] | None = None


def _paper_match(gamma: float) -> MatchFunction:
    params = MatchParameters(visual_threshold=gamma, method=MatchMethod.PAPER)

    def match(session: SessionInput, so_far: MapSoFar) -> ChangeSet:
        # Straight-line travel (no places graph); the covered region is passed, as the service passes it.
        return match_session(session.observations, so_far.state, params, covered_region=session.covered_region)

    return match


def paper_method(gamma: float = PAPER_GAMMA) -> Method:
    """The paper's REACT: median of views, fixed γ, straight-line travel (``matcher.match_session``)."""
    return Method("paper", _paper_match(gamma), at_gamma=_paper_match)


def with_views(session: SessionInput) -> list[Observation]:
    """The session's observations with their view embeddings, as the service hands them to react-sg."""
    out = []
    for o in session.observations:
        stack = session.view_embeddings.get(o.id)
        views = None if stack is None or o.embedding is None else np.asarray(stack, dtype=np.float64)
        out.append(replace(o, view_embeddings=views))
    return out


def _react_sg_match(params: MatchParameters) -> MatchFunction:
    def match(session: SessionInput, so_far: MapSoFar) -> ChangeSet:
        return match_session(with_views(session), so_far.state, params, covered_region=session.covered_region)

    return match


def react_sg_method(params: MatchParameters | None = None) -> Method:
    """react-sg at ``params``, by default the service's: its matching settings at the γ of new maps.

    With viewpoint whitening on, γ is the calibrated one, in units of σ: the sweep varies it over the grid
    scaled by 1/0.4 (so the grid's 0.5 is 1.25 σ); otherwise the sweep varies γ itself.
    """
    if params is None:
        from service.settings import Settings

        service = Settings()
        params = replace(service.matching.parameters(), visual_threshold=service.default_visual_threshold)
    base = params

    def at_gamma(gamma: float) -> MatchFunction:
        if base.whitening is not None and base.calibrated_threshold is not None:
            return _react_sg_match(replace(base, calibrated_threshold=max(gamma, 0.01) / 0.4))
        return _react_sg_match(replace(base, visual_threshold=gamma))

    return Method("react-sg default", _react_sg_match(base), at_gamma=at_gamma)


#: The methods the benchmark runs, by name; the first is the baseline. Add a matcher here to benchmark it.
METHODS: dict[str, Callable[[], Method]] = {
    "paper": paper_method,
    "react-sg default": react_sg_method,
}
BASELINE = "paper"


# --- scenes: render, embed, load -------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneTruth:
    """Ground truth of a scene: per session which node is which instance, and which instances are in the room.

    ``present[i]`` holds every instance placed in session ``i``, mapped or not (outside a partial session's
    region, or never seen well enough); ``types`` gives each instance's type (identical objects share one).
    """

    scene: str
    identities: tuple[Mapping[str, str], ...]
    present: tuple[frozenset[str], ...]
    types: Mapping[str, str]


@dataclass(frozen=True)
class PreparedScene:
    """A benchmark scene ready to match: its sessions as the service holds them, and its truth."""

    seed: Scene
    name: str
    sessions: tuple[SessionInput, ...]
    truth: SceneTruth
    views_embedded: int
    embed_seconds: float
    model_id: str = ""


def _usable_views(data: SessionData) -> dict[str, list[int]]:
    """Per node, the indices of its views that have pixels (the ones the service embeds)."""
    return {obj.symbol: [i for i, v in enumerate(obj.views) if v.pixel_count > 0] for obj in data.objects}


def _grouped(symbols: Sequence[str], rows: NDArray[Any]) -> dict[str, Float32Array]:
    """Rows of view embeddings grouped by node symbol, in order: symbol -> (v, d) float32."""
    grouped: dict[str, list[NDArray[Any]]] = {}
    for symbol, row in zip(symbols, rows, strict=True):
        grouped.setdefault(symbol, []).append(row)
    return {symbol: np.stack(r).astype(np.float32) for symbol, r in grouped.items()}


def embed_views_cached(
    scene: SimulatedScene,
    sessions: Sequence[SessionData],
    embedder: Embedder,
    *,
    render_key: str,
    cache_dir: Path,
) -> tuple[list[dict[str, Float32Array]], int, float]:
    """Every usable view of every session embedded once, read back from ``cache_dir`` on a re-run.

    Returns per session ``symbol -> (v, d)``, the number of views embedded now (0 when cached) and the seconds
    it took.
    """
    path = cache_dir / scene.directory.name / f"{embedder.model_id}-{render_key[:16]}-views-v{VIEW_CACHE_VERSION}.npz"
    if path.exists():
        with np.load(path) as stored:
            cached = [_grouped(stored[f"s{i}_symbols"].tolist(), stored[f"s{i}_emb"]) for i in range(len(sessions))]
        return cached, 0, 0.0
    started = time.perf_counter()
    out: list[dict[str, Float32Array]] = []
    arrays: dict[str, Any] = {}
    count = 0
    for i, data in enumerate(sessions):
        frames = {frame.id: frame.rgb for frame in data.frames}
        symbols: list[str] = []
        crops = []
        for obj in data.objects:
            for k in _usable_views(data)[obj.symbol]:
                view = obj.views[k]
                symbols.append(obj.symbol)
                crops.append((frames[view.frame_id], view.mask))
        vectors = embedder.embed_views(crops) if crops else np.empty((0, embedder.dim), dtype=np.float32)
        count += len(crops)
        arrays[f"s{i}_symbols"] = np.array(symbols, dtype=str)
        arrays[f"s{i}_emb"] = vectors
        out.append(_grouped(symbols, vectors))
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial.npz")
    np.savez(partial, **arrays)
    partial.replace(path)  # a run killed mid-write must not leave a cache that looks complete
    return out, count, time.perf_counter() - started


def session_input(index: int, data: SessionData, views: Mapping[str, Float32Array]) -> SessionInput:
    """A session as the service holds it once embedded: node embedding = median of its view embeddings."""
    observations = []
    usable = _usable_views(data)
    for obj in data.objects:
        stack = views.get(obj.symbol)
        # The service stores node embeddings as float32 and the matcher reads them back as float64.
        embedding = None if stack is None else median_embedding(stack).astype(np.float32).astype(np.float64)
        observations.append(
            Observation(
                id=obj.symbol,
                semantic_label=obj.semantic_label,
                position=np.asarray(obj.position, dtype=np.float64),
                embedding=embedding,
                view_count=max(1, len(usable[obj.symbol])),
                bbox=None
                if obj.bbox is None
                else BoundingBox(min=obj.bbox.min, max=obj.bbox.max, oriented_size=obj.bbox.oriented_size),
            )
        )
    frames = {obj.symbol: tuple(obj.views[k].frame_id for k in usable[obj.symbol]) for obj in data.objects}
    return SessionInput(
        index=index,
        data=data,
        observations=tuple(observations),
        view_embeddings=dict(views),
        view_frames=frames,
        covered_region=matcher_region(region_json(data.covered_region)),
        travel=session_places(data),
    )


def prepare_scene(
    seed: Scene,
    embedder: Embedder,
    *,
    sim_out: Path,
    cache_dir: Path,
    settings: RobotSettings | None = None,
    half_views: bool = False,
) -> PreparedScene:
    """Render (cached), embed every view (cached) and load the benchmark scene of ``seed``.

    ``half_views`` rounds every view embedding through float16 first, as the store keeps them (migration 0009).
    """
    settings = settings or RobotSettings()
    spec = scene_spec(seed)
    scene = simulate_scene(spec, sim_out, settings)
    data = scene.load_sessions()
    views, count, seconds = embed_views_cached(
        scene, data, embedder, render_key=cache_key(spec, settings), cache_dir=cache_dir
    )
    if half_views:
        views = [{k: v.astype(np.float16).astype(np.float32) for k, v in session.items()} for session in views]
    truth = SceneTruth(
        scene=spec.name,
        identities=tuple(dict(s) for s in scene.ground_truth.sessions),
        present=tuple(frozenset(p.instance for p in session) for session in spec.sessions),
        types={p.instance: p.type_name for session in spec.sessions for p in session},
    )
    return PreparedScene(
        seed=seed,
        name=spec.name,
        sessions=tuple(session_input(i, d, v) for i, (d, v) in enumerate(zip(data, views, strict=True))),
        truth=truth,
        views_embedded=count,
        embed_seconds=seconds,
        model_id=embedder.model_id,
    )


# --- scoring ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WrongPair:
    """A match that names the wrong physical object (or a true pair the method left unmatched)."""

    scene: str
    session: int
    observation: str
    instance: str
    object_id: str | None
    object_instance: str | None
    kind: str


@dataclass(frozen=True)
class SessionResult:
    """One session's change set against the map before it, scored both ways."""

    scene: str
    session: int
    reference: SessionScore
    instance: SessionScore
    pairs_right: int
    pairs_counted: int
    identical_swaps: int
    wrong: tuple[WrongPair, ...]
    travel: float
    true_travel: float
    #: The reference-counted scores of the true change set against the same map: the counting takes a twin
    #: removed and another added elsewhere (rightly Absent + New) for a move, so its ``F1_all`` is below 1.
    reference_ceiling: SessionScore | None = None

    @property
    def f1_all(self) -> float:
        """Reference-counted F1 of Matched, New and Absent pooled."""
        return self.reference.overall.f1


def score_session(
    change_set: ChangeSet,
    map_before: MapState,
    object_identity: Mapping[str, str],
    session: SessionInput,
    truth: SceneTruth,
    *,
    last_seen: Mapping[str, NDArray[np.float64]],
) -> SessionResult:
    """Score one session's change set (see the module docstring for what counts as right).

    ``object_identity`` gives each map object's instance (the instance whose node created it); ``last_seen``
    each instance's position at its latest sighting before this session (the true ΣD's starting points).
    """
    s = session.index
    seen = truth.identities[s]
    present = truth.present[s]
    positions = {o.id: o.position for o in session.observations}
    objects = {o.id: o for o in map_before.objects}
    objects_of: dict[str, list[str]] = {}
    for object_id in sorted(objects):
        objects_of.setdefault(object_identity[object_id], []).append(object_id)
    matched = {m.observation_id: m.object_id for m in change_set.matched}
    new_ids = {n.observation_id for n in change_set.new}

    right = counted = swaps = 0
    wrong: list[WrongPair] = []
    excluded: set[str] = set()  # observations in an identical swap
    true_pairs = predicted_wrong = 0
    for symbol in sorted(seen):
        instance = seen[symbol]
        has_object = instance in objects_of
        true_pairs += has_object
        target = matched.get(symbol)
        if target is None:
            if has_object:
                counted += 1
                wrong.append(WrongPair(truth.scene, s + 1, symbol, instance, None, None, "true pair left unmatched"))
            continue
        target_instance = object_identity[target]
        if target_instance == instance:
            right += 1
            counted += 1
            continue
        same_type = truth.types[target_instance] == truth.types[instance]
        if same_type and target_instance in present:
            swaps += 1
            excluded.add(symbol)
            continue
        counted += 1
        predicted_wrong += 1
        if not same_type:
            kind = "across types"
        elif not has_object:
            kind = "new object matched to a removed twin"
        else:
            kind = "to a removed object"
        wrong.append(WrongPair(truth.scene, s + 1, symbol, instance, target, target_instance, kind))

    matched_right_instances = {seen[o] for o, t in matched.items() if object_identity[t] == seen[o]}
    matched_objects = set(matched.values())
    region = session.covered_region
    ids = sorted(objects)
    # One inside test for all objects: a region's polygon can have many vertices.
    covered = dict.fromkeys(ids, True)
    if region is not None and ids:
        covered = dict(zip(ids, region.contains(np.array([objects[i].position for i in ids])).tolist(), strict=True))
    true_absent: set[str] = set()
    absent_excluded: set[str] = set()
    for object_id, obj in objects.items():
        if obj.state == ObjectState.ABSENT:
            continue
        instance = object_identity[object_id]
        if instance in matched_right_instances and object_id not in matched_objects:
            absent_excluded.add(object_id)  # a duplicate of an object found again
        elif instance not in present and not covered[object_id]:
            absent_excluded.add(object_id)  # removed, but where this session could not see
        elif instance not in present:
            true_absent.add(object_id)
    predicted_absent = set(change_set.absent) - absent_excluded
    true_new = {o for o, k in seen.items() if k not in objects_of} - excluded
    instance_score = SessionScore(
        matched=SetScore(right, predicted_wrong, true_pairs - right - sum(seen[o] in objects_of for o in excluded)),
        absent=_set_score(predicted_absent, true_absent),
        new=_set_score(new_ids - excluded, true_new),
        total_travel_distance=change_set.total_travel_distance,
    )

    reference = _reference_score(change_set, objects, object_identity, seen, present, covered, truth.types)
    ceiling = _reference_score(
        _true_change_set(objects, object_identity, seen, present, covered, positions),
        objects,
        object_identity,
        seen,
        present,
        covered,
        truth.types,
    )

    true_travel = 0.0
    for symbol, instance in seen.items():
        if instance in objects_of and instance in last_seen:
            true_travel += float(np.linalg.norm(positions[symbol] - last_seen[instance]))
    return SessionResult(
        scene=truth.scene,
        session=s + 1,
        reference=reference,
        instance=instance_score,
        pairs_right=right,
        pairs_counted=counted,
        identical_swaps=swaps,
        wrong=tuple(wrong),
        travel=change_set.total_travel_distance,
        true_travel=true_travel,
        reference_ceiling=ceiling,
    )


def _reference_score(
    change_set: ChangeSet,
    objects: Mapping[str, MapObject],
    object_identity: Mapping[str, str],
    seen: Mapping[str, str],
    present: frozenset[str],
    covered: Mapping[str, bool],
    types: Mapping[str, str],
) -> SessionScore:
    """Type level, reference counting: the map objects in play against the session's nodes, by type."""
    seen_instances = set(seen.values())
    matched_objects = {m.object_id for m in change_set.matched}
    in_play = {
        object_id
        for object_id, obj in objects.items()
        if (obj.state != ObjectState.ABSENT and covered[object_id])
        or object_identity[object_id] in seen_instances
        or object_id in matched_objects
    }
    clusters: dict[str, tuple[list[str], list[str]]] = {}
    for object_id in sorted(in_play):
        clusters.setdefault(types[object_identity[object_id]], ([], []))[0].append(object_id)
    for symbol in sorted(seen):
        clusters.setdefault(types[seen[symbol]], ([], []))[1].append(symbol)
    reference_truth = ReferenceGroundTruth(
        clusters={k: (tuple(old), tuple(new)) for k, (old, new) in sorted(clusters.items()) if old and new},
        old_num_nodes=len(in_play),
        new_num_nodes=len(seen),
    )
    outside_claims = [a for a in change_set.absent if a not in in_play]
    reference = score_reference(
        replace(change_set, absent=tuple(a for a in change_set.absent if a in in_play)), reference_truth
    )
    # An absence claimed outside what the session covered, of an object still in the room, is wrong.
    extra_fp = sum(1 for a in outside_claims if object_identity[a] in present)
    return replace(reference, absent=reference.absent + SetScore(0, extra_fp, 0))


def _true_change_set(
    objects: Mapping[str, MapObject],
    object_identity: Mapping[str, str],
    seen: Mapping[str, str],
    present: frozenset[str],
    covered: Mapping[str, bool],
    positions: Mapping[str, NDArray[np.float64]],
) -> ChangeSet:
    """The change set an observer who knew every identity would give against this map: each node matched to an
    object of its instance (the first by id when the map holds duplicates), the others New; Absent the objects
    not already absent, inside the covered region, whose instance left the room or was found in another."""
    object_of: dict[str, str] = {}
    for object_id in sorted(objects):
        object_of.setdefault(object_identity[object_id], object_id)
    matched = tuple(
        Match(
            symbol,
            object_of[instance],
            float(np.linalg.norm(positions[symbol] - objects[object_of[instance]].position)),
            None,
        )
        for symbol, instance in sorted(seen.items())
        if instance in object_of
    )
    new = tuple(NewObject(symbol, "truth") for symbol, instance in sorted(seen.items()) if instance not in object_of)
    taken = {m.object_id for m in matched}
    seen_instances = set(seen.values())
    absent = tuple(
        object_id
        for object_id, obj in sorted(objects.items())
        if object_id not in taken
        and obj.state != ObjectState.ABSENT
        and covered[object_id]
        and (object_identity[object_id] not in present or object_identity[object_id] in seen_instances)
    )
    return ChangeSet(matched, absent, new, (), (), 0.0)


def _set_score(predicted: set[str], truth: set[str]) -> SetScore:
    hits = len(predicted & truth)
    return SetScore(tp=hits, fp=len(predicted) - hits, fn=len(truth) - hits)


# --- the scene loop -----------------------------------------------------------------------------------------


def new_object_id(session_index: int) -> Callable[[Observation], str]:
    """How the benchmark names objects a session creates: ``s<session>:<symbol>`` (1-based session)."""
    return lambda obs: f"s{session_index + 1}:{obs.id}"


def run_scene(scene: PreparedScene, match: MatchFunction) -> list[SessionResult]:
    """Chain every session of ``scene`` through ``match`` and the in-memory map update; score sessions 2.. ."""
    so_far = MapSoFar(MapState())
    identity: dict[str, str] = {}
    last_seen: dict[str, NDArray[np.float64]] = {}
    results = []
    for session in scene.sessions:
        change_set = match(session, so_far)
        if session.index > 0:
            results.append(score_session(change_set, so_far.state, identity, session, scene.truth, last_seen=last_seen))
        seen = scene.truth.identities[session.index]
        name = new_object_id(session.index)
        by_id = {o.id: o for o in session.observations}
        sightings = {k: list(v) for k, v in so_far.sightings.items()}
        for item in change_set.new:
            object_id = name(by_id[item.observation_id])
            identity[object_id] = seen[item.observation_id]
            sightings[object_id] = [(session.index, item.observation_id)]
        for m in change_set.matched:
            sightings.setdefault(m.object_id, []).append((session.index, m.observation_id))
        for symbol, instance in seen.items():
            last_seen[instance] = by_id[symbol].position
        state = apply_to_map_state(so_far.state, session.observations, change_set, new_object_id=name)
        so_far = MapSoFar(
            state,
            (*so_far.sessions, session),
            (*so_far.change_sets, change_set),
            {k: tuple(v) for k, v in sightings.items()},
        )
    return results


# --- the report ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MethodReport:
    """One method over the whole set: pooled scores, per-scene pair accuracy, the sweep, wrong pairs."""

    name: str
    results: tuple[SessionResult, ...]
    #: γ of the grid at which every scored session of a scene has F1_all = 1, per scene (None: no sweep).
    perfect_gammas: Mapping[str, tuple[float, ...]] | None
    seconds: float

    def pooled(self, level: str) -> SessionScore:
        """``reference``, ``instance`` or ``reference_ceiling`` scores summed over every scored session."""
        scores = [score for r in self.results if (score := getattr(r, level)) is not None]
        total = SessionScore(SetScore(0, 0, 0), SetScore(0, 0, 0), SetScore(0, 0, 0), 0.0)
        for s in scores:
            total = SessionScore(
                total.matched + s.matched,
                total.absent + s.absent,
                total.new + s.new,
                total.total_travel_distance + s.total_travel_distance,
            )
        return total

    def scene_pair_accuracy(self) -> dict[str, float]:
        """Pair accuracy per scene, pooled over its sessions (1 where nothing was to be paired)."""
        right: Counter[str] = Counter()
        counted: Counter[str] = Counter()
        for r in self.results:
            right[r.scene] += r.pairs_right
            counted[r.scene] += r.pairs_counted
        return {scene: right[scene] / counted[scene] if counted[scene] else 1.0 for scene in sorted(counted)}

    @property
    def mean_pair_accuracy(self) -> float:
        """Mean over scenes of :meth:`scene_pair_accuracy`."""
        values = list(self.scene_pair_accuracy().values())
        return float(np.mean(values)) if values else math.nan

    @property
    def pooled_pair_accuracy(self) -> float:
        """Right pairs over counted pairs, all scenes together."""
        counted = sum(r.pairs_counted for r in self.results)
        return sum(r.pairs_right for r in self.results) / counted if counted else math.nan

    @property
    def wrong(self) -> tuple[WrongPair, ...]:
        """Every wrong pair and missed true pair."""
        return tuple(w for r in self.results for w in r.wrong)

    @property
    def wrong_pairs(self) -> int:
        """Matches naming the wrong object (missed true pairs not included)."""
        return sum(1 for w in self.wrong if w.object_id is not None)

    @property
    def identical_swaps(self) -> int:
        """Pairs between truly identical objects both in the room: left out of pair accuracy."""
        return sum(r.identical_swaps for r in self.results)

    @property
    def travel(self) -> tuple[float, float]:
        """(ΣD of the method, true ΣD), metres, over every scored session."""
        return sum(r.travel for r in self.results), sum(r.true_travel for r in self.results)

    def goals(self) -> list[tuple[str, float, float, bool]]:
        """(goal, measured, bar, met) for each of the issue's goals."""
        inst, ref = self.pooled("instance"), self.pooled("reference")
        rows = [
            ("mean pair accuracy", self.mean_pair_accuracy, GOAL_PAIR_ACCURACY),
            ("New F1 (instance)", inst.new.f1, GOAL_NEW_F1),
            ("Absent F1 (instance)", inst.absent.f1, GOAL_ABSENT_F1),
            ("F1_all (reference counting)", ref.overall.f1, GOAL_F1_ALL),
        ]
        return [(name, value, bar, value >= bar) for name, value, bar in rows]


def sweep_scene(scene: PreparedScene, at_gamma: Callable[[float], MatchFunction]) -> tuple[float, ...]:
    """The γ of :data:`GAMMA_GRID` at which every scored session of ``scene`` has F1_all = 1."""
    return tuple(gamma for gamma in GAMMA_GRID if all(r.f1_all == 1.0 for r in run_scene(scene, at_gamma(gamma))))


def run_benchmark(
    scenes: Sequence[PreparedScene], methods: Sequence[Method], *, sweep: bool = True
) -> list[MethodReport]:
    """Every method on every scene (and over the γ grid when the method offers one)."""
    reports = []
    for method in methods:
        started = time.perf_counter()
        results = [r for scene in scenes for r in run_scene(scene, method.match)]
        seconds = time.perf_counter() - started
        perfect = None
        if sweep and method.at_gamma is not None:
            perfect = {scene.name: sweep_scene(scene, method.at_gamma) for scene in scenes}
        reports.append(MethodReport(method.name, tuple(results), perfect, seconds))
    return reports


@dataclass(frozen=True)
class SceneOutcome:
    """What one scene gave: its size, how its views were embedded, and per method (results, perfect γ, seconds)."""

    seed: Scene
    name: str
    nodes: tuple[int, ...]
    views_embedded: int
    embed_seconds: float
    model_id: str
    methods: Mapping[str, tuple[tuple[SessionResult, ...], tuple[float, ...] | None, float]]


_worker_embedder: Embedder | None = None


def _init_worker(model: str, num_threads: int | None) -> None:
    global _worker_embedder  # one model per worker process, loaded once by the pool's initializer
    from matcher.embedding import load_embedder

    _worker_embedder = load_embedder(model, num_threads=num_threads)


def _scene_job(job: tuple[Scene, Path, Path, tuple[str, ...], bool, bool]) -> SceneOutcome:
    """Prepare one scene and run every named method on it (and over the γ grid when ``sweep``)."""
    seed, sim_out, cache_dir, names, sweep, half_views = job
    if _worker_embedder is None:
        raise RuntimeError("scene job started without its embedding model")
    scene = prepare_scene(seed, _worker_embedder, sim_out=sim_out, cache_dir=cache_dir, half_views=half_views)
    outcome: dict[str, tuple[tuple[SessionResult, ...], tuple[float, ...] | None, float]] = {}
    for name in names:
        method = METHODS[name]()  # methods are looked up by name: closures do not cross process boundaries
        started = time.perf_counter()
        results = tuple(run_scene(scene, method.match))
        seconds = time.perf_counter() - started
        perfect = sweep_scene(scene, method.at_gamma) if sweep and method.at_gamma is not None else None
        outcome[name] = (results, perfect, seconds)
    return SceneOutcome(
        seed,
        scene.name,
        tuple(len(s.observations) for s in scene.sessions),
        scene.views_embedded,
        scene.embed_seconds,
        scene.model_id,
        outcome,
    )


def benchmark(
    seeds: Sequence[Scene],
    names: Sequence[str],
    model: str,
    *,
    sim_out: Path,
    cache_dir: Path,
    jobs: int = 1,
    num_threads: int | None = None,
    sweep: bool = True,
    on_scene: Callable[[int, SceneOutcome], None] | None = None,
    half_views: bool = False,
) -> tuple[list[MethodReport], list[SceneOutcome]]:
    """The methods of :data:`METHODS` named ``names`` on the scenes of ``seeds``, in ``jobs`` worker processes.

    Each worker renders (cached), embeds (cached) and loads a scene, then runs every method on it, so only
    scores cross process boundaries. ``on_scene(k, outcome)`` is called as scenes finish, in seed order.
    ``half_views``: view embeddings rounded through float16, as the store keeps them (:func:`prepare_scene`).
    """
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; known: {', '.join(METHODS)}")
    work = [(seed, sim_out, cache_dir, tuple(names), sweep, half_views) for seed in seeds]
    outcomes: list[SceneOutcome] = []
    if jobs <= 1:
        _init_worker(model, num_threads)
        for job in work:
            outcomes.append(_scene_job(job))
            if on_scene is not None:
                on_scene(len(outcomes), outcomes[-1])
    else:
        from multiprocessing import get_context

        # Spawned, not forked: torch's thread pools do not survive a fork.
        with get_context("spawn").Pool(jobs, initializer=_init_worker, initargs=(model, num_threads or 1)) as pool:
            for outcome in pool.imap(_scene_job, work):
                outcomes.append(outcome)
                if on_scene is not None:
                    on_scene(len(outcomes), outcome)
    reports = []
    for name in names:
        per_scene = [o.methods[name] for o in outcomes]
        perfect = None
        if all(p is not None for _, p, _ in per_scene):
            perfect = {o.name: o.methods[name][1] or () for o in outcomes}
        reports.append(
            MethodReport(
                name,
                tuple(r for results, _, _ in per_scene for r in results),
                perfect,
                sum(seconds for _, _, seconds in per_scene),
            )
        )
    return reports, outcomes


def _ratio(value: float, baseline: float) -> str:
    if baseline == 0 or math.isnan(baseline) or math.isnan(value):
        return "-"
    return f"{value / baseline:.2f}×"


def format_report(reports: Sequence[MethodReport], *, set_name: str, scene_count: int, wrong_limit: int = 20) -> str:
    """The benchmark's tables, goals with verdicts and wrong pairs, as Markdown-ish text."""
    lines = [
        f"identity benchmark: {set_name} set, {scene_count} scenes "
        f"({sum(len(r.results) for r in reports[:1])} scored sessions per method)",
        "",
        "| method | F1 M/N/A (ref.) | F1_all (ref.) | F1 M/N/A (inst.) | pair acc. mean / pooled | wrong pairs "
        "| missed pairs | identical swaps | New P/R (inst.) | Absent P/R (inst.) | ΣD / true ΣD (m) "
        "| γ with F1_all = 1 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for report in reports:
        ref, inst = report.pooled("reference"), report.pooled("instance")
        travel, true_travel = report.travel
        missed = sum(1 for w in report.wrong if w.object_id is None)
        if report.perfect_gammas is None:
            gammas = "-"
        else:
            per_scene = [len(v) for v in report.perfect_gammas.values()]
            everywhere = set(GAMMA_GRID).intersection(*report.perfect_gammas.values()) if per_scene else set()
            gammas = (
                f"{len(everywhere)}/{len(GAMMA_GRID)} on every scene; per scene mean {np.mean(per_scene):.1f}, "
                f"{sum(1 for n in per_scene if n == 0)} scenes with none"
            )
        lines.append(
            f"| {report.name} | {ref.matched.f1:.3f}/{ref.new.f1:.3f}/{ref.absent.f1:.3f} | {ref.overall.f1:.3f} | "
            f"{inst.matched.f1:.3f}/{inst.new.f1:.3f}/{inst.absent.f1:.3f} | "
            f"{report.mean_pair_accuracy:.3f} / {report.pooled_pair_accuracy:.3f} | {report.wrong_pairs} | {missed} | "
            f"{report.identical_swaps} | {inst.new.precision:.3f}/{inst.new.recall:.3f} | "
            f"{inst.absent.precision:.3f}/{inst.absent.recall:.3f} | {travel:.1f} / {true_travel:.1f} | {gammas} |"
        )
    baseline = reports[0]
    lines += ["", f"goals on the {set_name} set (baseline: {baseline.name}):"]
    for report in reports:
        for (goal, value, bar, met), (_, base, _, _) in zip(report.goals(), baseline.goals(), strict=True):
            ratio = "" if report is baseline else f", error {_ratio(1 - value, 1 - base)} the baseline's"
            lines.append(f"  {report.name}: {goal} {value:.3f} (goal ≥ {bar}): {'met' if met else 'missed'}{ratio}")
    ceilings = ", ".join(f"{r.name} {r.pooled('reference_ceiling').overall.f1:.3f}" for r in reports)
    instance_all = ", ".join(f"{r.name} {r.pooled('instance').overall.f1:.3f}" for r in reports)
    lines += [
        f"  F1_all (reference counting) of the true change sets, against each method's own map: {ceilings}. "
        "The counting takes a twin removed and another added elsewhere (Absent + New) for a move.",
        f"  F1_all at instance level (Matched, New, Absent pooled): {instance_all}",
    ]
    for report in reports:
        wrong = report.wrong
        kinds = Counter(w.kind for w in wrong)
        lines += ["", f"{report.name}: {len(wrong)} wrong or missed pairs ({dict(sorted(kinds.items()))})"]
        for w in wrong[:wrong_limit]:
            target = "nothing" if w.object_id is None else f"{w.object_id} ({w.object_instance})"
            lines.append(f"  {w.scene} session {w.session}: {w.observation} ({w.instance}) -> {target}: {w.kind}")
        if len(wrong) > wrong_limit:
            lines.append(f"  ... {len(wrong) - wrong_limit} more")
    return "\n".join(lines) + "\n"


def summary_line(reports: Sequence[MethodReport], *, set_name: str) -> str:
    """One line: each method's goals met, and the best method's pair accuracy against the baseline's."""
    parts = []
    for report in reports:
        goals = report.goals()
        parts.append(
            f"{report.name} {sum(g[3] for g in goals)}/{len(goals)} goals "
            f"(pair acc. {report.mean_pair_accuracy:.3f}, F1_all {report.pooled('reference').overall.f1:.3f})"
        )
    verdict = "met" if any(all(g[3] for g in r.goals()) for r in reports) else "missed"
    return f"SUMMARY identity {set_name}: {'; '.join(parts)}: goal {verdict}"


def describe(reports: Sequence[MethodReport]) -> dict[str, Any]:
    """A JSON-compatible summary of the reports."""
    out: dict[str, Any] = {}
    for report in reports:
        ref, inst = report.pooled("reference"), report.pooled("instance")
        out[report.name] = {
            "reference_f1": [ref.matched.f1, ref.new.f1, ref.absent.f1],
            "f1_all": ref.overall.f1,
            "f1_all_of_true_change_sets": report.pooled("reference_ceiling").overall.f1,
            "instance_f1": [inst.matched.f1, inst.new.f1, inst.absent.f1],
            "mean_pair_accuracy": report.mean_pair_accuracy,
            "wrong_pairs": report.wrong_pairs,
            "identical_swaps": report.identical_swaps,
            "travel": list(report.travel),
            "goals": {g[0]: g[3] for g in report.goals()},
        }
    return out

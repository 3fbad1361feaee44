"""``react-sg evaluate`` and ``react-sg train``: the paper's evaluation of a simulated scene, without the database.

``evaluate`` runs what the service does to a map's first two sessions, in memory:

1. simulate the scene (cached under ``--sim-out``, see :mod:`lab.sim.output`);
2. embed every node of every session with the embedding model, node embedding = median of its views, as
   :mod:`service.views` does; node embeddings are cached under ``OUT/embeddings`` keyed by the model id
   (weights, input size, dimension) and the scene's render key, so a re-run skips the network entirely;
3. build the map from session 1 (``matcher.build_map_state``) and match session 2 against it with REACT and
   the greedy baseline, with the session's covered region and places graph, as the service does;
4. score the change sets the way the reference evaluator counts (``gt_SCENE.yml``) and at instance level;
5. sweep γ (default 0..2 step 0.08: node embeddings are L2-normalised, so ``V`` lies in [0, 2]; the paper's
   0..5 step 0.2 is ``--sweep-max 5 --sweep-step 0.2``), written as a Markdown table and a PNG like the
   paper's F1-against-γ figure;
6. re-identification (paper Table III): session-2 nodes, labelled by object kind, every pair called "same
   kind" when ``V <= γ`` at the one fixed γ of step 3. Session 2 is held out from ``train --scene``. Also
   reported per class (only pairs of one semantic class, the only ones matching compares); the bar reads
   the paper's all-pairs numbers.

``train`` fits the embedding model on identity folders, or on the object kinds of simulated scenes' session 1
(standing in for a map's confirmed clusters, which is where the service will take them from).

With ``--gt`` both commands take recorded sessions and truth files instead (:mod:`lab.session_evaluation`);
steps 3-6 are :func:`evaluate_inputs`, shared by both, so a scene and its own dumps score the same.

Outputs are data (``var/eval`` by default, gitignored): regenerate them, never commit them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from lab.sim.output import DEFAULT_OUT as DEFAULT_SIM_OUT
from lab.sim.output import SimulatedScene, cache_key, simulate_scene
from lab.sim.robot import RobotSettings
from lab.sim.scenes import REPLICAS, SceneSpec, scene_from_name
from matcher import (
    BoundingBox,
    ChangeSet,
    MatchParameters,
    Observation,
    PlacesGraph,
    ReferenceGroundTruth,
    SessionScore,
    SweepPoint,
    build_map_state,
    greedy_match_session,
    load_reference_ground_truth,
    match_session,
    plot_sweep,
    score_instances,
    score_reference,
)
from react_sg_client.errors import ClientError
from react_sg_client.session import LAYER_PLACES, SessionData, decode_symbol
from service.convert import matcher_region, region_json

if TYPE_CHECKING:
    from matcher.embedding import Embedder, ReidScores

logger = logging.getLogger(__name__)

DEFAULT_EVAL_OUT = Path("var/eval")
#: 26 points over V's [0, 2] range, as many as the paper's 0..5 step 0.2 sweep.
DEFAULT_SWEEP_MAX = 2.0
DEFAULT_SWEEP_STEP = 0.08
METHODS = ("react", "greedy")
#: The issue's bar for one default γ on every scene.
BAR_PRECISION = 0.97
BAR_RECALL = 0.98
#: Bump when node embeddings are computed differently, so stale caches are not read.
EMBEDDING_CACHE_VERSION = 1

Float32Array = NDArray[np.float32]


def sweep_grid(maximum: float, step: float) -> tuple[float, ...]:
    """γ values 0, step, 2·step, ... up to ``maximum`` (inclusive, within rounding)."""
    if not step > 0 or not maximum >= 0:
        raise ValueError(f"sweep needs step > 0 and max >= 0, got step={step}, max={maximum}")
    count = math.floor(maximum / step + 1e-9)
    # Rounded so 0.08 * 3 prints as 0.24, not 0.24000000000000002.
    return tuple(round(k * step, 10) for k in range(count + 1))


# --- embeddings -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneEmbeddings:
    """Node embeddings of every session of a scene (symbol -> (d,) float32), and how fast they were made."""

    model_id: str
    sessions: tuple[dict[str, Float32Array], ...]
    n_views: int
    views_per_second: float
    from_cache: bool


def _node_views(data: SessionData) -> dict[str, list[tuple[NDArray[np.uint8], NDArray[np.bool_]]]]:
    frames = {frame.id: frame.rgb for frame in data.frames}
    return {obj.symbol: [(frames[v.frame_id], v.mask) for v in obj.views if v.pixel_count > 0] for obj in data.objects}


def embed_scene(
    scene: SimulatedScene,
    sessions: Sequence[SessionData],
    embedder: Embedder,
    *,
    render_key: str,
    cache_dir: Path,
    progress: bool = True,
) -> SceneEmbeddings:
    """Node embeddings of every session, read from ``cache_dir`` when this model already embedded this render."""
    return embed_sessions(
        scene.directory.name, sessions, embedder, key=render_key, cache_dir=cache_dir, progress=progress
    )


def embed_sessions(
    name: str,
    sessions: Sequence[SessionData],
    embedder: Embedder,
    *,
    key: str,
    cache_dir: Path,
    progress: bool = True,
) -> SceneEmbeddings:
    """Node embeddings of every session, cached as ``cache_dir/name/MODEL-KEY.npz``: ``key`` must change
    whenever the sessions' views do (a scene's render key, or :func:`sessions_key`)."""
    path = cache_dir / name / f"{embedder.model_id}-{key[:16]}-v{EMBEDDING_CACHE_VERSION}.npz"
    if path.exists():
        with np.load(path) as stored:
            loaded = tuple(
                dict(zip(stored[f"s{i}_symbols"].tolist(), stored[f"s{i}_emb"], strict=True))
                for i in range(len(sessions))
            )
            n_views, rate = int(stored["n_views"]), float(stored["views_per_second"])
        logger.info("%s: node embeddings cached in %s", name, path)
        return SceneEmbeddings(embedder.model_id, loaded, n_views, rate, from_cache=True)

    per_session = [_node_views(data) for data in sessions]
    n_views = sum(len(v) for nodes in per_session for v in nodes.values())
    out: list[dict[str, Float32Array]] = []
    started = time.perf_counter()
    with tqdm(total=n_views, desc=f"{name}: embedding", unit="view", disable=not progress) as bar:
        for nodes in per_session:
            embedded: dict[str, Float32Array] = {}
            for symbol, views in nodes.items():
                if views:  # a node without a usable view has no embedding: it matches by class and D only
                    embedded[symbol] = embedder.embed_nodes([views])[0]
                bar.update(len(views))
            out.append(embedded)
    rate = n_views / max(time.perf_counter() - started, 1e-9)
    arrays: dict[str, Any] = {"n_views": np.int64(n_views), "views_per_second": np.float64(rate)}
    for i, embedded in enumerate(out):
        symbols = sorted(embedded)
        arrays[f"s{i}_symbols"] = np.array(symbols, dtype=str)
        arrays[f"s{i}_emb"] = (
            np.stack([embedded[s] for s in symbols]) if symbols else np.empty((0, embedder.dim), dtype=np.float32)
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial.npz")
    np.savez(partial, **arrays)
    partial.replace(path)  # a run killed mid-write must not leave a cache that looks complete
    return SceneEmbeddings(embedder.model_id, tuple(out), n_views, rate, from_cache=False)


# --- matcher inputs -----------------------------------------------------------------------------------------


def session_observations(data: SessionData, embeddings: Mapping[str, Float32Array]) -> list[Observation]:
    """The session's object layer as the matcher takes it (what ``service.convert`` makes of stored rows)."""
    observations = []
    for obj in data.objects:
        embedding = embeddings.get(obj.symbol)
        observations.append(
            Observation(
                id=obj.symbol,
                semantic_label=obj.semantic_label,
                position=np.asarray(obj.position, dtype=np.float64),
                embedding=None if embedding is None else np.asarray(embedding, dtype=np.float64),
                view_count=max(1, sum(1 for v in obj.views if v.pixel_count > 0)),
                bbox=None
                if obj.bbox is None
                else BoundingBox(min=obj.bbox.min, max=obj.bbox.max, oriented_size=obj.bbox.oriented_size),
            )
        )
    return observations


def session_places(data: SessionData) -> PlacesGraph | None:
    """The session's places layer as a travel metric (as ``service.convert.places_graph`` does for stored graphs)."""
    index = {node.symbol: i for i, node in enumerate(data.places) if node.layer == LAYER_PLACES}
    edges = [(index[e.source], index[e.target]) for e in data.edges if e.source in index and e.target in index]
    if not index or not edges:
        return None
    return PlacesGraph.from_arrays([node.position for node in data.places], edges)


def reference_truth(scene: SimulatedScene, name: str) -> ReferenceGroundTruth:
    """The scene's ``gt_NAME.yml`` (sessions 1 -> 2), with node ids turned into the sessions' symbols."""
    raw = load_reference_ground_truth(scene.directory / f"gt_{name}.yml")
    # The reference format names nodes by 64-bit Spark-DSG ids; observations and map objects here are symbols.
    clusters = {
        key: (tuple(decode_symbol(int(i)) for i in old), tuple(decode_symbol(int(i)) for i in new))
        for key, (old, new) in raw.clusters.items()
    }
    return ReferenceGroundTruth(clusters=clusters, old_num_nodes=raw.old_num_nodes, new_num_nodes=raw.new_num_nodes)


# --- scoring ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MethodResult:
    """One method's change set for session 1 -> 2 at γ: the decisions' counts and both scores."""

    method: str
    visual_threshold: float
    matched: int
    absent: int
    new: int
    unobserved: int
    reference: SessionScore
    #: None when only cluster-level truth (a reference ``.yml``) was given.
    instance: SessionScore | None

    @property
    def perfect(self) -> bool:
        """Reference-counted F1 = 1 for Matched, New and Absent."""
        r = self.reference
        return r.matched.f1 == 1.0 and r.new.f1 == 1.0 and r.absent.f1 == 1.0

    def point(self) -> SweepPoint:
        """As a point of a γ sweep (what ``matcher.plot_sweep`` draws)."""
        return SweepPoint(self.method, self.visual_threshold, self.reference, self.instance)


@dataclass(frozen=True)
class PairInputs:
    """What the matcher and the scores need of a session pair A → B: observations, B's covered region and
    places, the cluster-level truth, and the instance-level truth when there is one."""

    old: list[Observation]
    new: list[Observation]
    region: Any
    travel: PlacesGraph | None
    truth: ReferenceGroundTruth
    #: Observation id -> physical object key, for the instance-level score; None without instance truth.
    old_instances: Mapping[str, str] | None
    new_instances: Mapping[str, str] | None


def _change_set(method: str, inputs: PairInputs, gamma: float) -> tuple[ChangeSet, MatchParameters, Any]:
    params = MatchParameters(visual_threshold=gamma)
    # Map objects are named by their session-1 symbols, which is what the reference truth speaks of.
    map_state = build_map_state(inputs.old, params)
    match = match_session if method == "react" else greedy_match_session
    change_set = match(inputs.new, map_state, params, covered_region=inputs.region, travel=inputs.travel)
    return change_set, params, map_state


def score_methods(inputs: PairInputs, gamma: float) -> list[MethodResult]:
    """REACT and greedy at ``gamma``, each scored both ways."""
    results = []
    for method in METHODS:
        change_set, _, map_state = _change_set(method, inputs, gamma)
        instance = None
        if inputs.old_instances is not None and inputs.new_instances is not None:
            instance = score_instances(
                change_set, map_state, observation_truth=inputs.new_instances, object_truth=inputs.old_instances
            )
        results.append(
            MethodResult(
                method=method,
                visual_threshold=gamma,
                matched=len(change_set.matched),
                absent=len(change_set.absent),
                new=len(change_set.new),
                unobserved=len(change_set.unobserved),
                reference=score_reference(change_set, inputs.truth),
                instance=instance,
            )
        )
    return results


@dataclass(frozen=True)
class ReidSummary:
    """Re-identification of session-2 nodes by object kind at γ, and the distances that decide it."""

    scores: ReidScores
    best: ReidScores
    same_kind_max: float | None
    other_kind_min: float | None
    views_per_second: float
    #: Scores at every γ of the sweep, in its order.
    sweep: tuple[ReidScores, ...] = ()
    #: The same at γ counting only pairs of one semantic class (how matching uses V); the bar reads ``scores``.
    per_class: ReidScores | None = None

    @property
    def meets_bar(self) -> bool:
        """Precision and recall at least the issue's bar."""
        return _reid_meets_bar(self.scores)


def _reid_meets_bar(scores: ReidScores) -> bool:
    return scores.precision >= BAR_PRECISION and scores.recall >= BAR_RECALL


def reid_summary(
    embeddings: Mapping[str, Float32Array],
    kind_of: Mapping[str, str],
    gamma: float,
    views_per_second: float,
    thresholds: Sequence[float] = (),
    class_of: Mapping[str, str] | None = None,
) -> ReidSummary:
    """Table III protocol on already-computed node embeddings (``evaluate_reid`` minus its embedding step).

    ``kind_of`` maps each node symbol to its object kind (identical-looking objects share one). The cached
    embeddings are scored directly rather than through ``evaluate_reid``, which would embed every view again.
    ``class_of`` (symbol -> semantic class) adds the per-class scores: only pairs within one class count.
    """
    from matcher.embedding import best_threshold, pairwise_distances, reid_scores

    symbols = sorted(s for s in embeddings if s in kind_of)
    emb = np.stack([embeddings[s] for s in symbols]) if symbols else np.empty((0, 1), dtype=np.float32)
    labels = [kind_of[s] for s in symbols]
    dist = pairwise_distances(emb)
    iu = np.triu_indices(len(symbols), k=1)
    same = np.asarray(labels)[iu[0]] == np.asarray(labels)[iu[1]]
    pair = dist[iu]
    return ReidSummary(
        scores=reid_scores(emb, labels, gamma),
        best=best_threshold(emb, labels),
        same_kind_max=float(pair[same].max()) if same.any() else None,
        other_kind_min=float(pair[~same].min()) if (~same).any() else None,
        views_per_second=views_per_second,
        sweep=tuple(reid_scores(emb, labels, float(t)) for t in thresholds),
        per_class=None
        if class_of is None
        else reid_scores(emb, labels, gamma, groups=[class_of.get(s, "") for s in symbols]),
    )


@dataclass(frozen=True)
class SceneEvaluation:
    """Everything ``evaluate`` measured on one scene, and where it wrote its files."""

    scene: str
    model_id: str
    visual_threshold: float
    reid: ReidSummary
    methods: tuple[MethodResult, ...]
    sweep: tuple[MethodResult, ...]
    table_path: Path
    plot_path: Path

    def method(self, name: str) -> MethodResult:
        """The result of ``name`` ("react" or "greedy") at the evaluation's γ."""
        return next(m for m in self.methods if m.method == name)

    @property
    def meets_bar(self) -> bool:
        """Re-id precision/recall at the bar and REACT's change set F1 = 1 on all three sets."""
        return self.reid.meets_bar and self.method("react").perfect

    def gammas_meeting_bar(self) -> tuple[float, ...]:
        """The swept γ values at which the scene meets the bar (re-id and REACT's change set)."""
        react = [m for m in self.sweep if m.method == "react"]
        return tuple(
            m.visual_threshold
            for m, reid in zip(react, self.reid.sweep, strict=True)
            if m.perfect and _reid_meets_bar(reid)
        )

    def perfect_gammas(self, method: str = "react") -> tuple[float, ...]:
        """The swept γ values at which ``method`` scores F1 = 1 on all three sets."""
        return tuple(m.visual_threshold for m in self.sweep if m.method == method and m.perfect)

    def to_json(self) -> dict[str, Any]:
        """A JSON-able summary (``summary.json`` of the scene)."""

        def score(s: SessionScore | None) -> dict[str, Any] | None:
            if s is None:
                return None
            return {
                "f1_matched": s.matched.f1,
                "f1_absent": s.absent.f1,
                "f1_new": s.new.f1,
                "total_travel_distance": s.total_travel_distance,
                "counts": {"matched": asdict(s.matched), "absent": asdict(s.absent), "new": asdict(s.new)},
            }

        def method(m: MethodResult) -> dict[str, Any]:
            return {
                "method": m.method,
                "visual_threshold": m.visual_threshold,
                "matched": m.matched,
                "absent": m.absent,
                "new": m.new,
                "unobserved": m.unobserved,
                "reference": score(m.reference),
                "instance": score(m.instance),
            }

        return {
            "scene": self.scene,
            "model_id": self.model_id,
            "visual_threshold": self.visual_threshold,
            "meets_bar": self.meets_bar,
            "reid": {
                "at_gamma": asdict(self.reid.scores),
                "per_class_at_gamma": None if self.reid.per_class is None else asdict(self.reid.per_class),
                "best": asdict(self.reid.best),
                "same_kind_max": self.reid.same_kind_max,
                "other_kind_min": self.reid.other_kind_min,
                "views_per_second": self.reid.views_per_second,
                "sweep": [asdict(r) for r in self.reid.sweep],
            },
            "gammas_meeting_bar": list(self.gammas_meeting_bar()),
            "methods": [method(m) for m in self.methods],
            "perfect_gammas": {name: list(self.perfect_gammas(name)) for name in METHODS},
            "sweep": [method(m) for m in self.sweep],
        }


def format_sweep(results: Sequence[MethodResult], reid: Sequence[ReidScores] = ()) -> str:
    """The sweep as a Markdown table, one row per method and γ (reference and instance-level F1, ΣD).

    ``reid`` (scores per γ, any order) adds the re-identification precision and recall at each γ.
    """
    reid_at = {r.threshold: r for r in reid}
    lines = [
        "| method | γ | F1 M | F1 A | F1 N | ΣD (m) | inst. F1 M | inst. F1 A | inst. F1 N | re-id P | re-id R |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in sorted(results, key=lambda m: (METHODS.index(m.method), m.visual_threshold)):
        r, i, at = m.reference, m.instance, reid_at.get(m.visual_threshold)
        inst = "- | - | -" if i is None else f"{i.matched.f1:.3f} | {i.absent.f1:.3f} | {i.new.f1:.3f}"
        lines.append(
            f"| {m.method} | {m.visual_threshold:g} | {r.matched.f1:.3f} | {r.absent.f1:.3f} | {r.new.f1:.3f} | "
            f"{r.total_travel_distance:.2f} | {inst} | "
            + ("- | - |" if at is None else f"{at.precision:.3f} | {at.recall:.3f} |")
        )
    return "\n".join(lines) + "\n"


def format_ranges(values: Sequence[float], grid: Sequence[float]) -> str:
    """``values`` (a subset of ``grid``) as runs of consecutive grid points: ``0.32..0.48, 0.64``."""
    chosen = set(values)
    runs: list[list[float]] = []
    previous_in = False
    for g in grid:
        if g in chosen:
            if previous_in:
                runs[-1].append(g)
            else:
                runs.append([g])
        previous_in = g in chosen
    return ", ".join(f"{r[0]:g}" if len(r) == 1 else f"{r[0]:g}..{r[-1]:g}" for r in runs) or "none"


def format_summary(evaluations: Sequence[SceneEvaluation]) -> str:
    """One Markdown row per scene: re-id at γ, both methods' F1 (Matched/New/Absent) and ΣD, the bar."""
    lines = [
        "| scene | γ | re-id P | re-id R | re-id F1 | per-class re-id P/R/F1 | REACT F1 M/N/A | REACT ΣD (m) | "
        "greedy F1 M/N/A | greedy ΣD (m) | REACT inst. F1 M/N/A | V same kind ≤ | V other kinds ≥ | "
        "REACT F1=1 for γ in | bar |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def f1s(s: SessionScore | None) -> str:
        return "-" if s is None else f"{s.matched.f1:.2f}/{s.new.f1:.2f}/{s.absent.f1:.2f}"

    def num(value: float | None) -> str:
        return "-" if value is None else f"{value:.3f}"

    for e in evaluations:
        react, greedy, reid, per = e.method("react"), e.method("greedy"), e.reid.scores, e.reid.per_class
        grid = sorted({m.visual_threshold for m in e.sweep})
        per_class = "-" if per is None else f"{per.precision:.3f}/{per.recall:.3f}/{per.f1:.3f}"
        lines.append(
            f"| {e.scene} | {e.visual_threshold:g} | {reid.precision:.3f} | {reid.recall:.3f} | {reid.f1:.3f} | "
            f"{per_class} | {f1s(react.reference)} | {react.reference.total_travel_distance:.2f} | "
            f"{f1s(greedy.reference)} | {greedy.reference.total_travel_distance:.2f} | {f1s(react.instance)} | "
            f"{num(e.reid.same_kind_max)} | {num(e.reid.other_kind_min)} | "
            f"{format_ranges(e.perfect_gammas('react'), grid)} | {'met' if e.meets_bar else 'missed'} |"
        )
    return "\n".join(lines) + "\n"


def evaluate_scene(
    spec: SceneSpec,
    embedder: Embedder,
    *,
    visual_threshold: float,
    thresholds: Sequence[float],
    out: Path = DEFAULT_EVAL_OUT,
    sim_out: Path = DEFAULT_SIM_OUT,
    settings: RobotSettings | None = None,
    progress: bool = True,
) -> SceneEvaluation:
    """Simulate (cached), embed (cached), match session 2 against the map of session 1, score, sweep, plot.

    Writes ``out/NAME/sweep.md``, ``sweep.png`` and ``summary.json``; node embeddings go to ``out/embeddings``.
    """
    settings = settings or RobotSettings()
    if len(spec.sessions) < 2:
        raise ValueError(f"scene {spec.name!r} needs two sessions to evaluate, has {len(spec.sessions)}")
    scene = simulate_scene(spec, sim_out, settings)
    sessions = scene.load_sessions()[:2]
    embedded = embed_scene(
        scene,
        sessions,
        embedder,
        render_key=cache_key(spec, settings),
        cache_dir=out / "embeddings",
        progress=progress,
    )
    truth = scene.ground_truth
    inputs = PairInputs(
        old=session_observations(sessions[0], embedded.sessions[0]),
        new=session_observations(sessions[1], embedded.sessions[1]),
        region=matcher_region(region_json(sessions[1].covered_region)),
        travel=session_places(sessions[1]),
        truth=reference_truth(scene, spec.name),
        old_instances=truth.sessions[0],
        new_instances=truth.sessions[1],
    )
    kind_of = {symbol: truth.instance_types[instance] for symbol, instance in truth.sessions[1].items()}
    return evaluate_inputs(
        spec.name,
        embedder.model_id,
        inputs,
        embedded,
        kind_of=kind_of,
        class_of={obj.symbol: obj.semantic_label for obj in sessions[1].objects},
        visual_threshold=visual_threshold,
        thresholds=thresholds,
        out=out,
        progress=progress,
    )


def evaluate_inputs(
    name: str,
    model_id: str,
    inputs: PairInputs,
    embedded: SceneEmbeddings,
    *,
    kind_of: Mapping[str, str],
    class_of: Mapping[str, str],
    visual_threshold: float,
    thresholds: Sequence[float],
    out: Path,
    progress: bool = True,
) -> SceneEvaluation:
    """Score a session pair's matcher inputs at γ and over the sweep, re-id of session B's nodes by kind
    (``kind_of``), and write ``out/NAME/sweep.md``, ``sweep.png`` and ``summary.json``.

    What a simulated scene and a user's own two sessions share: the numbers come from here for both.
    """
    methods = score_methods(inputs, visual_threshold)
    sweep: list[MethodResult] = []
    for gamma in tqdm(thresholds, desc=f"{name}: γ sweep", unit="γ", disable=not progress, leave=False):
        sweep += score_methods(inputs, float(gamma))
    reid = reid_summary(
        embedded.sessions[1],
        kind_of,
        visual_threshold,
        embedded.views_per_second,
        thresholds,
        class_of=class_of,
    )

    directory = out / name
    directory.mkdir(parents=True, exist_ok=True)
    table_path, plot_path = directory / "sweep.md", directory / "sweep.png"
    table_path.write_text(
        f"# {name}: F1 against γ (model {model_id})\n\n{format_sweep(sweep, reid.sweep)}",
        encoding="utf-8",
    )
    plot_sweep([m.point() for m in sweep], plot_path, title=f"{name} ({model_id})")
    evaluation = SceneEvaluation(
        scene=name,
        model_id=model_id,
        visual_threshold=visual_threshold,
        reid=reid,
        methods=tuple(methods),
        sweep=tuple(sweep),
        table_path=table_path,
        plot_path=plot_path,
    )
    (directory / "summary.json").write_text(json.dumps(evaluation.to_json(), indent=1, default=str) + "\n")
    react = evaluation.method("react")
    logger.info(
        "%s at γ=%g: re-id P %.3f R %.3f; REACT F1 M %.2f N %.2f A %.2f, ΣD %.2f m",
        name,
        visual_threshold,
        reid.scores.precision,
        reid.scores.recall,
        react.reference.matched.f1,
        react.reference.new.f1,
        react.reference.absent.f1,
        react.reference.total_travel_distance,
    )
    return evaluation


# --- CLI: evaluate ------------------------------------------------------------------------------------------


def robot_settings(args: argparse.Namespace) -> RobotSettings:
    """The simulated robot of ``evaluate`` / ``train`` arguments: the defaults, with the camera size and stop
    spacing given."""
    default = RobotSettings()
    width, height = args.resolution or (default.camera.width, default.camera.height)
    # A view must cover the same share of the image at any resolution, not the same number of pixels.
    share = width * height / (default.camera.width * default.camera.height)
    return dataclasses.replace(
        default,
        camera=dataclasses.replace(default.camera, width=width, height=height),
        stop_spacing=default.stop_spacing if args.stop_spacing is None else args.stop_spacing,
        min_mask_pixels=round(default.min_mask_pixels * share),
    )


def _resolution(text: str) -> tuple[int, int]:
    width, _, height = text.partition("x")
    try:
        size = int(width), int(height)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT, e.g. 640x480") from None
    if min(size) < 16 or max(size) > 4096:
        raise argparse.ArgumentTypeError(f"{text!r}: each side must be 16..4096 pixels")
    return size


def _add_simulation_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sim-out", type=Path, default=DEFAULT_SIM_OUT, help=f"simulation cache (default {DEFAULT_SIM_OUT})"
    )
    parser.add_argument(
        "--stop-spacing", type=float, default=None, help="metres between the simulated robot's stops (default 1.0)"
    )
    parser.add_argument(
        "--resolution", type=_resolution, default=None, help="the simulated camera's WIDTHxHEIGHT (default 320x240)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _add_truth_argument(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--gt",
        type=Path,
        action="append",
        default=None,
        metavar="FILE",
        help=f"{what}: a reference .yml (pairs in order) or a react-sg-truth/1 .json, one per session pair "
        "(repeatable)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``evaluate`` arguments to ``parser``."""
    parser.add_argument(
        "scene",
        nargs="*",
        default=[],
        metavar="SCENE | SESSION",
        help=f"one of {', '.join(REPLICAS)} or a 'generated:...' spec; with --gt, two or more session dumps",
    )
    parser.add_argument("--all", action="store_true", help="evaluate all four replicas")
    _add_truth_argument(parser, "the truth of the sessions (see docs/evaluation.md)")
    parser.add_argument("--gamma", type=float, default=None, help="γ for change sets and re-id (default: service's)")
    parser.add_argument(
        "--model", default=None, help="backbone name (ImageNet-only) or checkpoint path (default: service's)"
    )
    parser.add_argument("--input-size", type=int, default=None, help="input size of a backbone name (default 160)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--sweep-max", type=float, default=DEFAULT_SWEEP_MAX, help="largest γ of the sweep")
    parser.add_argument("--sweep-step", type=float, default=DEFAULT_SWEEP_STEP, help="γ step of the sweep")
    parser.add_argument(
        "--out", type=Path, default=DEFAULT_EVAL_OUT, help=f"output directory (default {DEFAULT_EVAL_OUT})"
    )
    _add_simulation_arguments(parser)


def gamma_and_embedder(args: argparse.Namespace) -> tuple[float, Any]:
    """γ and the embedding model an evaluation runs with: the flags, else the service's defaults."""
    # Imported here: a bad input is refused before torch and the model load.
    from matcher.embedding import load_embedder
    from service.settings import Settings

    service = Settings()
    gamma = service.default_visual_threshold if args.gamma is None else args.gamma
    embedder = load_embedder(
        args.model or service.embedding_model,
        input_size=args.input_size,
        num_threads=args.threads or service.torch_threads,
    )
    return gamma, embedder


def run(args: argparse.Namespace) -> int:
    """Evaluate as ``args`` say; prints the summary table. Exit status 0, or 2 on a bad scene or argument."""
    if args.gt:
        from lab.session_evaluation import run_sessions

        return run_sessions(args)
    if len(args.scene) > 1:
        logger.error("evaluating sessions needs --gt FILE (the truth of each pair); a scene is named alone")
        return 2
    if args.all == bool(args.scene):
        logger.error("name one SCENE or pass --all")
        return 2
    try:
        specs = [scene_from_name(name) for name in (REPLICAS if args.all else args.scene)]
        thresholds = sweep_grid(args.sweep_max, args.sweep_step)
    except (ClientError, ValueError) as exc:
        logger.error("%s", exc)
        return 2
    gamma, embedder = gamma_and_embedder(args)
    evaluations = [
        evaluate_scene(
            spec,
            embedder,
            visual_threshold=gamma,
            thresholds=thresholds,
            out=args.out,
            sim_out=args.sim_out,
            settings=robot_settings(args),
            progress=not args.no_progress,
        )
        for spec in tqdm(specs, desc="scenes", unit="scene", disable=args.no_progress or len(specs) < 2)
    ]
    summary = f"model {embedder.model_id}, γ = {gamma:g}\n\n{format_summary(evaluations)}"
    # The question behind a multi-scene run: which one γ works everywhere.
    common = set(thresholds).intersection(*(e.gammas_meeting_bar() for e in evaluations))
    summary += f"\nswept γ meeting the bar on every scene: {format_ranges(sorted(common), thresholds)}\n"
    if len(evaluations) > 1:
        (args.out / "summary.md").write_text(summary, encoding="utf-8")
    # The summary table is this command's answer, for the person who ran it: stdout, not the log.
    print(summary, end="")  # noqa: T201
    for e in evaluations:
        print(f"{e.scene}: {e.table_path}, {e.plot_path}")  # noqa: T201
    return 0


# --- CLI: train ---------------------------------------------------------------------------------------------


def scene_nodes(
    names: Sequence[str], *, sim_out: Path = DEFAULT_SIM_OUT, settings: RobotSettings | None = None
) -> dict[str, list[list[tuple[NDArray[np.uint8], NDArray[np.bool_]]]]]:
    """Session-1 nodes of simulated scenes grouped by object kind (a stand-in for a map's confirmed clusters).

    Each node is one physical object's views. Kinds of the same name are one identity across scenes: they
    are the same model from the object library.
    """
    nodes: dict[str, list[list[tuple[NDArray[np.uint8], NDArray[np.bool_]]]]] = {}
    for name in names:
        scene = simulate_scene(scene_from_name(name), sim_out, settings or RobotSettings())
        first = scene.load_sessions()[0]
        truth = scene.ground_truth
        for symbol, views in _node_views(first).items():
            nodes.setdefault(truth.instance_types[truth.sessions[0][symbol]], []).append(views)
    return nodes


def scene_identities(
    names: Sequence[str], *, sim_out: Path = DEFAULT_SIM_OUT, settings: RobotSettings | None = None
) -> dict[str, list[tuple[NDArray[np.uint8], NDArray[np.bool_]]]]:
    """Session-1 views of simulated scenes grouped by object kind: :func:`scene_nodes` without the nodes."""
    return {
        kind: [view for node in nodes for view in node]
        for kind, nodes in scene_nodes(names, sim_out=sim_out, settings=settings).items()
    }


_TRAIN_FLAGS = {
    "backbone": str,
    "input_size": int,
    "embedding_dim": int,
    "epochs": int,
    "margin": float,
    "learning_rate": float,
    "identities_per_batch": int,
    "views_per_identity": int,
    "augmented_copies": int,
    "val_fraction": float,
    "seed": int,
    "device": str,
}


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``train`` arguments to ``parser``."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--data",
        type=Path,
        nargs="+",
        default=None,
        help="a folder of identity sub-folders of crops; with --gt, two or more session dumps",
    )
    source.add_argument(
        "--scene",
        action="append",
        default=None,
        metavar="SCENE",
        help="train on the object kinds of a simulated scene's session 1 (repeatable)",
    )
    parser.add_argument("--out", type=Path, required=True, help="checkpoint file to write (card next to it as .json)")
    parser.add_argument("--config", type=Path, default=None, help="YAML/JSON file of training options; flags win")
    for name, kind in _TRAIN_FLAGS.items():
        parser.add_argument(f"--{name.replace('_', '-')}", type=kind, default=None, help=f"training option {name}")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--freeze-backbone", action="store_true", default=None, help="train the head only")
    parser.add_argument(
        "--node-level",
        action="store_true",
        help="train the head on node embeddings (median of a view subset), backbone frozen; needs --scene, "
        "or --data SESSION... with --gt",
    )
    _add_truth_argument(parser, "with --data SESSION...: the identities of the sessions' nodes")
    _add_simulation_arguments(parser)


def run_train(args: argparse.Namespace) -> int:
    """Train as ``args`` say and write the checkpoint; prints the selected epoch, val F1 and suggested γ."""
    import yaml

    from matcher.embedding import TrainConfig, TrainingDataError, train_model, train_node_head

    options: dict[str, Any] = {}
    if args.config is not None:
        loaded = yaml.safe_load(args.config.read_text(encoding="utf-8")) or {}  # YAML also reads JSON
        if not isinstance(loaded, dict):
            logger.error("%s: expected a mapping of training options", args.config)
            return 2
        options.update(loaded)
    given = {name: getattr(args, name) for name in (*_TRAIN_FLAGS, "freeze_backbone")}
    options.update({k: v for k, v in given.items() if v is not None})
    if args.threads is not None:
        options["num_threads"] = args.threads
    try:
        config = TrainConfig.from_dict(options)
        nodes: dict[str, list[list[tuple[NDArray[np.uint8], NDArray[np.bool_]]]]] | None = None
        if args.gt:
            from lab.session_evaluation import training_nodes

            if not args.data:
                raise ValueError("--gt goes with --data SESSION SESSION...: the sessions it tells the identities of")
            # Read and checked before any model loads: a bad path costs a second, not a backbone.
            nodes = training_nodes(args.data, args.gt)
        elif args.data and len(args.data) > 1:
            raise ValueError("--data takes one folder of identity sub-folders, or sessions with --gt FILE")
        elif args.data and args.node_level:
            raise ValueError(
                "--node-level needs --scene, or --data SESSION... with --gt TRUTH: crop folders do not say "
                "which views are one node"
            )
        if args.node_level:
            if nodes is None:
                nodes = scene_nodes(args.scene, sim_out=args.sim_out, settings=robot_settings(args))
            checkpoint = train_node_head(config, nodes, progress=not args.no_progress)
        else:
            data: Any = args.data[0] if args.data else None
            if nodes is not None:
                data = {kind: [view for node in group for view in node] for kind, group in nodes.items()}
            elif args.scene:
                data = scene_identities(args.scene, sim_out=args.sim_out, settings=robot_settings(args))
            checkpoint = train_model(config, data, progress=not args.no_progress)
    except (ClientError, TrainingDataError, ValueError) as exc:
        logger.error("%s", exc)
        return 2
    path = checkpoint.save(args.out)
    training = checkpoint.card.training or {}
    selected = training.get("selected_epoch")
    history = {h["epoch"]: h for h in training.get("history", [])}
    val_f1 = history.get(selected, {}).get("val_f1")
    gamma = training.get("suggested_threshold")
    if history.get(selected, {}).get("val_loss") is None:
        outcome = "no validation split, so no val F1 and no suggested γ (react-sg evaluate --model sweeps γ)"
    elif val_f1 is None or gamma is None:
        outcome = "the validation split holds no two nodes of one identity, so no val F1 and no suggested γ"
    else:
        outcome = f"val F1 {val_f1:.3f}, suggested γ {gamma:.3f}"
    # The outcome of training is what the person needs next (which γ to use): stdout, not the log.
    print(f"{path}: {checkpoint.model_id}, selected epoch {selected}, {outcome}")  # noqa: T201
    return 0

"""The paper's metrics: F1 of Matched, Absent and New, and the total travel distance ΣD, over a γ sweep.

``score_reference`` counts exactly as the reference evaluator does (cluster level: a match is right when
both nodes belong to the same ground-truth cluster; leftovers per cluster are compared by count, after the
matched nodes are taken out). ``score_instances`` is stricter: a match is right only when it names the same
physical object. One deliberate difference: a set with nothing to find and nothing predicted scores F1 = 1
here; the reference gives 0 for it (it never occurs in the paper's four scenes).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from matcher.errors import InvalidInputError
from matcher.greedy import greedy_match_session
from matcher.ground_truth import ReferenceGroundTruth
from matcher.map_update import build_map_state
from matcher.matching import match_session
from matcher.types import ChangeSet, MapState, MatchParameters, ObjectState, Observation

Method = Literal["react", "greedy"]

#: γ values of the paper's sweep: 0 to 5 in steps of 0.2.
SWEEP_THRESHOLDS: tuple[float, ...] = tuple(round(0.2 * k, 1) for k in range(26))


@dataclass(frozen=True)
class SetScore:
    """True positives, false positives and false negatives of one set (Matched, Absent or New)."""

    tp: int
    fp: int
    fn: int

    @property
    def precision(self) -> float:
        """tp / (tp + fp); 1 when nothing was predicted and nothing was to be found."""
        if self.tp + self.fp + self.fn == 0:
            return 1.0
        return self.tp / (self.tp + self.fp) if self.tp else 0.0

    @property
    def recall(self) -> float:
        """tp / (tp + fn); 1 when nothing was predicted and nothing was to be found."""
        if self.tp + self.fp + self.fn == 0:
            return 1.0
        return self.tp / (self.tp + self.fn) if self.tp else 0.0

    @property
    def f1(self) -> float:
        """Harmonic mean of precision and recall."""
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0

    def __add__(self, other: SetScore) -> SetScore:
        return SetScore(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn)


@dataclass(frozen=True)
class SessionScore:
    """Scores of one session's change set: per set, pooled (``overall``), and ΣD in metres."""

    matched: SetScore
    absent: SetScore
    new: SetScore
    total_travel_distance: float

    @property
    def overall(self) -> SetScore:
        """The three sets' counts pooled."""
        return self.matched + self.absent + self.new


def score_reference(
    change_set: ChangeSet, truth: ReferenceGroundTruth, *, old_node_of: Mapping[str, str] | None = None
) -> SessionScore:
    """Score a two-scan change set the way the reference evaluator does.

    ``old_node_of`` maps map object ids to the old scan's node ids (default: they are the same, as with
    ``build_map_state``). Observation ids are the new scan's node ids.
    """
    old_of = (lambda object_id: old_node_of[object_id]) if old_node_of is not None else (lambda o: o)
    cluster_of_old = {i: key for key, (old, _) in truth.clusters.items() for i in old}
    cluster_of_new = {i: key for key, (_, new) in truth.clusters.items() for i in new}
    tp_m = fp_m = tp_a = fp_a = fn_a = tp_n = fp_n = fn_n = 0
    checked_old: set[str] = set()
    checked_new: set[str] = set()
    for match in change_set.matched:
        old, new = old_of(match.object_id), match.observation_id
        checked_old.add(old)
        checked_new.add(new)
        if old in cluster_of_old and cluster_of_old[old] == cluster_of_new.get(new):
            tp_m += 1
        else:
            fp_m += 1
            # A node that truly has no counterpart and got matched anyway is a missed absent / new.
            fn_a += old not in cluster_of_old
            fn_n += new not in cluster_of_new
    fn_m = truth.num_matches() - tp_m
    tp_n += sum(1 for item in change_set.new if item.observation_id not in cluster_of_new)
    tp_a += sum(1 for object_id in change_set.absent if old_of(object_id) not in cluster_of_old)
    for old_nodes, new_nodes in truth.clusters.values():
        old_left = sum(1 for i in old_nodes if i not in checked_old)
        new_left = sum(1 for i in new_nodes if i not in checked_new)
        # As in the reference: what is left of a cluster is predicted absent (old) or new (new), and the
        # expected count is the surplus of what is left.
        expected_absent = max(0, old_left - new_left)
        expected_new = max(0, new_left - old_left)
        tp_a += min(old_left, expected_absent)
        fp_a += max(0, old_left - expected_absent)
        fn_a += max(0, expected_absent - old_left)
        tp_n += min(new_left, expected_new)
        fp_n += max(0, new_left - expected_new)
        fn_n += max(0, expected_new - new_left)
    return SessionScore(
        matched=SetScore(tp_m, fp_m, fn_m),
        absent=SetScore(tp_a, fp_a, fn_a),
        new=SetScore(tp_n, fp_n, fn_n),
        total_travel_distance=change_set.total_travel_distance,
    )


def score_instances(
    change_set: ChangeSet,
    map_state: MapState,
    *,
    observation_truth: Mapping[str, str],
    object_truth: Mapping[str, str],
) -> SessionScore:
    """Score a change set at instance level: right physical object, truly absent, truly new.

    ``observation_truth`` maps each observation id to its physical object key, ``object_truth`` each map
    object id to its key. Objects already absent before the session, and objects the change set marks
    unobserved, are not counted for Absent (the change set makes no claim about them).
    """
    missing = [o.id for o in map_state.objects if o.id not in object_truth]
    if missing:
        raise InvalidInputError(f"object_truth lacks map objects {missing[:5]}")
    seen_keys = set(observation_truth.values())
    map_keys = {object_truth[o.id]: o.id for o in map_state.objects}
    true_pairs = {(obs, map_keys[key]) for obs, key in observation_truth.items() if key in map_keys}
    predicted_pairs = {(m.observation_id, m.object_id) for m in change_set.matched}
    unobserved = set(change_set.unobserved)
    eligible = [o.id for o in map_state.objects if o.state != ObjectState.ABSENT and o.id not in unobserved]
    true_absent = {i for i in eligible if object_truth[i] not in seen_keys}
    true_new = {obs for obs, key in observation_truth.items() if key not in map_keys}
    return SessionScore(
        matched=_set_score(predicted_pairs, true_pairs),
        absent=_set_score(set(change_set.absent), true_absent),
        new=_set_score({n.observation_id for n in change_set.new}, true_new),
        total_travel_distance=change_set.total_travel_distance,
    )


def _set_score(predicted: Collection[object], truth: Collection[object]) -> SetScore:
    hits = len(set(predicted) & set(truth))
    return SetScore(tp=hits, fp=len(predicted) - hits, fn=len(truth) - hits)


def match_with(
    method: Method,
    observations: Sequence[Observation],
    map_state: MapState,
    params: MatchParameters,
) -> ChangeSet:
    """Run REACT (``"react"``) or the greedy baseline (``"greedy"``) on one session."""
    if method == "react":
        return match_session(observations, map_state, params)
    if method == "greedy":
        return greedy_match_session(observations, map_state, params)
    raise InvalidInputError(f"method must be 'react' or 'greedy', got {method!r}")


@dataclass(frozen=True)
class SweepPoint:
    """One method at one γ: reference-style scores, and instance-level ones when truth was given."""

    method: str
    visual_threshold: float
    reference: SessionScore
    instance: SessionScore | None = None


def sweep_visual_threshold(
    reference_observations: Sequence[Observation],
    session_observations: Sequence[Observation],
    truth: ReferenceGroundTruth,
    *,
    thresholds: Sequence[float] = SWEEP_THRESHOLDS,
    methods: Sequence[Method] = ("react", "greedy"),
    params: MatchParameters | None = None,
    instance_truth: tuple[Mapping[str, str], Mapping[str, str]] | None = None,
) -> tuple[SweepPoint, ...]:
    """Score both scans of a scene at every γ, for each method (the paper's Fig. of F1 against γ).

    At each γ the map is built from the reference scan (clustered at that γ, objects named by node id) and
    the session is matched against it. ``instance_truth`` is ``(reference scan truth, session truth)``, each
    observation id -> physical key, for the instance-level score. ``params`` supplies the other parameters.
    """
    base = params or MatchParameters()
    points: list[SweepPoint] = []
    for gamma in thresholds:
        run_params = dataclasses.replace(base, visual_threshold=float(gamma))
        map_state = build_map_state(reference_observations, run_params)
        for method in methods:
            change_set = match_with(method, session_observations, map_state, run_params)
            instance = None
            if instance_truth is not None:
                instance = score_instances(
                    change_set,
                    map_state,
                    observation_truth=instance_truth[1],
                    object_truth=instance_truth[0],
                )
            points.append(SweepPoint(method, float(gamma), score_reference(change_set, truth), instance))
    return tuple(points)


def format_sweep_table(points: Sequence[SweepPoint]) -> str:
    """The sweep as a Markdown table: one row per method and γ."""
    has_instance = any(p.instance is not None for p in points)
    header = "| method | γ | F1 M | F1 A | F1 N | ΣD (m) |"
    rule = "|---|---|---|---|---|---|"
    if has_instance:
        header += " inst. F1 M | inst. F1 A | inst. F1 N |"
        rule += "---|---|---|"
    lines = [header, rule]
    for p in points:
        r = p.reference
        line = (
            f"| {p.method} | {p.visual_threshold:.1f} | {r.matched.f1:.3f} | {r.absent.f1:.3f} | "
            f"{r.new.f1:.3f} | {r.total_travel_distance:.2f} |"
        )
        if has_instance:
            inst = p.instance
            line += (
                f" {inst.matched.f1:.3f} | {inst.absent.f1:.3f} | {inst.new.f1:.3f} |"
                if inst is not None
                else " - | - | - |"
            )
        lines.append(line)
    return "\n".join(lines) + "\n"


def plot_sweep(points: Sequence[SweepPoint], path: str | Path, *, title: str = "") -> None:
    """Write a PNG of F1 (Matched, Absent, New) and ΣD against γ, one line per method, like the paper's."""
    # Matplotlib is heavy and only needed here; the Agg canvas avoids touching any global backend state.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(7, 9), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(4, 1, sharex=True)
    panels: list[tuple[str, Callable[[SessionScore], float]]] = [
        ("Matched F1", lambda s: s.matched.f1),
        ("Absent F1", lambda s: s.absent.f1),
        ("New F1", lambda s: s.new.f1),
        ("ΣD (m)", lambda s: s.total_travel_distance),
    ]
    methods = sorted({p.method for p in points})
    for ax, (name, value) in zip(axes, panels, strict=True):
        for method in methods:
            mine = sorted((p for p in points if p.method == method), key=lambda p: p.visual_threshold)
            label = "REACT" if method == "react" else "w/o cluster" if method == "greedy" else method
            ax.plot(
                np.array([p.visual_threshold for p in mine]),
                np.array([value(p.reference) for p in mine]),
                marker="o",
                markersize=3,
                label=label,
            )
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")
    axes[-1].set_xlabel("visual difference threshold γ")
    if title:
        figure.suptitle(title)
    figure.savefig(str(path), format="png", dpi=100)

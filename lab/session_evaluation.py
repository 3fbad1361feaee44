"""``react-sg evaluate A B [C ...] --gt FILE`` and ``react-sg train --data A B --gt FILE``: the user's own sessions.

The same evaluation as a simulated scene's (:func:`lab.evaluation.evaluate_inputs`: REACT and greedy change
sets of B against the map of A, F1 M/N/A counted like the reference evaluator, instance-level scores, ΣD, the
γ sweep table and PNG, re-id of B's nodes), on recorded sessions and a truth file per consecutive pair
(A → B, B → C, ...; each pair on its own, the map built from its first session, as the paper's evaluator
does). Truth files:

- a REACT reference ``.yml`` (``matches: {cluster: {0: [A ids], 1: [B ids]}}``, ``num_nodes``): cluster level
  only, so no instance-level scores; given in pair order;
- an instance-level ``.json`` in ``react-sg-truth/1`` (:class:`matcher.ground_truth.PairTruth`,
  ``docs/evaluation.md``), which names its two sessions; with ``kinds`` it gives both scores.

A pair may have one of each (the ``.yml`` then decides the cluster-level counts). Every input is read and
checked against the sessions before the embedding model loads, so a bad path or file costs a second.

``train`` groups the sessions' nodes into identities from the same truth files: nodes of one kind (or, without
kinds, one physical object, across all sessions) are one identity.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml
from numpy.typing import NDArray

from lab.evaluation import (
    DEFAULT_EVAL_OUT,
    PairInputs,
    SceneEvaluation,
    embed_sessions,
    evaluate_inputs,
    format_summary,
    format_sweep,
    gamma_and_embedder,
    session_observations,
    session_places,
    sweep_grid,
)
from matcher.errors import InvalidInputError
from matcher.ground_truth import (
    PairTruth,
    ReferenceGroundTruth,
    load_pair_truth,
    load_reference_ground_truth,
)
from react_sg_client.errors import ClientError
from react_sg_client.readers import read_session
from react_sg_client.session import SessionData, decode_symbol
from service.convert import matcher_region, region_json

if TYPE_CHECKING:
    from matcher.embedding import Embedder

logger = logging.getLogger(__name__)

NodeViews = list[tuple[NDArray[np.uint8], NDArray[np.bool_]]]


class EvaluationInputError(ValueError):
    """A session or truth file that cannot be evaluated; the message names the file and what is wrong."""


def _read_session(path: Path) -> SessionData:
    """One recorded session in any format ``react-sg ingest`` takes (a dump, a REACT folder, a Spark-DSG file)."""
    try:
        return read_session(path)
    except (ClientError, OSError) as exc:
        raise EvaluationInputError(f"{path}: {exc}" if str(path) not in str(exc) else str(exc)) from None


def read_sessions(paths: Sequence[Path]) -> list[SessionData]:
    """Every session, in the order given; ids must differ (truth files name sessions by id)."""
    if len(paths) < 2:
        raise EvaluationInputError(f"evaluating sessions needs at least two, got {len(paths)}")
    sessions = [_read_session(path) for path in paths]
    seen: dict[str, Path] = {}
    for path, data in zip(paths, sessions, strict=True):
        if data.session_id in seen:
            raise EvaluationInputError(f"{path}: session id {data.session_id!r} is also {seen[data.session_id]}'s")
        seen[data.session_id] = path
    return sessions


# --- truth --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PairTruthSet:
    """Everything known about one pair A → B: cluster-level truth (node symbols), instance truth, kinds."""

    reference: ReferenceGroundTruth
    #: (A node -> object key, B node -> object key), or None from a reference ``.yml`` alone.
    instances: tuple[dict[str, str], dict[str, str]] | None
    #: (A node -> kind, B node -> kind): what re-identification and training group by.
    kinds: tuple[dict[str, str], dict[str, str]]


def _symbol(node: str) -> str:
    # The reference files name nodes by 64-bit Spark-DSG ids; sessions here name them by symbol.
    return decode_symbol(int(node)) if node.isdigit() else node


def _yaml_truth(path: Path, a: SessionData, b: SessionData) -> tuple[ReferenceGroundTruth, tuple[dict[str, str], ...]]:
    try:
        raw = load_reference_ground_truth(path)
    except (OSError, UnicodeDecodeError) as exc:
        raise EvaluationInputError(f"{path}: cannot read: {exc}") from None
    except InvalidInputError as exc:
        raise EvaluationInputError(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise EvaluationInputError(f"{path}: not a ground-truth YAML file: {str(exc).splitlines()[0]}") from None
    clusters: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {}
    try:
        for key, (old, new) in raw.clusters.items():
            clusters[key] = (tuple(_symbol(i) for i in old), tuple(_symbol(i) for i in new))
    except ValueError as exc:
        raise EvaluationInputError(f"{path}: matches: {exc}") from None
    for side, data, count in ((0, a, raw.old_num_nodes), (1, b, raw.new_num_nodes)):
        nodes = {obj.symbol for obj in data.objects}
        if count != len(nodes):
            raise EvaluationInputError(
                f"{path}: num_nodes[{side}] is {count}, but session {data.session_id!r} has {len(nodes)} objects"
            )
        for key, sides in clusters.items():
            stray = [n for n in sides[side] if n not in nodes]
            if stray:
                raise EvaluationInputError(
                    f"{path}: matches[{key}][{side}]: {stray[0]!r} is not a node of session {data.session_id!r}"
                )
    # Kinds as the file knows them: its clusters; a node it does not list is a kind of its own.
    kinds = tuple(
        {obj.symbol: f"unlisted:{obj.symbol}" for obj in data.objects}
        | {n: f"cluster:{key}" for key, sides in clusters.items() for n in sides[side]}
        for side, data in ((0, a), (1, b))
    )
    return ReferenceGroundTruth(clusters, raw.old_num_nodes, raw.new_num_nodes), kinds


def _json_truth(path: Path, sessions: Sequence[SessionData]) -> tuple[int, PairTruth]:
    try:
        truth = load_pair_truth(path, node_name=decode_symbol)
    except InvalidInputError as exc:
        raise EvaluationInputError(str(exc)) from None
    ids = [s.session_id for s in sessions]
    pair = next((i for i in range(len(ids) - 1) if (ids[i], ids[i + 1]) == truth.sessions), None)
    if pair is None:
        raise EvaluationInputError(
            f"{path}: sessions: {list(truth.sessions)} is not a consecutive pair of the sessions given ({ids})"[:400]
        )
    a, b = sessions[pair], sessions[pair + 1]
    try:
        truth.check_nodes({o.symbol for o in a.objects}, {o.symbol for o in b.objects})
    except InvalidInputError as exc:
        raise EvaluationInputError(f"{path}: {exc}") from None
    return pair, truth


def load_truths(paths: Sequence[Path], sessions: Sequence[SessionData]) -> list[PairTruthSet]:
    """The truth of each consecutive pair from ``paths``: ``.json`` files by the sessions they name, reference
    ``.yml`` files in pair order. Every pair needs one; a pair may have one of each, not two of a kind."""
    n_pairs = len(sessions) - 1
    yml: dict[int, tuple[ReferenceGroundTruth, tuple[dict[str, str], ...]]] = {}
    json_truth: dict[int, PairTruth] = {}
    where: dict[tuple[str, int], Path] = {}
    for path in paths:
        if not path.is_file():
            raise EvaluationInputError(f"{path}: no such file")
        suffix = path.suffix.lower()
        if suffix == ".json":
            pair, truth = _json_truth(path, sessions)
            if pair in json_truth:
                raise EvaluationInputError(f"{path}: pair {pair + 1} → {pair + 2} already has {where['json', pair]}")
            json_truth[pair] = truth
            where["json", pair] = path
        elif suffix in (".yml", ".yaml"):
            pair = len(yml)
            if pair >= n_pairs:
                raise EvaluationInputError(f"{path}: more .yml files than session pairs ({n_pairs})")
            yml[pair] = _yaml_truth(path, sessions[pair], sessions[pair + 1])
            where["yml", pair] = path
        else:
            raise EvaluationInputError(f"{path}: expected a reference .yml or a react-sg-truth/1 .json file")
    out = []
    for pair in range(n_pairs):
        ids = f"{sessions[pair].session_id!r} → {sessions[pair + 1].session_id!r}"
        instance = json_truth.get(pair)
        if pair in yml:
            reference, yml_kinds = yml[pair]
            kinds = instance.kind_of() if instance is not None and instance.kinds is not None else yml_kinds
        elif instance is not None:
            reference, kinds = instance.reference(), instance.kind_of()
        else:
            raise EvaluationInputError(f"no truth file for sessions {ids} (pass --gt FILE for each pair)")
        out.append(
            PairTruthSet(
                reference=reference,
                instances=None if instance is None else instance.instance_keys(),
                kinds=(dict(kinds[0]), dict(kinds[1])),
            )
        )
    return out


# --- evaluate -----------------------------------------------------------------------------------------------


def sessions_key(sessions: Sequence[SessionData]) -> str:
    """A digest of everything that decides the sessions' node embeddings: nodes, views, their pixels."""
    digest = hashlib.sha256()
    for data in sessions:
        frames = {frame.id: frame for frame in data.frames}
        digest.update(f"session {data.session_id}\n".encode())
        for obj in sorted(data.objects, key=lambda o: o.symbol):
            digest.update(f"node {obj.symbol}\n".encode())
            for view in obj.views:
                digest.update(f"view {view.frame_id} {view.mask.shape}\n".encode())
                digest.update(np.packbits(view.mask).tobytes())
                digest.update(np.ascontiguousarray(frames[view.frame_id].rgb).tobytes())
    return digest.hexdigest()


def _pair_name(a: SessionData, b: SessionData) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{a.session_id}--{b.session_id}")


def evaluate_pair(
    a: SessionData,
    b: SessionData,
    truth: PairTruthSet,
    embedder: Embedder,
    *,
    visual_threshold: float,
    thresholds: Sequence[float],
    out: Path = DEFAULT_EVAL_OUT,
    progress: bool = True,
) -> SceneEvaluation:
    """B against the map of A, scored with ``truth``, files under ``out/A--B`` (embeddings cached in
    ``out/embeddings``, keyed by the model and the sessions' pixels)."""
    name = _pair_name(a, b)
    embedded = embed_sessions(
        name, (a, b), embedder, key=sessions_key((a, b)), cache_dir=out / "embeddings", progress=progress
    )
    inputs = PairInputs(
        old=session_observations(a, embedded.sessions[0]),
        new=session_observations(b, embedded.sessions[1]),
        region=matcher_region(region_json(b.covered_region)),
        travel=session_places(b),
        truth=truth.reference,
        old_instances=None if truth.instances is None else truth.instances[0],
        new_instances=None if truth.instances is None else truth.instances[1],
    )
    return evaluate_inputs(
        name,
        embedder.model_id,
        inputs,
        embedded,
        kind_of=truth.kinds[1],
        class_of={obj.symbol: obj.semantic_label for obj in b.objects},
        visual_threshold=visual_threshold,
        thresholds=thresholds,
        out=out,
        progress=progress,
    )


def run_sessions(args: argparse.Namespace) -> int:
    """``react-sg evaluate A B ... --gt FILE``: print the summary and sweep tables; 2 on a bad input."""
    if args.all:
        logger.error("--all evaluates the simulated replicas; with --gt, name the sessions instead")
        return 2
    try:
        thresholds = sweep_grid(args.sweep_max, args.sweep_step)
        sessions = read_sessions([Path(p) for p in args.scene])
        truths = load_truths(args.gt, sessions)
    except (EvaluationInputError, ValueError) as exc:
        logger.error("%s", exc)
        return 2
    gamma, embedder = gamma_and_embedder(args)
    evaluations = [
        evaluate_pair(
            sessions[i],
            sessions[i + 1],
            truth,
            embedder,
            visual_threshold=gamma,
            thresholds=thresholds,
            out=args.out,
            progress=not args.no_progress,
        )
        for i, truth in enumerate(truths)
    ]
    # The tables are this command's answer, for the person who ran it: stdout, not the log.
    print(f"model {embedder.model_id}, γ = {gamma:g}\n\n{format_summary(evaluations)}")  # noqa: T201
    for e in evaluations:
        print(f"## {e.scene}: F1 against γ\n\n{format_sweep(e.sweep, e.reid.sweep)}")  # noqa: T201
        print(f"{e.scene}: {e.table_path}, {e.plot_path}")  # noqa: T201
    return 0


# --- train --------------------------------------------------------------------------------------------------


def session_nodes(sessions: Sequence[SessionData], truths: Sequence[PairTruthSet]) -> dict[str, list[NodeViews]]:
    """Every session's nodes grouped into identities by the truth: one kind (or physical object) is one.

    Kinds are joined across pairs through the session the pairs share (B of A → B is A of B → C), so a
    chair of the first session and its kind in the third are one identity.
    """
    parent: dict[tuple[int, str], tuple[int, str]] = {}

    def find(x: tuple[int, str]) -> tuple[int, str]:
        while parent.setdefault(x, x) != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for i, truth in enumerate(truths):
        first: dict[str, tuple[int, str]] = {}
        for side in (0, 1):
            for node, kind in sorted(truth.kinds[side].items()):
                here = (i + side, node)
                if kind in first:
                    parent[find(here)] = find(first[kind])
                else:
                    first[kind] = here
                    find(here)
    groups: dict[str, list[NodeViews]] = {}
    for s, data in enumerate(sessions):
        frames = {frame.id: frame.rgb for frame in data.frames}
        for obj in sorted(data.objects, key=lambda o: o.symbol):
            root = find((s, obj.symbol))
            views = [(frames[v.frame_id], v.mask) for v in obj.views if v.pixel_count > 0]
            groups.setdefault(f"{sessions[root[0]].session_id}/{root[1]}", []).append(views)
    return groups


def training_nodes(session_paths: Sequence[Path], truth_paths: Sequence[Path]) -> dict[str, list[NodeViews]]:
    """Read the sessions and truth files (errors as :class:`EvaluationInputError`) and group the nodes."""
    sessions = read_sessions(session_paths)
    return session_nodes(sessions, load_truths(truth_paths, sessions))

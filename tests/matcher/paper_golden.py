"""Golden change sets of the paper's method: scenes, a canonical digest, and the file that pins them.

``paper_golden.json`` was written by this module from ``match_session`` as it stood before the react-sg
cues existed (commit "Paper mode pinned: golden change sets ..."), so paper mode can be checked to reproduce
that method bit for bit: every float is compared through ``float.hex``. Regenerate only when the paper
method itself is meant to change: ``.venv/bin/python tests/matcher/paper_golden.py --write``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

_HERE = Path(__file__).resolve().parent
if str(_HERE) not in sys.path:
    sys.path.insert(0, str(_HERE))

from matcher_scenes import random_map, random_session  # noqa: E402

from matcher import (  # noqa: E402
    ChangeSet,
    CoveredRegion,
    MapState,
    MatchParameters,
    Observation,
    build_map_state,
    load_reference_ground_truth,
    scene_from_reference_ground_truth,
)

GOLDEN = _HERE / "paper_golden.json"
# shared/ sits next to the checkout (in a worktree, next to the folder of worktrees): the first one found up.
GT_DIR = next(
    (p / "shared" / "data" / "react_gt" for p in _HERE.parents if (p / "shared" / "data" / "react_gt").is_dir()),
    _HERE.parents[3] / "shared" / "data" / "react_gt",
)
GT_FILES = ["gt_flat.yml", "gt_lab_front.yml", "gt_coffee_room.yml", "gt_study_hall.yml"]


@dataclasses.dataclass(frozen=True)
class GoldenScene:
    """One pinned input: a session, the map, the parameters' γ and gate, an optional covered region."""

    name: str
    session: tuple[Observation, ...]
    map_state: MapState
    visual_threshold: float
    max_travel_distance: float | None
    covered_region: CoveredRegion | None = None


def golden_scenes() -> Iterator[GoldenScene]:
    """The pinned scenes: seeded random ones (with gates and regions) and the four reference structures."""
    for seed in range(30):
        rng = np.random.default_rng(1000 + seed)
        gamma = float(rng.choice([0.0, 0.3, 1.0, 2.0, 6.0]))
        gate = None if seed % 3 == 0 else float(rng.uniform(0.5, 8.0))
        params = MatchParameters(visual_threshold=gamma, max_travel_distance=gate)
        map_state = random_map(rng, int(rng.integers(0, 14)), params)
        session = random_session(rng, int(rng.integers(0, 14)), with_embeddings=bool(seed % 4))
        region = None
        if seed % 5 == 1:
            region = CoveredRegion(polygons=(np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 10.0], [0.0, 10.0]]),))
        yield GoldenScene(f"random-{seed}", tuple(session), map_state, gamma, gate, region)
    for name in GT_FILES:
        truth = load_reference_ground_truth(GT_DIR / name)
        for seed in range(2):
            scene = scene_from_reference_ground_truth(truth, rng=np.random.default_rng(seed))
            params = MatchParameters(visual_threshold=1.5)
            yield GoldenScene(
                f"{name}-{seed}",
                scene.session_observations,
                build_map_state(scene.reference_observations, params),
                1.5,
                None,
            )


def canonical(value: object) -> object:
    """Plain JSON values with every float written exactly (``float.hex``), arrays as lists."""
    if isinstance(value, np.ndarray):
        return [canonical(v) for v in value.tolist()]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [canonical(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value).hex()
    if isinstance(value, np.integer):
        return int(value)
    return value


def digest(change_set: ChangeSet, fields: tuple[str, ...]) -> str:
    """SHA-256 of the canonical JSON of ``change_set`` restricted to ``fields`` (top-level names)."""
    plain = canonical(change_set)
    assert isinstance(plain, dict)
    text = json.dumps({k: plain[k] for k in fields}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


#: The change-set fields the golden file pins: everything the paper's method produced.
PINNED_FIELDS = (
    "matched",
    "absent",
    "new",
    "unobserved",
    "clusters",
    "visual_threshold",
    "cluster_merges",
    "max_travel_distance",
)


#: The decision fields the paper's method filled; fields added later must stay empty in paper mode.
PINNED_DECISION_FIELDS = ("kind", "observation_id", "object_id", "visual_distance", "travel_distance", "cost", "reason")


def decisions_digest(change_set: ChangeSet) -> str:
    """SHA-256 of the decisions' pinned fields, in order."""
    rows = []
    for decision in change_set.decisions:
        plain = canonical(decision)
        assert isinstance(plain, dict)
        rows.append({k: plain[k] for k in PINNED_DECISION_FIELDS})
    return hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()


def _write() -> None:
    from matcher import match_session

    out = {}
    for scene in golden_scenes():
        params = MatchParameters(visual_threshold=scene.visual_threshold, max_travel_distance=scene.max_travel_distance)
        cs = match_session(scene.session, scene.map_state, params, covered_region=scene.covered_region)
        out[scene.name] = {
            "change_set": digest(cs, PINNED_FIELDS),
            "decisions": decisions_digest(cs),
            "counts": [len(cs.matched), len(cs.new), len(cs.absent), len(cs.unobserved)],
        }
    GOLDEN.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        _write()

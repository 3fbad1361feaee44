"""Hand-built scenes with the cluster structure of the paper's four ground-truth files score F1 = 1."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from matcher import (
    MatchParameters,
    build_map_state,
    load_reference_ground_truth,
    match_session,
    scene_from_reference_ground_truth,
    score_reference,
)

GT_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "react_gt"
SCENES = ["gt_flat.yml", "gt_lab_front.yml", "gt_coffee_room.yml", "gt_study_hall.yml"]


@pytest.mark.parametrize("name", SCENES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_react_reference_scene_structure_scores_f1_one(name: str, seed: int) -> None:
    """REACT gets every Matched, Absent and New right, counted like the reference evaluator."""
    truth = load_reference_ground_truth(GT_DIR / name)
    scene = scene_from_reference_ground_truth(truth, rng=np.random.default_rng(seed))
    params = MatchParameters(visual_threshold=1.5)
    map_state = build_map_state(scene.reference_observations, params)
    score = score_reference(match_session(scene.session_observations, map_state, params), truth)
    assert (score.matched.f1, score.absent.f1, score.new.f1) == (1.0, 1.0, 1.0)
    assert score.matched.tp == truth.num_matches()
    assert score.absent.tp == truth.num_absent() and score.new.tp == truth.num_new()

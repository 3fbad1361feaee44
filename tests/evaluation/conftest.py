"""Shared fixtures: the tiny generated scene evaluated once per test session with the service's defaults."""

from __future__ import annotations

from pathlib import Path

import pytest

from lab.evaluation import DEFAULT_SWEEP_MAX, DEFAULT_SWEEP_STEP, SceneEvaluation, evaluate_scene, sweep_grid
from lab.sim.robot import RobotSettings
from lab.sim.scenes import scene_from_name
from service.settings import Settings
from tests.helpers import TINY_SCENE

#: Sparse stops so the tiny scene renders in about two seconds.
TINY_STOP_SPACING = 1.5


@pytest.fixture(scope="session")
def eval_dirs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(evaluation output, simulation cache) directories shared by the evaluation tests."""
    root = tmp_path_factory.mktemp("evaluation")
    return root / "out", root / "sim"


@pytest.fixture(scope="session")
def tiny_evaluation(eval_dirs: tuple[Path, Path]) -> SceneEvaluation:
    """The tiny scene evaluated with the service's default model and γ over the default sweep."""
    from matcher.embedding import load_embedder

    out, sim = eval_dirs
    settings = Settings()
    return evaluate_scene(
        scene_from_name(TINY_SCENE),
        load_embedder(settings.embedding_model),
        visual_threshold=settings.default_visual_threshold,
        thresholds=sweep_grid(DEFAULT_SWEEP_MAX, DEFAULT_SWEEP_STEP),
        out=out,
        sim_out=sim,
        settings=RobotSettings(stop_spacing=TINY_STOP_SPACING),
        progress=False,
    )

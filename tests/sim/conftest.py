"""Shared fixtures of the simulator tests: one tiny generated scene, rendered once per test session."""

from __future__ import annotations

import pytest

from lab.sim.robot import RenderedSession, RobotSettings, render_session
from lab.sim.scenes import SceneSpec, scene_from_name
from tests.helpers import TINY_SCENE


@pytest.fixture(scope="session")
def tiny_spec() -> SceneSpec:
    """A small generated room with two sessions."""
    return scene_from_name(TINY_SCENE, sessions=2)


@pytest.fixture(scope="session")
def tiny_settings() -> RobotSettings:
    """Sparse stops so the tiny scene renders in about a second."""
    return RobotSettings(stop_spacing=1.5)


@pytest.fixture(scope="session")
def tiny_rendered(tiny_spec: SceneSpec, tiny_settings: RobotSettings) -> RenderedSession:
    """Session 1 of the tiny scene, rendered."""
    return render_session(tiny_spec, 0, tiny_settings)

"""The service's matching defaults: settings pick the method and cues, maps give γ, sessions may override."""

from __future__ import annotations

import pytest
from sqlalchemy.orm import Session

from graph_store import maps, sessions
from matcher import MatchMethod
from service.matching import parameters_for, recorded_parameters
from service.settings import MatchingSettings, Settings


def test_settings_matching_defaults_are_react_sg_with_the_tuned_cues() -> None:
    """A new service matches with react-sg: viewpoint whitening at a calibrated 1.25 σ, the large objects'
    Absent/New cost, the size cue at 20 %, the size-checked in-place rematch and the last rematch at 1.2 γ on
    (chosen on the tuning scenes), view novelty off."""
    params = Settings().matching.parameters()
    assert params.method is MatchMethod.REACT_SG
    assert (params.whitening, params.calibrated_threshold) == (3.0, 1.25)
    assert (params.unmatched_cost_large, params.large_extent) == (0.5, 0.5)
    assert (params.in_place_radius, params.in_place_factor, params.in_place_size_tolerance) == (0.3, 1.2, 0.2)
    assert (params.size_tolerance, params.unmatched_cost, params.novelty_ratio) == (0.2, None, None)
    assert params.rematch_factor == 1.2 and recorded_parameters(params)["rematch_factor"] == 1.2
    assert params.unmatched_cost_for("chair", 0.9) == 0.5 and params.unmatched_cost_for("mug", 0.18) is None
    recorded = recorded_parameters(params)
    assert (recorded["unmatched_cost_large"], recorded["large_extent"]) == (0.5, 0.5)
    assert (recorded["in_place_radius"], recorded["in_place_factor"], recorded["in_place_size_tolerance"]) == (
        0.3,
        1.2,
        0.2,
    )


def test_settings_matching_from_environment_selects_paper(monkeypatch: pytest.MonkeyPatch) -> None:
    """REACT_MATCHING__METHOD=paper runs the paper's method service-wide."""
    monkeypatch.setenv("REACT_MATCHING__METHOD", "paper")
    assert Settings().matching.parameters().paper


def test_settings_matching_viewpoint_cues_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """Viewpoint whitening, its calibrated γ and per-class Absent/New costs are set service-wide by environment."""
    monkeypatch.setenv("REACT_MATCHING__WHITENING", "3")
    monkeypatch.setenv("REACT_MATCHING__CALIBRATED_THRESHOLD", "1.25")
    monkeypatch.setenv("REACT_MATCHING__UNMATCHED_COST_BY_CLASS", '{"chair": 0.5}')
    params = Settings().matching.parameters()
    assert (params.whitening, params.calibrated_threshold) == (3.0, 1.25)
    assert params.unmatched_cost_for("chair") == 0.5 and params.unmatched_cost_for("mug") is None
    recorded = recorded_parameters(params)
    assert (recorded["whitening"], recorded["calibrated_threshold"]) == (3.0, 1.25)


def test_settings_matching_cues_switched_off_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """REACT_MATCHING__WHITENING=off, REACT_MATCHING__UNMATCHED_COST_LARGE=none and
    REACT_MATCHING__IN_PLACE_RADIUS=off switch the default cues off."""
    monkeypatch.setenv("REACT_MATCHING__WHITENING", "off")
    monkeypatch.setenv("REACT_MATCHING__UNMATCHED_COST_LARGE", "none")
    monkeypatch.setenv("REACT_MATCHING__IN_PLACE_RADIUS", "none")
    params = Settings().matching.parameters()
    assert (params.whitening, params.unmatched_cost_large, params.in_place_radius) == (None, None, None)
    assert params.unmatched_cost_for("chair", 0.9) is None


def test_settings_matching_bad_class_cost_names_field() -> None:
    """A per-class cost that is not positive is refused naming the class."""
    with pytest.raises(ValueError, match=r"unmatched_cost_by_class\['chair'\] must be a class name with metres > 0"):
        MatchingSettings(unmatched_cost_by_class={"chair": 0.0})


def test_parameters_for_map_gamma_on_defaults_session_overrides(db: Session) -> None:
    """γ comes from the map, method and cues from the defaults, and a session's own parameters win."""
    model = maps.ensure_embedding_model(db, name="test-model", version="settings", dim=4)
    lab = maps.add_map(db, name="settings-lab", visual_threshold=0.41, embedding_model_id=model.id)
    plain = sessions.ensure_session(db, map_id=lab.id, robot="spot", external_id="s1")
    defaults = MatchingSettings(unmatched_cost=2.0).parameters()
    params = parameters_for(db, plain.id, defaults)
    assert (params.visual_threshold, params.unmatched_cost, params.method) == (0.41, 2.0, MatchMethod.REACT_SG)
    chosen = sessions.ensure_session(
        db, map_id=lab.id, robot="spot", external_id="s2", parameters={"method": "paper", "unmatched_cost": 3.0}
    )
    overridden = parameters_for(db, chosen.id, defaults)
    assert overridden.paper and overridden.unmatched_cost == 3.0
    assert recorded_parameters(overridden)["method"] == "paper"

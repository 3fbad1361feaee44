"""``react-sg evaluate`` on a tiny generated scene: scores, sweep table, plot, embedding cache, CLI."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import pytest

from lab.evaluation import SceneEvaluation, add_arguments, robot_settings, sweep_grid
from matcher import SWEEP_THRESHOLDS
from service.cli import main
from tests.evaluation.conftest import TINY_SCENE, TINY_STOP_SPACING

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _table_gammas(table: str, method: str) -> list[float]:
    return [float(m.group(1)) for m in re.finditer(rf"^\| {method} \| ([0-9.]+) \|", table, flags=re.MULTILINE)]


def test_sweep_grid_defaults_and_paper_flags_give_26_points() -> None:
    """0..2 step 0.08 and the paper's 0..5 step 0.2 both give 26 evenly spaced γ values."""
    ours = sweep_grid(2.0, 0.08)
    assert len(ours) == 26 and ours[0] == 0.0 and ours[-1] == pytest.approx(2.0) and ours[3] == 0.24
    assert sweep_grid(5.0, 0.2) == SWEEP_THRESHOLDS


def test_sweep_grid_bad_step_raises() -> None:
    """A step that is not positive is refused by name."""
    with pytest.raises(ValueError, match="step"):
        sweep_grid(2.0, 0.0)


def test_evaluate_tiny_scene_default_gamma_react_f1_is_one(tiny_evaluation: SceneEvaluation) -> None:
    """REACT's change set scores F1 = 1 on Matched, New and Absent at the service's default γ."""
    react = tiny_evaluation.method("react").reference
    assert (react.matched.f1, react.new.f1, react.absent.f1) == (1.0, 1.0, 1.0)
    assert react.total_travel_distance > 0
    assert tiny_evaluation.reid.scores.n_nodes > 0
    per_class = tiny_evaluation.reid.per_class
    assert per_class is not None and per_class.n_pairs <= tiny_evaluation.reid.scores.n_pairs


def test_evaluate_tiny_scene_sweep_table_has_gamma_grid(tiny_evaluation: SceneEvaluation) -> None:
    """The written sweep table has one row per γ of the default grid for each method."""
    table = tiny_evaluation.table_path.read_text(encoding="utf-8")
    for method in ("react", "greedy"):
        assert _table_gammas(table, method) == pytest.approx(list(sweep_grid(2.0, 0.08)))


def test_evaluate_tiny_scene_plot_is_nonempty_png(tiny_evaluation: SceneEvaluation) -> None:
    """The F1-against-γ figure is a PNG file of nonzero size."""
    data = tiny_evaluation.plot_path.read_bytes()
    assert len(data) > len(PNG_MAGIC) and data.startswith(PNG_MAGIC)


def test_evaluate_cli_rerun_uses_cache_and_paper_grid(
    tiny_evaluation: SceneEvaluation, eval_dirs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """A CLI re-run reads the cached node embeddings, sweeps the paper's grid and prints the summary."""
    out, sim = eval_dirs
    cached = list((out / "embeddings").rglob("*.npz"))
    argv = ["evaluate", TINY_SCENE, "--out", str(out), "--sim-out", str(sim), "--stop-spacing", str(TINY_STOP_SPACING)]
    assert main([*argv, "--sweep-max", "5", "--sweep-step", "0.2", "--no-progress"]) == 0
    assert list((out / "embeddings").rglob("*.npz")) == cached  # nothing re-embedded
    printed = capsys.readouterr().out
    assert "| generated |" in printed and tiny_evaluation.model_id in printed
    summary = json.loads((out / "generated" / "summary.json").read_text())
    assert [p["visual_threshold"] for p in summary["sweep"] if p["method"] == "react"] == list(SWEEP_THRESHOLDS)


def test_resolution_flag_sizes_the_camera_and_keeps_the_smallest_view_share() -> None:
    """640x480 renders four times the pixels, so a view needs four times the mask pixels; a bad size is refused."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    default = robot_settings(parser.parse_args(["flat"]))
    settings = robot_settings(parser.parse_args(["flat", "--resolution", "640x480", "--stop-spacing", "0.5"]))
    assert (settings.camera.width, settings.camera.height, settings.stop_spacing) == (640, 480, 0.5)
    assert settings.min_mask_pixels == 4 * default.min_mask_pixels
    assert settings.camera.vertical_fov_deg == default.camera.vertical_fov_deg
    for bad in ("640", "640x", "axb", "8x8"):
        with pytest.raises(SystemExit):
            parser.parse_args(["flat", "--resolution", bad])


def test_evaluate_cli_without_scene_exits_2() -> None:
    """Neither a scene nor --all is a usage error."""
    assert main(["evaluate"]) == 2


def test_train_cli_tiny_scene_writes_checkpoint_with_suggested_gamma(
    eval_dirs: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``react-sg train --scene`` trains one tiny epoch and writes a checkpoint whose card suggests a γ."""
    _, sim = eval_dirs
    checkpoint = tmp_path / "model.pt"
    argv = ["train", "--scene", TINY_SCENE, "--sim-out", str(sim), "--stop-spacing", str(TINY_STOP_SPACING)]
    argv += ["--out", str(checkpoint), "--epochs", "1", "--input-size", "32", "--no-progress", "--threads", "2"]
    assert main(argv) == 0
    card = json.loads(checkpoint.with_name(checkpoint.name + ".json").read_text())
    assert card["training"]["selected_epoch"] in (0, 1)
    assert card["training"]["suggested_threshold"] > 0
    assert "suggested γ" in capsys.readouterr().out


def test_train_cli_node_level_tiny_scene_writes_a_node_level_checkpoint(
    eval_dirs: tuple[Path, Path], tmp_path: Path
) -> None:
    """``react-sg train --node-level --scene`` trains the head on the scene's session-1 nodes, one per object."""
    _, sim = eval_dirs
    checkpoint = tmp_path / "node.pt"
    argv = ["train", "--node-level", "--scene", TINY_SCENE, "--sim-out", str(sim)]
    argv += ["--stop-spacing", str(TINY_STOP_SPACING), "--out", str(checkpoint), "--epochs", "1"]
    argv += ["--input-size", "32", "--no-progress", "--threads", "2"]
    assert main(argv) == 0
    training = json.loads(checkpoint.with_name(checkpoint.name + ".json").read_text())["training"]
    assert training["objective"] == "node" and training["nodes"] >= training["identities"] >= 2


def test_train_cli_node_level_from_crop_folders_exits_2(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Crop folders do not say which views are one node: --node-level with --data is refused, saying why."""
    (tmp_path / "a").mkdir()
    assert main(["train", "--node-level", "--data", str(tmp_path), "--out", str(tmp_path / "m.pt")]) == 2
    assert "--node-level needs --scene" in caplog.text

"""``react-sg evaluate A B --gt FILE`` and ``train --data A B --gt FILE`` on the simulator's own dumps and truth."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from lab.evaluation import SceneEvaluation
from lab.session_evaluation import load_truths, read_sessions, session_nodes
from service.cli import main
from tests.evaluation.conftest import TINY_STOP_SPACING

REPO = Path(__file__).resolve().parents[2]


def _scene_dir(eval_dirs: tuple[Path, Path]) -> Path:
    return eval_dirs[1] / "generated"


def _comparable(summary: dict[str, Any]) -> dict[str, Any]:
    """A summary without what legitimately differs between runs: the name and the embedding speed."""
    out = dict(summary)
    out.pop("scene")
    out["reid"] = {k: v for k, v in summary["reid"].items() if k != "views_per_second"}
    return out


def _builtin(evaluation: SceneEvaluation) -> dict[str, Any]:
    """The scene evaluation's summary as its summary.json holds it (the file itself: a later test rewrites it)."""
    summary: dict[str, Any] = json.loads(json.dumps(evaluation.to_json(), default=str))
    return summary


def _evaluate_sessions(scene: Path, out: Path, *truth: str) -> dict[str, Any]:
    argv = ["evaluate", str(scene / "session_1"), str(scene / "session_2"), "--out", str(out), "--no-progress"]
    for name in truth:
        argv += ["--gt", str(scene / name)]
    assert main(argv) == 0
    summary: dict[str, Any] = json.loads((out / "generated_1--generated_2" / "summary.json").read_text())
    return summary


def test_evaluate_sessions_sim_dumps_and_truth_reproduce_scene_evaluation(
    tiny_evaluation: SceneEvaluation, eval_dirs: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The simulator's dumps and truth file give the scene evaluation's numbers exactly (F1, ΣD, instance, re-id)."""
    scene = _scene_dir(eval_dirs)
    builtin = _builtin(tiny_evaluation)
    from_json = _evaluate_sessions(scene, tmp_path, "truth_1_2.json")
    assert _comparable(from_json) == _comparable(builtin)
    react = from_json["methods"][0]
    assert react["method"] == "react" and react["instance"] is not None
    printed = capsys.readouterr().out
    assert "| generated_1--generated_2 |" in printed and "| react | 0.4 |" in printed
    assert (tmp_path / "generated_1--generated_2" / "sweep.png").stat().st_size > 0


def test_evaluate_sessions_reference_yml_gives_reference_counts_without_instance_scores(
    tiny_evaluation: SceneEvaluation, eval_dirs: tuple[Path, Path], tmp_path: Path
) -> None:
    """The reference .yml alone reproduces the cluster-level scores and ΣD; with the .json too, everything."""
    scene = _scene_dir(eval_dirs)
    builtin = _builtin(tiny_evaluation)
    from_yml = _evaluate_sessions(scene, tmp_path, "gt_generated.yml")
    for ours, theirs in zip(from_yml["sweep"], builtin["sweep"], strict=True):
        assert ours["reference"] == theirs["reference"] and ours["instance"] is None
    both = _evaluate_sessions(scene, tmp_path, "gt_generated.yml", "truth_1_2.json")
    assert _comparable(both) == _comparable(builtin)


def _run_cli(*argv: str) -> subprocess.CompletedProcess[str]:
    # A model path that does not exist: a command that got as far as loading the model fails differently.
    env = {**os.environ, "PYTHONPATH": str(REPO), "REACT_EMBEDDING_MODEL": "/nonexistent/model.pt"}
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *argv], capture_output=True, text=True, env=env, cwd=REPO, timeout=120
    )


def _bad_inputs(scene: Path, tmp: Path) -> dict[str, tuple[list[str], str]]:
    """name -> (evaluate arguments, what the one error line must say)."""
    s1, s2 = str(scene / "session_1"), str(scene / "session_2")
    truth = json.loads((scene / "truth_1_2.json").read_text())
    wrong_sessions = tmp / "wrong_sessions.json"
    wrong_sessions.write_text(json.dumps({**truth, "sessions": ["x_1", "x_2"]}))
    missing_node = tmp / "missing_node.json"
    missing_node.write_text(json.dumps({**truth, "new": truth["new"][1:]}))
    not_json = tmp / "not_json.json"
    not_json.write_text("{pairs: [")
    counts = yaml.safe_load((scene / "gt_generated.yml").read_text())
    counts["num_nodes"][0] += 1
    wrong_count = tmp / "wrong_count.yml"
    wrong_count.write_text(yaml.safe_dump(counts))
    third = tmp / "session_3"
    shutil.copytree(scene / "session_2", third)
    meta = json.loads((third / "session.json").read_text())
    (third / "session.json").write_text(json.dumps({**meta, "session_id": "generated_3"}))
    return {
        "pair without truth": ([s1, s2, str(third), "--gt", str(scene / "truth_1_2.json")], "no truth file for"),
        "no such session": ([s1, str(tmp / "nowhere"), "--gt", str(scene / "truth_1_2.json")], "no such file or"),
        "not a dump": ([s1, str(tmp), "--gt", str(scene / "truth_1_2.json")], "not a session folder"),
        "no such truth": ([s1, s2, "--gt", str(tmp / "none.json")], "no such file"),
        "not json": ([s1, s2, "--gt", str(not_json)], "not JSON"),
        "other sessions": ([s1, s2, "--gt", str(wrong_sessions)], "is not a consecutive pair"),
        "node left out": ([s1, s2, "--gt", str(missing_node)], "nodes in neither pairs or new"),
        "count mismatch": ([s1, s2, "--gt", str(wrong_count)], "num_nodes[0]"),
        "one session": ([s1, "--gt", str(scene / "truth_1_2.json")], "at least two"),
    }


#: Run in a subprocess of their own: the real process's stderr and exit code.
IN_SUBPROCESS = ("no such session", "not json", "count mismatch")
#: The rest in this process (a subprocess costs seconds of imports on a busy machine).
IN_PROCESS = ("pair without truth", "not a dump", "no such truth", "other sessions", "node left out", "one session")


@pytest.mark.parametrize("case", IN_SUBPROCESS)
def test_evaluate_sessions_bad_input_subprocess_one_line_exit_2_before_model(
    case: str, tiny_scene: Path, tmp_path: Path
) -> None:
    """A bad path or file is one line on stderr, exit code 2, before the model (which does not exist) loads."""
    argv, says = _bad_inputs(tiny_scene, tmp_path)[case]
    done = _run_cli("evaluate", *argv, "--no-progress")
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in done.stderr


@pytest.mark.parametrize("case", IN_PROCESS)
def test_evaluate_sessions_bad_input_one_error_exit_2_before_model(
    case: str, tiny_scene: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each other bad input is one error record naming the problem, exit code 2, before the model loads."""
    monkeypatch.setenv("REACT_EMBEDDING_MODEL", "/nonexistent/model.pt")
    argv, says = _bad_inputs(tiny_scene, tmp_path)[case]
    assert main(["evaluate", *argv, "--no-progress"]) == 2
    errors = [r for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1 and says in errors[0].getMessage() and "\n" not in errors[0].getMessage()


def test_session_nodes_kinds_join_identities_across_pairs(tiny_scene: Path) -> None:
    """Nodes of one kind are one identity across both sessions; every node of both sessions is in one."""
    sessions = read_sessions([tiny_scene / "session_1", tiny_scene / "session_2"])
    truths = load_truths([tiny_scene / "truth_1_2.json"], sessions)
    groups = session_nodes(sessions, truths)
    kinds = set(truths[0].kinds[0].values()) | set(truths[0].kinds[1].values())
    assert len(groups) == len(kinds)
    assert sum(len(nodes) for nodes in groups.values()) == sum(len(s.objects) for s in sessions)


def test_train_cli_node_level_sessions_and_truth_writes_checkpoint(tiny_scene: Path, tmp_path: Path) -> None:
    """``train --node-level --data A B --gt TRUTH`` trains the head on the dumps' nodes grouped by the truth."""
    checkpoint = tmp_path / "node.pt"
    argv = ["train", "--node-level", "--data", str(tiny_scene / "session_1"), str(tiny_scene / "session_2")]
    argv += ["--gt", str(tiny_scene / "truth_1_2.json"), "--out", str(checkpoint), "--epochs", "1"]
    argv += ["--input-size", "32", "--no-progress", "--threads", "2"]
    assert main(argv) == 0
    training = json.loads(checkpoint.with_name(checkpoint.name + ".json").read_text())["training"]
    assert training["objective"] == "node" and training["nodes"] >= training["identities"] >= 2


def test_train_cli_gt_without_sessions_exits_2(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """--gt names the identities of sessions given with --data; with --scene it is refused, saying so."""
    argv = ["train", "--scene", "flat", "--gt", str(tmp_path / "t.json"), "--out", str(tmp_path / "m.pt")]
    assert main(argv) == 2
    assert "--gt goes with --data" in caplog.text


@pytest.fixture(scope="module")
def tiny_scene(eval_dirs: tuple[Path, Path]) -> Path:
    """The tiny generated scene simulated (cached) with its truth files, without evaluating it."""
    from lab.sim.output import simulate_scene
    from lab.sim.robot import RobotSettings
    from lab.sim.scenes import scene_from_name
    from tests.evaluation.conftest import TINY_SCENE

    return simulate_scene(
        scene_from_name(TINY_SCENE), eval_dirs[1], RobotSettings(stop_spacing=TINY_STOP_SPACING)
    ).directory


def test_train_cli_without_validation_split_says_so(
    tiny_scene: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    """``--val-fraction 0`` prints that there is no validation split, never "None" or "suggested γ -"."""
    argv = ["train", "--node-level", "--data", str(tiny_scene / "session_1"), str(tiny_scene / "session_2")]
    argv += ["--gt", str(tiny_scene / "truth_1_2.json"), "--out", str(tmp_path / "node.pt"), "--epochs", "1"]
    argv += ["--input-size", "32", "--no-progress", "--threads", "2", "--val-fraction", "0"]
    with caplog.at_level("INFO", logger="matcher.embedding"):
        assert main(argv) == 0
    out = capsys.readouterr().out
    assert "no validation split" in out and "suggested γ -" not in out and "None" not in out
    epochs = [r.getMessage() for r in caplog.records if r.getMessage().startswith("epoch ")]
    assert epochs and all("no validation split" in line and "None" not in line for line in epochs)

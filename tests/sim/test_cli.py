"""The simulate command: writes dumps, ground truth and a contact sheet, then answers from its cache."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import yaml

from lab.sim import cli
from react_sg_client.dump import read_dump
from tests.sim.conftest import TINY_SCENE


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    return parser.parse_args(argv)


def test_simulate_generated_scene_writes_outputs_then_caches(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A first run renders and writes everything; a second run with the same arguments is served from cache."""
    sheet = tmp_path / "sheet.png"
    argv = (TINY_SCENE, "--sessions", "2", "--out", str(tmp_path), "--width", "160", "--height", "120")
    assert cli.run(_args(*argv, "--contact-sheet", str(sheet))) == 0
    scene = tmp_path / "generated"
    sessions = [read_dump(scene / f"session_{i}") for i in (1, 2)]
    gt = yaml.safe_load((scene / "gt_generated.yml").read_text())
    assert gt["num_nodes"] == {0: len(sessions[0].objects), 1: len(sessions[1].objects)}
    assert sheet.stat().st_size > 0 and sessions[0].frames[0].rgb.shape == (120, 160, 3)
    assert "rendered" in capsys.readouterr().out
    assert cli.run(_args(*argv)) == 0
    assert "cached" in capsys.readouterr().out


def test_simulate_unknown_scene_exit_two(tmp_path: Path) -> None:
    """An unknown scene name exits with status 2 and writes nothing."""
    assert cli.run(_args("kitchen", "--out", str(tmp_path))) == 2
    assert not any(tmp_path.iterdir())

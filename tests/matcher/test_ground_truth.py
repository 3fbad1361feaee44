"""Ground-truth loaders: the reference .yml files and our instance-level truth files."""

from __future__ import annotations

from pathlib import Path

import pytest

from matcher import (
    InstanceTruth,
    InvalidInputError,
    dump_instance_truth,
    load_instance_truth,
    load_reference_ground_truth,
    parse_reference_ground_truth,
)

GT_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "react_gt"


@pytest.mark.parametrize(
    "name,matches,absent,new",
    [
        ("gt_flat.yml", 14, 2, 6),
        ("gt_lab_front.yml", 15, 3, 3),
        ("gt_coffee_room.yml", 13, 2, 2),
        ("gt_study_hall.yml", 38, 5, 3),
    ],
)
def test_load_reference_ground_truth_counts_match_paper_table(name: str, matches: int, absent: int, new: int) -> None:
    """The four files give the Matched / Absent / New counts of the paper's Table I."""
    truth = load_reference_ground_truth(GT_DIR / name)
    assert (truth.num_matches(), truth.num_absent(), truth.num_new()) == (matches, absent, new)
    assert all(isinstance(i, str) for i in truth.listed_old())


def test_parse_reference_ground_truth_missing_num_nodes_raises() -> None:
    """A file without num_nodes is refused saying what is missing."""
    with pytest.raises(InvalidInputError, match="num_nodes"):
        parse_reference_ground_truth({"matches": {}})


def test_parse_reference_ground_truth_too_few_nodes_raises() -> None:
    """num_nodes cannot be smaller than what is listed."""
    with pytest.raises(InvalidInputError, match="num_nodes is smaller"):
        parse_reference_ground_truth({"matches": {0: {0: [1, 2], 1: [3]}}, "num_nodes": {0: 1, 1: 1}})


def test_instance_truth_round_trip(tmp_path: Path) -> None:
    """Instance truth written as YAML reads back the same."""
    truth = InstanceTruth(sessions={"s1": {"O(1)": "chair-a"}, "s2": {"O(4)": "chair-a", "O(5)": "lamp"}})
    dump_instance_truth(truth, tmp_path / "truth.yml")
    loaded = load_instance_truth(tmp_path / "truth.yml")
    assert loaded.of_session("s2") == {"O(4)": "chair-a", "O(5)": "lamp"}
    with pytest.raises(InvalidInputError, match="no session 's3'"):
        loaded.of_session("s3")

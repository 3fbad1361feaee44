"""Ground-truth loaders: the reference .yml files and our instance-level truth files."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path
from typing import Any

import pytest

from matcher import (
    InstanceTruth,
    InvalidInputError,
    dump_instance_truth,
    load_instance_truth,
    load_reference_ground_truth,
    parse_reference_ground_truth,
)
from matcher.ground_truth import load_pair_truth, parse_pair_truth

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


# --- react-sg-truth/1: instance-level truth of one session pair --------------------------------------------

DOCS = Path(__file__).resolve().parents[2] / "docs" / "evaluation.md"


def _docs_example() -> dict[str, Any]:
    """The JSON example of docs/evaluation.md, as a reader would copy it."""
    text = DOCS.read_text(encoding="utf-8")
    block = text.split("```json\n", 1)[1].split("```", 1)[0]
    data: dict[str, Any] = json.loads(textwrap.dedent(block))
    return data


def test_pair_truth_docs_example_parses_and_counts() -> None:
    """The documented example is valid: its nodes check out and its kinds give the clusters seen in both."""
    truth = parse_pair_truth(_docs_example())
    a_nodes = {"O(0)", "O(1)", "O(3)"}
    b_nodes = {"O(0)", "O(1)", "O(2)", "O(4)"}
    truth.check_nodes(a_nodes, b_nodes)
    reference = truth.reference()
    assert reference.clusters == {"chair_1": (("O(0)", "O(3)"), ("O(2)",)), "table_1": (("O(1)",), ("O(0)",))}
    assert (reference.num_matches(), reference.num_absent(), reference.num_new()) == (2, 1, 2)
    a_keys, b_keys = truth.instance_keys()
    assert b_keys["O(2)"] == a_keys["O(0)"] and b_keys["O(4)"] not in a_keys.values()


def test_pair_truth_without_kinds_each_object_own_cluster() -> None:
    """Without kinds the reference clusters are the pairs themselves, so both scores count alike."""
    truth = parse_pair_truth({**_docs_example(), "kinds": None})
    clusters = truth.reference().clusters
    assert len(clusters) == 2 and all(len(a) == len(b) == 1 for a, b in clusters.values())


def test_pair_truth_round_trip_through_json() -> None:
    """to_json then parse gives the same truth, node ids decoded by the given function."""
    truth = parse_pair_truth(_docs_example())
    assert parse_pair_truth(json.loads(json.dumps(truth.to_json()))) == truth
    with_ids = {**_docs_example(), "absent": [3]}
    assert parse_pair_truth(with_ids, node_name=lambda i: f"O({i})").absent == ("O(3)",)


@pytest.mark.parametrize(
    "change,message",
    [
        ({"format": "react-sg-truth/2"}, r"format: expected 'react-sg-truth/1'"),
        ({"sessions": ["only-one"]}, r"sessions: expected the two session ids"),
        ({"pairs": [["O(0)"]]}, r"pairs\[0\]: expected \[A node, B node\]"),
        ({"absent": [""]}, r"absent\[0\]: expected a node symbol"),
        ({"absent": [3]}, r"absent\[0\]: expected a node symbol"),  # an id without a way to name it
        ({"extra": 1}, r"extra: unknown field"),
        ({"kinds": [{"O(0)": 5}, {}]}, r"kinds\[0\]\['O\(0\)'\]: expected a kind name"),
    ],
)
def test_parse_pair_truth_bad_field_raises_naming_it(change: dict[str, Any], message: str) -> None:
    """Each malformed field is refused by name and value."""
    with pytest.raises(InvalidInputError, match=message):
        parse_pair_truth({**_docs_example(), **change})


@pytest.mark.parametrize(
    "change,message",
    [
        ({"absent": ["O(9)"]}, r"absent\[0\]: 'O\(9\)' is not a node of session A \('lab_1'\)"),
        ({"absent": ["O(3)", "O(3)"]}, r"absent\[1\]: 'O\(3\)' of session A is listed twice \(also absent\[0\]\)"),
        ({"new": ["O(1)"]}, r"session B \('lab_2'\): nodes in neither pairs or new: \['O\(4\)'\]"),
        ({"pairs": [["O(0)", "O(2)"], ["O(1)", "O(2)"]]}, r"pairs\[1\]\[1\]: 'O\(2\)' of session B is listed twice"),
    ],
)
def test_pair_truth_check_nodes_wrong_node_raises_naming_it(change: dict[str, Any], message: str) -> None:
    """A node that is not in its session, listed twice, or left out is refused, saying where."""
    truth = parse_pair_truth({**_docs_example(), **change, "kinds": None})
    with pytest.raises(InvalidInputError, match=message):
        truth.check_nodes({"O(0)", "O(1)", "O(3)"}, {"O(0)", "O(1)", "O(2)", "O(4)"})


def test_load_pair_truth_not_json_names_the_file(tmp_path: Path) -> None:
    """A file that is not JSON is refused with its path."""
    path = tmp_path / "t.json"
    path.write_text("{pairs: [")
    with pytest.raises(InvalidInputError, match=r"t\.json: not JSON"):
        load_pair_truth(path)

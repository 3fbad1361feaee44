"""Scene specs: the four replicas follow Table I exactly, moves are small, the generator is seeded."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import yaml

from lab.sim.ground_truth import GroundTruth, from_placements, reference_yaml, type_counts
from lab.sim.scenes import REPLICAS, SceneSpec, parse_generator_spec, replica, scene_from_name
from react_sg_client.errors import SceneSpecError

REFERENCE_GT = Path(__file__).resolve().parents[3] / "shared" / "data" / "react_gt"

# The paper's Table I: session-1 counts per type, then what is new and absent in session 2.
TABLE_I = {
    "flat": (
        {
            "chair_1": 2,
            "table_1": 1,
            "table_2": 1,
            "picture_1": 2,
            "picture_2": 2,
            "bed_1": 1,
            "picture_3": 1,
            "picture_4": 1,
            "picture_5": 1,
            "lamp_1": 1,
            "journal_1": 1,
            "journal_2": 1,
        },
        {"chair_2": 1, "journal_3": 1, "bed_2": 1, "table_3": 1, "laptop_1": 1, "coffee_machine_1": 1},
        {"journal_2": 1, "bed_1": 1},
    ),
    "lab_front": ({"chair_1": 15, "table_1": 3}, {"chair_2": 1, "chair_3": 1, "chair_4": 1}, {"chair_1": 3}),
    "coffee_room": (
        {"chair_1": 7, "chair_2": 1, "chair_3": 2, "table_1": 1, "table_2": 1, "table_3": 1, "couch_1": 2},
        {"chair_4": 1, "chair_5": 1},
        {"chair_1": 1, "chair_3": 1},
    ),
    "study_hall": (
        {"chair_1": 25, "chair_2": 3, "chair_3": 2, "table_1": 10, "table_2": 1, "couch_1": 2},
        {"chair_1": 2, "chair_4": 1},
        {"chair_2": 1, "chair_3": 2, "table_1": 1, "couch_1": 1},
    ),
}


def _truth(spec: SceneSpec) -> GroundTruth:
    """Ground truth with symbols numbered in placement order (what rendering does, minus the walk)."""
    return from_placements(
        spec.name, [[(f"O({i})", p.instance, p.type_name) for i, p in enumerate(s)] for s in spec.sessions]
    )


@pytest.mark.parametrize("name", REPLICAS)
def test_replica_table_one_counts_match(name: str) -> None:
    """Session 1 counts, new and absent objects per type are exactly Table I's."""
    first, new, absent = TABLE_I[name]
    spec = replica(name)
    counts = type_counts(_truth(spec), 0, 1)
    assert dict(Counter(p.type_name for p in spec.sessions[0])) == first
    assert {t: c["new"] for t, c in counts.items() if c["new"]} == new
    assert {t: c["absent"] for t, c in counts.items() if c["absent"]} == absent


def _sizes(gt: dict[str, Any]) -> list[tuple[int, int]]:
    return sorted((len(c[0]), len(c[1])) for c in gt["matches"].values())


@pytest.mark.parametrize("name", ["lab_front", "coffee_room", "study_hall"])
def test_replica_reference_yaml_cluster_sizes_equal_paper(name: str) -> None:
    """Cluster sizes per session and node counts equal the paper's own ground-truth file."""
    ours = reference_yaml(_truth(replica(name)))
    theirs = yaml.safe_load((REFERENCE_GT / f"gt_{name}.yml").read_text())
    assert _sizes(ours) == _sizes(theirs)
    assert ours["num_nodes"] == theirs["num_nodes"]


def test_replica_flat_reference_yaml_within_paper() -> None:
    """Flat's clusters are the paper's minus one single object that Table I does not list (16 vs 15 nodes)."""
    ours = reference_yaml(_truth(replica("flat")))
    theirs = yaml.safe_load((REFERENCE_GT / "gt_flat.yml").read_text())
    mine = Counter((len(c[0]), len(c[1])) for c in ours["matches"].values())
    paper = Counter((len(c[0]), len(c[1])) for c in theirs["matches"].values())
    assert paper - mine == Counter({(1, 1): 1}) and not mine - paper
    assert (ours["num_nodes"][0] + 1, ours["num_nodes"][1] + 1) == (theirs["num_nodes"][0], theirs["num_nodes"][1])


@pytest.mark.parametrize("name", REPLICAS)
def test_replica_session_two_moves_small_and_some_swapped(name: str) -> None:
    """Kept objects move less than 0.4 m except swapped identical pairs, and at least one pair is swapped."""
    spec = replica(name)
    before = {p.instance: p for p in spec.sessions[0]}
    after = {p.instance: p for p in spec.sessions[1]}
    far = []
    for key in before.keys() & after.keys():
        if math.hypot(before[key].x - after[key].x, before[key].y - after[key].y) > 0.4:
            far.append(key)
    assert far, "no swap"
    for key in far:  # a far move is a swap: some identical instance stood there before
        a = after[key]
        assert any(
            b.type_name == a.type_name and b.instance != key and math.hypot(b.x - a.x, b.y - a.y) < 0.4
            for b in before.values()
        ), key


def test_replica_same_seed_same_spec() -> None:
    """A replica is a pure function of its seed; another seed moves objects differently."""
    assert replica("coffee_room") == replica("coffee_room")
    assert replica("coffee_room", seed=99) != replica("coffee_room")


def test_replica_more_sessions_evolve_from_table_one() -> None:
    """Sessions beyond 2 keep sessions 1 and 2 unchanged and add random changes."""
    three = replica("lab_front", sessions=3)
    assert three.sessions[:2] == replica("lab_front").sessions
    assert len(three.sessions) == 3


def test_generated_scene_sessions_seeded() -> None:
    """The generator gives N sessions, unique instances per session, identical output for the same seed."""
    spec = scene_from_name("generated:objects=25,size=9x7,seed=3", sessions=4)
    assert len(spec.sessions) == 4 and len(spec.sessions[0]) == 25
    assert spec == scene_from_name("generated:objects=25,size=9x7,seed=3", sessions=4)
    assert spec != scene_from_name("generated:objects=25,size=9x7,seed=4", sessions=4)
    keys = [{p.instance for p in s} for s in spec.sessions]
    assert keys[0] != keys[-1]


@pytest.mark.parametrize("text", ["generated:objects", "generated:colour=red", "generated:size=3x3", "kitchen"])
def test_scene_spec_malformed_raises(text: str) -> None:
    """Bad scene names and spec items raise SceneSpecError naming the spec."""
    with pytest.raises(SceneSpecError, match="scene"):
        scene_from_name(text)


def test_parse_generator_spec_flags_override() -> None:
    """--sessions and --seed override the spec string."""
    spec = parse_generator_spec("generated:objects=9,sessions=5,seed=1", sessions=2, seed=7)
    assert (spec.objects, spec.sessions, spec.seed) == (9, 2, 7)


@pytest.mark.slow
@pytest.mark.parametrize("name", REPLICAS)
def test_replica_rendered_ground_truth_matches_table_one(name: str) -> None:
    """Rendered replicas see every object, so their ground truth keeps Table I's counts."""
    from lab.sim.robot import render_session

    spec = replica(name)
    rendered = [render_session(spec, i) for i in (0, 1)]
    assert all(not r.unseen for r in rendered)
    types = {p.instance: p.type_name for s in spec.sessions for p in s}
    truth = from_placements(name, [[(k, v, types[v]) for k, v in r.identities.items()] for r in rendered])
    assert type_counts(truth, 0, 1) == type_counts(_truth(spec), 0, 1)

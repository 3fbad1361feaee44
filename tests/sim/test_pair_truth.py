"""The simulator's instance-level truth files (react-sg-truth/1) agree with its ground truth and .yml files."""

from __future__ import annotations

from lab.sim.ground_truth import from_placements, pair_truth, reference_yaml
from react_sg_client.session import decode_symbol

# Two chairs of one kind and a table; the table goes, one chair stays and one moves in, a lamp appears.
TRIPLES = [
    [("O(0)", "chair#1", "chair"), ("O(1)", "chair#2", "chair"), ("O(2)", "table#1", "table")],
    [("O(0)", "chair#2", "chair"), ("O(1)", "lamp#1", "lamp"), ("O(2)", "chair#3", "chair")],
]


def test_pair_truth_lists_pairs_absent_new_and_kinds() -> None:
    """Same instance -> a pair; only in A -> absent; only in B -> new; every node has its type as kind."""
    truth = pair_truth(from_placements("s", TRIPLES), 0, 1, ("s_1", "s_2"))
    assert truth.pairs == (("O(1)", "O(0)"),)
    assert truth.absent == ("O(0)", "O(2)") and truth.new == ("O(1)", "O(2)")
    assert truth.kinds is not None and truth.kinds[1] == {"O(0)": "chair", "O(1)": "lamp", "O(2)": "chair"}
    truth.check_nodes({"O(0)", "O(1)", "O(2)"}, {"O(0)", "O(1)", "O(2)"})


def test_pair_truth_reference_equals_reference_yaml_clusters() -> None:
    """The clusters derived from the truth file's kinds are the reference .yml's, node for node."""
    ground = from_placements("s", TRIPLES)
    derived = pair_truth(ground, 0, 1, ("s_1", "s_2")).reference()
    yml = reference_yaml(ground, 0, 1)
    from_yml = sorted(
        (tuple(sorted(decode_symbol(i) for i in sides[0])), tuple(sorted(decode_symbol(i) for i in sides[1])))
        for sides in yml["matches"].values()
    )
    assert sorted(derived.clusters.values()) == from_yml
    assert (derived.old_num_nodes, derived.new_num_nodes) == (yml["num_nodes"][0], yml["num_nodes"][1])

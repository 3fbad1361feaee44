"""Ground truth of simulated sessions: which node is which physical object, in two granularities.

*Instance level*: every node symbol of every session maps to the physical instance key of the scene spec
(``"chair_1#07"``), so a matcher's decision is right only when it picks the same physical object.

*Cluster level*, in the reference ``.yml`` format of the paper's code (``data/react_gt/gt_*.yml``)::

    matches: {gt_cluster: {0: [node ids in session a], 1: [node ids in session b]}}
    num_nodes: {0: n_a, 1: n_b}

A ground-truth cluster is one object type (identical-looking objects); as in the reference files only types
present in both sessions are listed, and node ids are the 64-bit Spark-DSG ids of the symbols.

*Instance level between two sessions*, in the ``react-sg-truth/1`` JSON that ``react-sg evaluate A B --gt``
reads (:class:`matcher.ground_truth.PairTruth`): pairs, absent and new node symbols, and each node's kind.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from matcher.ground_truth import PairTruth
from react_sg_client.session import encode_symbol


@dataclass(frozen=True)
class GroundTruth:
    """Instance identities per session (symbol → instance key) and each instance's type."""

    scene: str
    sessions: tuple[Mapping[str, str], ...]
    instance_types: Mapping[str, str]

    def to_json(self) -> dict[str, Any]:
        """A JSON-compatible form (``ground_truth.json`` of a simulated scene)."""
        return {
            "scene": self.scene,
            "sessions": [dict(sorted(s.items(), key=lambda kv: encode_symbol(kv[0]))) for s in self.sessions],
            "instance_types": dict(sorted(self.instance_types.items())),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> GroundTruth:
        """Inverse of :meth:`to_json`."""
        return cls(data["scene"], tuple(dict(s) for s in data["sessions"]), dict(data["instance_types"]))

    def changes(self, a: int, b: int) -> tuple[set[str], set[str], set[str]]:
        """Instances matched (in both), absent (only in ``a``) and new (only in ``b``) between two sessions."""
        before, after = set(self.sessions[a].values()), set(self.sessions[b].values())
        return before & after, before - after, after - before


def reference_yaml(truth: GroundTruth, a: int = 0, b: int = 1) -> dict[str, Any]:
    """The cluster-level ground truth of sessions ``a`` → ``b`` in the reference ``.yml`` structure."""
    groups: dict[str, tuple[list[int], list[int]]] = {}
    for slot, index in enumerate((a, b)):
        for symbol, instance in truth.sessions[index].items():
            groups.setdefault(truth.instance_types[instance], ([], []))[slot].append(encode_symbol(symbol))
    matches: dict[int, dict[int, list[int]]] = {}
    for type_name in sorted(groups):
        first, second = groups[type_name]
        if first and second:
            matches[len(matches)] = {0: sorted(first), 1: sorted(second)}
    return {"matches": matches, "num_nodes": {0: len(truth.sessions[a]), 1: len(truth.sessions[b])}}


def pair_truth(truth: GroundTruth, a: int, b: int, session_ids: tuple[str, str]) -> PairTruth:
    """Sessions ``a`` → ``b`` as an instance-level truth file (``react-sg-truth/1``), kinds included."""
    node_of_a = {instance: symbol for symbol, instance in truth.sessions[a].items()}
    pairs, new = [], []
    for symbol, instance in sorted(truth.sessions[b].items(), key=lambda kv: encode_symbol(kv[0])):
        if instance in node_of_a:
            pairs.append((node_of_a[instance], symbol))
        else:
            new.append(symbol)
    seen = set(truth.sessions[b].values())
    absent = [s for s, i in sorted(truth.sessions[a].items(), key=lambda kv: encode_symbol(kv[0])) if i not in seen]
    kinds = tuple({s: truth.instance_types[i] for s, i in truth.sessions[side].items()} for side in (a, b))
    return PairTruth(
        sessions=session_ids,
        pairs=tuple(pairs),
        absent=tuple(absent),
        new=tuple(new),
        kinds=(kinds[0], kinds[1]),
    )


def type_counts(truth: GroundTruth, a: int, b: int) -> dict[str, dict[str, int]]:
    """Per type: how many instances are matched, absent and new from session ``a`` to ``b``."""
    matched, absent, new = truth.changes(a, b)
    out: dict[str, dict[str, int]] = {}
    for label, instances in (("matched", matched), ("absent", absent), ("new", new)):
        for instance in instances:
            counts = out.setdefault(truth.instance_types[instance], {"matched": 0, "absent": 0, "new": 0})
            counts[label] += 1
    return out


def from_placements(scene: str, sessions: Sequence[Sequence[tuple[str, str, str]]]) -> GroundTruth:
    """Build ground truth from ``(symbol, instance, type_name)`` triples per session."""
    types: dict[str, str] = {}
    identities = []
    for session in sessions:
        identities.append({symbol: instance for symbol, instance, _ in session})
        types.update({instance: type_name for _, instance, type_name in session})
    return GroundTruth(scene, tuple(identities), types)

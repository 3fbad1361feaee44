"""Ground truth for evaluation: the reference evaluator's cluster-level files and our instance-level ones.

Reference format (``data/react_gt/*.yml`` of the paper's code)::

    matches:            # one entry per ground-truth cluster present in both scans
      0:                # gt cluster
        0: [node ids of the cluster in scan 0]
        1: [node ids of the cluster in scan 1]
    num_nodes: {0: 15, 1: 15}

A node listed in neither scan's side of any cluster is *completely* absent (scan 0) or new (scan 1). Inside a
cluster, surplus nodes of scan 0 are absent and of scan 1 new, and any pairing counts as a correct match.

Instance-level format (ours; names the physical object behind every observation)::

    sessions:
      <session key>:
        <observation id>: <physical object key>

Instance level between two sessions A → B (ours, ``react-sg-truth/1``; ``docs/evaluation.md``), JSON::

    {"format": "react-sg-truth/1",
     "sessions": ["flat_1", "flat_2"],          # the session ids of A and B
     "pairs": [["O(1)", "O(4)"], ...],           # [node of A, node of B]: one physical object in both
     "absent": ["O(7)"],                         # nodes of A whose object is gone in B
     "new": ["O(12)"],                           # nodes of B whose object is not in A
     "kinds": [{"O(1)": "chair_1", ...}, {...}]} # optional: the kind of object of each node of A and of B

Every node of A is in exactly one of ``pairs`` or ``absent``, every node of B in one of ``pairs`` or ``new``.
Nodes are symbols or 64-bit Spark-DSG node ids. ``kinds`` gives the reference evaluator's clusters (one per
kind seen in both); without it each physical object is its own kind, and both scores count the same.

Loading YAML needs PyYAML, imported only when a file is read so ``import matcher`` stays light.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from matcher.errors import InvalidInputError


@dataclass(frozen=True)
class ReferenceGroundTruth:
    """Cluster-level truth between two scans, as the reference evaluator reads it.

    ``clusters`` maps a gt cluster key to ``(old ids, new ids)``: node ids (as strings) in the old and new
    scan. ``old_num_nodes`` / ``new_num_nodes`` count every node of each scan, listed or not.
    """

    clusters: Mapping[str, tuple[tuple[str, ...], tuple[str, ...]]]
    old_num_nodes: int
    new_num_nodes: int

    def num_matches(self) -> int:
        """How many matches a perfect matcher makes: per cluster, the smaller side."""
        return sum(min(len(old), len(new)) for old, new in self.clusters.values())

    def num_absent(self) -> int:
        """How many old nodes are absent in the new scan."""
        return self.old_num_nodes - self.num_matches()

    def num_new(self) -> int:
        """How many new-scan nodes are new objects."""
        return self.new_num_nodes - self.num_matches()

    def listed_old(self) -> frozenset[str]:
        """Old-scan nodes that belong to some cluster seen in both scans."""
        return frozenset(i for old, _ in self.clusters.values() for i in old)

    def listed_new(self) -> frozenset[str]:
        """New-scan nodes that belong to some cluster seen in both scans."""
        return frozenset(i for _, new in self.clusters.values() for i in new)


def parse_reference_ground_truth(
    data: Mapping[Any, Any], *, old_scan: int = 0, new_scan: int = 1
) -> ReferenceGroundTruth:
    """Build ground truth from the parsed YAML mapping of a reference file."""
    try:
        matches = data["matches"]
        num_nodes = data["num_nodes"]
        old_n, new_n = int(num_nodes[old_scan]), int(num_nodes[new_scan])
    except (KeyError, TypeError, ValueError) as exc:
        raise InvalidInputError(
            f"ground truth needs 'matches' and 'num_nodes' for scans {old_scan}, {new_scan}: {exc}"
        ) from None
    clusters: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {}
    for key, sides in dict(matches).items():
        try:
            old = tuple(str(i) for i in sides.get(old_scan, []) or [])
            new = tuple(str(i) for i in sides.get(new_scan, []) or [])
        except AttributeError:
            raise InvalidInputError(f"matches[{key!r}] must map scan ids to node lists, got {sides!r}") from None
        clusters[str(key)] = (old, new)
    truth = ReferenceGroundTruth(clusters=clusters, old_num_nodes=old_n, new_num_nodes=new_n)
    if len(truth.listed_old()) > old_n or len(truth.listed_new()) > new_n:
        raise InvalidInputError("num_nodes is smaller than the number of listed nodes")
    return truth


def load_reference_ground_truth(path: str | Path, *, old_scan: int = 0, new_scan: int = 1) -> ReferenceGroundTruth:
    """Read a reference ``gt_*.yml`` file."""
    import yaml

    with open(path, encoding="utf-8") as handle:
        data = yaml.safe_load(handle)
    if not isinstance(data, Mapping):
        raise InvalidInputError(f"{path}: expected a mapping at the top level")
    return parse_reference_ground_truth(data, old_scan=old_scan, new_scan=new_scan)


@dataclass(frozen=True)
class InstanceTruth:
    """Which physical object each observation of each session shows: session -> observation id -> key."""

    sessions: Mapping[str, Mapping[str, str]]

    def of_session(self, session: str) -> Mapping[str, str]:
        """Observation id -> physical object key for one session."""
        if session not in self.sessions:
            raise InvalidInputError(f"instance truth has no session {session!r}")
        return self.sessions[session]


def parse_instance_truth(data: Mapping[Any, Any]) -> InstanceTruth:
    """Build instance truth from a parsed mapping ``{"sessions": {session: {observation: object}}}``."""
    sessions = data.get("sessions") if isinstance(data, Mapping) else None
    if not isinstance(sessions, Mapping):
        raise InvalidInputError("instance truth needs a 'sessions' mapping")
    parsed: dict[str, dict[str, str]] = {}
    for session, table in sessions.items():
        if not isinstance(table, Mapping):
            raise InvalidInputError(f"sessions[{session!r}] must map observation ids to object keys")
        parsed[str(session)] = {str(k): str(v) for k, v in table.items()}
    return InstanceTruth(sessions=parsed)


def load_instance_truth(path: str | Path) -> InstanceTruth:
    """Read an instance-level truth YAML file."""
    import yaml

    with open(path, encoding="utf-8") as handle:
        return parse_instance_truth(yaml.safe_load(handle))


def dump_instance_truth(truth: InstanceTruth, path: str | Path) -> None:
    """Write instance truth as YAML (the format ``load_instance_truth`` reads)."""
    import yaml

    data = {"sessions": {s: dict(t) for s, t in truth.sessions.items()}}
    with open(path, "w", encoding="utf-8") as handle:
        yaml.safe_dump(data, handle, sort_keys=True)


#: The ``format`` field of an instance-level truth file of one session pair (``docs/evaluation.md``).
PAIR_TRUTH_FORMAT = "react-sg-truth/1"


@dataclass(frozen=True)
class PairTruth:
    """Instance-level truth between two sessions A → B: which node of B is which node of A.

    ``pairs`` are ``(A node, B node)``: one physical object seen in both; ``absent`` nodes of A gone in B;
    ``new`` nodes of B not in A. ``kinds`` (optional) name each node's kind of object per session
    (identical-looking objects share one); without it every physical object is its own kind.
    """

    sessions: tuple[str, str]
    pairs: tuple[tuple[str, str], ...]
    absent: tuple[str, ...]
    new: tuple[str, ...]
    kinds: tuple[Mapping[str, str], Mapping[str, str]] | None = None

    def instance_keys(self) -> tuple[dict[str, str], dict[str, str]]:
        """(A node -> object key, B node -> object key): a paired B node gets its A node's key."""
        a = {node: f"a:{node}" for node, _ in self.pairs} | {node: f"a:{node}" for node in self.absent}
        b = {b_node: f"a:{a_node}" for a_node, b_node in self.pairs} | {node: f"b:{node}" for node in self.new}
        return a, b

    def kind_of(self) -> tuple[dict[str, str], dict[str, str]]:
        """(A node -> kind, B node -> kind): ``kinds`` when given, else each object's own key."""
        if self.kinds is not None:
            return dict(self.kinds[0]), dict(self.kinds[1])
        return self.instance_keys()

    def reference(self) -> ReferenceGroundTruth:
        """The cluster-level truth the reference evaluator counts with: one cluster per kind seen in both."""
        kind_a, kind_b = self.kind_of()
        groups: dict[str, tuple[list[str], list[str]]] = {}
        for side, kinds in enumerate((kind_a, kind_b)):
            for node, kind in kinds.items():
                groups.setdefault(kind, ([], []))[side].append(node)
        clusters = {
            kind: (tuple(sorted(old)), tuple(sorted(new))) for kind, (old, new) in sorted(groups.items()) if old and new
        }
        return ReferenceGroundTruth(clusters=clusters, old_num_nodes=len(kind_a), new_num_nodes=len(kind_b))

    def check_nodes(self, a_nodes: Collection[str], b_nodes: Collection[str]) -> None:
        """Raise InvalidInputError unless every node of A and of B is listed exactly once, and nothing else."""
        for side, name, nodes, listed in (
            (
                0,
                "A",
                a_nodes,
                [(f"pairs[{i}][0]", a) for i, (a, _) in enumerate(self.pairs)]
                + [(f"absent[{i}]", n) for i, n in enumerate(self.absent)],
            ),
            (
                1,
                "B",
                b_nodes,
                [(f"pairs[{i}][1]", b) for i, (_, b) in enumerate(self.pairs)]
                + [(f"new[{i}]", n) for i, n in enumerate(self.new)],
            ),
        ):
            session = self.sessions[side]
            seen: dict[str, str] = {}
            for where, node in listed:
                if node not in nodes:
                    raise InvalidInputError(f"{where}: {node!r} is not a node of session {name} ({session!r})")
                if node in seen:
                    raise InvalidInputError(f"{where}: {node!r} of session {name} is listed twice (also {seen[node]})")
                seen[node] = where
            missing = sorted(set(nodes) - set(seen))
            if missing:
                what = "pairs or absent" if side == 0 else "pairs or new"
                raise InvalidInputError(
                    f"session {name} ({session!r}): nodes in neither {what}: {missing[:5]}"
                    + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
                )
            if self.kinds is not None:
                unnamed = sorted(set(nodes) - set(self.kinds[side]))
                if unnamed:
                    raise InvalidInputError(f"kinds[{side}]: no kind for nodes {unnamed[:5]} of session {name}")

    def to_json(self) -> dict[str, Any]:
        """The JSON form :func:`parse_pair_truth` reads."""
        data: dict[str, Any] = {
            "format": PAIR_TRUTH_FORMAT,
            "sessions": list(self.sessions),
            "pairs": [list(pair) for pair in self.pairs],
            "absent": list(self.absent),
            "new": list(self.new),
        }
        if self.kinds is not None:
            data["kinds"] = [dict(sorted(k.items())) for k in self.kinds]
        return data


def _node_list(value: object, where: str, node_name: Callable[[int], str] | None) -> list[str]:
    if not isinstance(value, list):
        raise InvalidInputError(f"{where}: expected a list of nodes, got {type(value).__name__}")
    return [_node(item, f"{where}[{i}]", node_name) for i, item in enumerate(value)]


def _node(value: object, where: str, node_name: Callable[[int], str] | None) -> str:
    if isinstance(value, str) and value:
        return value
    if isinstance(value, int) and not isinstance(value, bool) and node_name is not None:
        try:
            return node_name(value)
        except (ValueError, OverflowError) as exc:
            raise InvalidInputError(f"{where}: {value!r} is not a node id: {exc}") from None
    raise InvalidInputError(f"{where}: expected a node symbol such as 'O(3)' or a node id, got {value!r}")


def parse_pair_truth(data: object, *, node_name: Callable[[int], str] | None = None) -> PairTruth:
    """Validate a parsed ``react-sg-truth/1`` document (see the module docstring).

    Nodes are symbols (``"O(3)"``) or, with ``node_name`` to turn them into symbols, integer node ids.
    """
    if not isinstance(data, Mapping):
        raise InvalidInputError(f"truth: expected a JSON object, got {type(data).__name__}")
    if data.get("format") != PAIR_TRUTH_FORMAT:
        raise InvalidInputError(f"format: expected {PAIR_TRUTH_FORMAT!r}, got {data.get('format')!r}")
    unknown = sorted(set(data) - {"format", "sessions", "pairs", "absent", "new", "kinds"})
    if unknown:
        raise InvalidInputError(f"{unknown[0]}: unknown field (expected sessions, pairs, absent, new, kinds)")
    sessions = data.get("sessions")
    if not (isinstance(sessions, list) and len(sessions) == 2 and all(isinstance(s, str) and s for s in sessions)):
        raise InvalidInputError(f"sessions: expected the two session ids [A, B], got {sessions!r}"[:300])
    pairs_raw = data.get("pairs", [])
    if not isinstance(pairs_raw, list):
        raise InvalidInputError(f"pairs: expected a list of [A node, B node], got {type(pairs_raw).__name__}")
    pairs = []
    for i, pair in enumerate(pairs_raw):
        if not (isinstance(pair, list) and len(pair) == 2):
            raise InvalidInputError(f"pairs[{i}]: expected [A node, B node], got {pair!r}"[:300])
        pairs.append((_node(pair[0], f"pairs[{i}][0]", node_name), _node(pair[1], f"pairs[{i}][1]", node_name)))
    kinds_raw = data.get("kinds")
    kinds: tuple[Mapping[str, str], Mapping[str, str]] | None = None
    if kinds_raw is not None:
        if not (isinstance(kinds_raw, list) and len(kinds_raw) == 2 and all(isinstance(k, Mapping) for k in kinds_raw)):
            raise InvalidInputError("kinds: expected [{A node: kind}, {B node: kind}]")
        parsed: list[dict[str, str]] = []
        for side, table in enumerate(kinds_raw):
            entry: dict[str, str] = {}
            for key, kind in table.items():
                if not isinstance(kind, str) or not kind:
                    raise InvalidInputError(f"kinds[{side}][{key!r}]: expected a kind name, got {kind!r}")
                # JSON object keys are strings; a decimal one is a node id.
                node: object = int(key) if isinstance(key, str) and key.isdigit() else key
                entry[_node(node, f"kinds[{side}][{key!r}]", node_name)] = kind
            parsed.append(entry)
        kinds = (parsed[0], parsed[1])
    return PairTruth(
        sessions=(sessions[0], sessions[1]),
        pairs=tuple(pairs),
        absent=tuple(_node_list(data.get("absent", []), "absent", node_name)),
        new=tuple(_node_list(data.get("new", []), "new", node_name)),
        kinds=kinds,
    )


def load_pair_truth(path: str | Path, *, node_name: Callable[[int], str] | None = None) -> PairTruth:
    """Read a ``react-sg-truth/1`` JSON file; errors start with the file's path."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"{path}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"{path}: not JSON: {exc}") from None
    try:
        return parse_pair_truth(data, node_name=node_name)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{path}: {exc}") from None

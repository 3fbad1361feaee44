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

Loading YAML needs PyYAML, imported only when a file is read so ``import matcher`` stays light.
"""

from __future__ import annotations

from collections.abc import Mapping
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

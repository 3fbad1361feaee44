"""Graph export of a stored session: Spark-DSG JSON (what Hydra writes) or networkx node-link JSON.

Object nodes carry their stable identity (``react_attributes.object_id``) so a consumer can follow an object
across sessions.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import numpy as np

from clients.session import BoundingBox, Edge, ObjectNode, SceneNode, SessionData
from clients.spark_dsg import session_to_spark_dsg
from graph_store.records import SessionGraph

LAYERS = {3: "places", 4: "rooms", 5: "buildings"}


def _session_data(graph: SessionGraph) -> SessionData:
    objects = tuple(
        ObjectNode(
            symbol=o.symbol,
            semantic_label=o.semantic_label,
            position=np.asarray(o.position),
            bbox=BoundingBox(min=np.asarray(o.bbox_min), max=np.asarray(o.bbox_max))
            if o.bbox_min is not None and o.bbox_max is not None
            else None,
            attributes={**o.attributes, "object_id": str(o.object_id) if o.object_id else None},
        )
        for o in graph.observations
    )
    layers: dict[int, list[SceneNode]] = {3: [], 4: [], 5: []}
    for n in graph.nodes:
        if n.layer in layers:
            layers[n.layer].append(
                SceneNode(
                    layer=n.layer,
                    symbol=n.symbol,
                    semantic_label=n.semantic_label or "",
                    position=np.asarray(n.position),
                    attributes=dict(n.attributes),
                )
            )
    known = {o.symbol for o in objects} | {n.symbol for nodes in layers.values() for n in nodes}
    edges = tuple(
        Edge(source=e.source, target=e.target, weight=e.weight if e.weight is not None else 1.0)
        for e in graph.edges
        if e.source in known and e.target in known
    )
    return SessionData(
        map_name="export",
        robot="export",
        session_id="export",
        started_at=datetime.now(UTC),
        objects=objects,
        places=tuple(layers[3]),
        rooms=tuple(layers[4]),
        buildings=tuple(layers[5]),
        edges=edges,
    )


def spark_dsg(graph: SessionGraph) -> dict[str, Any]:
    """Spark-DSG-compatible JSON of a stored session graph."""
    return session_to_spark_dsg(_session_data(graph))


def node_link(graph: SessionGraph) -> dict[str, Any]:
    """networkx node-link JSON (``networkx.node_link_graph(data, edges="links")`` reads it back)."""
    nodes: list[dict[str, Any]] = [
        {
            "id": o.symbol,
            "layer": 2,
            "semantic_label": o.semantic_label,
            "position": list(o.position),
            "object_id": str(o.object_id) if o.object_id else None,
            "attributes": dict(o.attributes),
        }
        for o in graph.observations
    ]
    nodes += [
        {
            "id": n.symbol,
            "layer": n.layer,
            "semantic_label": n.semantic_label,
            "position": list(n.position),
            "attributes": dict(n.attributes),
        }
        for n in graph.nodes
    ]
    links = [{"source": e.source, "target": e.target, "weight": e.weight} for e in graph.edges]
    return {"directed": False, "multigraph": False, "graph": {}, "nodes": nodes, "links": links}

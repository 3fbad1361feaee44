"""One planner API: the Planner protocol, HttpPlanner.find's filters, the async planners, positions with a frame."""

from __future__ import annotations

import asyncio
import inspect
from collections.abc import Callable
from typing import Any

import pytest

from graph_store.models import Role
from react_sg_client.planner import (
    AsyncHttpPlanner,
    AsyncPlanner,
    HttpPlanner,
    Planner,
    ThreadedPlanner,
    ZenohPlanner,
)
from react_sg_client.schemas import MAP_FRAME, WhereRead
from tests.clients.conftest import OBJECTS, LiveService, SeededMap


def _signature(method: Callable[..., Any]) -> list[tuple[str, Any, Any]]:
    """Parameter names, kinds and defaults (``self`` left out), the part of a signature callers rely on."""
    parameters = list(inspect.signature(method).parameters.values())[1:]
    return [(p.name, p.kind, p.default) for p in parameters]


@pytest.mark.parametrize("planner_class", [HttpPlanner, AsyncHttpPlanner, ThreadedPlanner])
def test_http_and_threaded_planners_signatures_equal_the_protocol(planner_class: type) -> None:
    """where, find and changes take exactly the protocol's parameters, names and defaults."""
    for name in ("where", "find", "changes"):
        assert _signature(getattr(planner_class, name)) == _signature(getattr(Planner, name)), name


def test_zenoh_planner_signatures_equal_the_protocol() -> None:
    """The zenoh planner takes the same parameters as the protocol (and so as HttpPlanner)."""
    for name in ("where", "find", "changes"):
        assert hasattr(ZenohPlanner, name), f"ZenohPlanner has no {name}"
        assert _signature(getattr(ZenohPlanner, name)) == _signature(getattr(Planner, name)), name


def test_planner_instances_satisfy_the_runtime_protocols(live_service: LiveService) -> None:
    """HttpPlanner is a Planner; AsyncHttpPlanner and ThreadedPlanner are AsyncPlanners."""
    with live_service.planner() as planner:
        assert isinstance(planner, Planner)
        assert isinstance(ThreadedPlanner(planner), AsyncPlanner)
    assert isinstance(AsyncHttpPlanner(live_service.url), AsyncPlanner)


def test_http_find_each_filter_keeps_what_the_object_list_keeps(live_service: LiveService, seeded: SeededMap) -> None:
    """find answers WhereRead for exactly the objects the list keeps, for each filter, in id order."""
    first, second = seeded.change_sets
    with live_service.planner() as planner:
        everything = planner.find(seeded.name)
        assert len(everything) == OBJECTS
        assert [w.object.id for w in everything] == sorted(w.object.id for w in everything)
        cases: list[dict[str, Any]] = [
            {"label": "chair"},
            {"state": "absent"},
            {"state": ["present", "absent"]},
            {"room": "R(404)"},
            {"region": (-1.0, -10.0, -10.0, 4.5, 10.0, 10.0)},
            {"as_of_session": first.session_id},
            {"limit": 2, "offset": 1},
        ]
        for filters in cases:
            found = planner.find(seeded.name, **filters)
            listed = planner.objects(seeded.name, **filters)
            assert [w.object for w in found] == listed, filters
            assert all(isinstance(w, WhereRead) for w in found)
        assert {w.object.id for w in planner.find(seeded.name, state="absent")} == set(second.absent)
        assert len(planner.find(seeded.name, label="chair")) == 2  # O(0) and O(3) of six, labels in turn
        assert planner.find(seeded.name, room="R(404)") == []
        assert len(planner.find(seeded.name, region=(-1.0, -10.0, -10.0, 4.5, 10.0, 10.0))) == 3
        assert len(planner.find(seeded.name, limit=2, offset=1)) == 2
        then = planner.find(seeded.name, as_of_session=first.session_id)
        assert {w.object.state for w in then} == {"present"}  # nothing was absent after session 1


def test_http_find_items_equal_where_for_each_object(live_service: LiveService, seeded: SeededMap) -> None:
    """Each item of find now is what where answers for that object; positions carry the map frame."""
    with live_service.planner() as planner:
        for item in planner.find(seeded.name):
            assert item == planner.where(seeded.name, item.object.id)
            assert item.object.frame == MAP_FRAME
        kept = seeded.change_sets[1].matched[0].object_id
        assert planner.where(seeded.name, kept).sessions_since_seen == 0
        gone = seeded.change_sets[1].absent[0]
        assert planner.where(seeded.name, gone).sessions_since_seen == 1
        assert all(h.frame == MAP_FRAME for h in planner.history(seeded.name, kept))


def test_async_http_planner_answers_equal_the_sync_planner(live_service: LiveService, seeded: SeededMap) -> None:
    """AsyncHttpPlanner's where, find and changes equal HttpPlanner's on the same map."""
    session_id = seeded.change_sets[1].session_id

    async def ask() -> tuple[list[WhereRead], WhereRead, Any]:
        async with AsyncHttpPlanner(live_service.url, live_service.tokens[Role.READER]) as planner:
            found = await planner.find(seeded.name, state=["present", "absent"])
            here = await planner.where(seeded.name, found[0].object.id)
            return found, here, await planner.changes(seeded.name, session_id)

    found, here, changes = asyncio.run(ask())
    with live_service.planner() as planner:
        assert found == planner.find(seeded.name, state=["present", "absent"])
        assert here == planner.where(seeded.name, found[0].object.id)
        assert changes == planner.changes(seeded.name, session_id) == seeded.change_sets[1]


def test_threaded_planner_runs_a_sync_planner_off_the_event_loop(live_service: LiveService, seeded: SeededMap) -> None:
    """ThreadedPlanner answers as the planner it wraps, concurrently from one event loop."""
    with live_service.planner() as planner:
        threaded = ThreadedPlanner(planner)
        ids = [w.object.id for w in planner.find(seeded.name)]

        async def ask() -> list[WhereRead]:
            return list(await asyncio.gather(*(threaded.where(seeded.name, i) for i in ids)))

        assert asyncio.run(ask()) == [planner.where(seeded.name, i) for i in ids]
        assert asyncio.run(threaded.changes(seeded.name, seeded.change_sets[0].session_id)) == seeded.change_sets[0]

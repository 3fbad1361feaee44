"""HTTP and zenoh asked the same questions on one map: where, find with every filter, change sets, events."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest
import zenoh
from fastapi.testclient import TestClient

from react_sg_client.dump import write_dump
from react_sg_client.planner import HttpPlanner, PlannerError, ZenohPlanner
from react_sg_client.schemas import ChangeSetRead
from react_sg_client.session import LAYER_ROOMS, Edge, ObjectNode, SceneNode, SessionData
from react_sg_client.wire import ErrorCode, Keys, MapEvents, decode, zenoh_config
from service.app import create_app
from service.ingest import Ingestor
from service.settings import AuthSettings, DatabaseSettings, Settings, ZenohSettings
from tests.stream.conftest import free_port, wait_for

#: What each session sees: symbol → (label, position, room symbol). Session 2 moves chair O(0), sees chair O(1)
#: where it stood but linked to the hall, loses the lamp and finds a box; session 3 (left open) brings the lamp back.
SESSIONS: list[dict[str, tuple[str, tuple[float, float, float], str]]] = [
    {
        "O(0)": ("chair", (0.0, 0.0, 0.0), "R(1)"),
        "O(1)": ("chair", (3.0, 0.0, 0.0), "R(1)"),
        "O(2)": ("table", (1.0, 1.0, 0.0), "R(1)"),
        "O(3)": ("lamp", (5.0, 2.0, 0.0), "R(2)"),
    },
    {
        "O(0)": ("chair", (0.6, 0.0, 0.0), "R(1)"),
        "O(1)": ("chair", (3.0, 0.0, 0.0), "R(2)"),
        "O(2)": ("table", (1.0, 1.0, 0.0), "R(1)"),
        "O(4)": ("box", (4.0, 3.0, 0.0), "R(2)"),
    },
    {
        "O(0)": ("chair", (0.6, 0.0, 0.0), "R(1)"),
        "O(3)": ("lamp", (5.0, 2.1, 0.0), "R(2)"),
    },
]
ROOMS = {"R(1)": ("kitchen", (1.0, 0.0, 1.0)), "R(2)": ("hall", (5.0, 2.0, 1.0))}


def _session(map_name: str, index: int) -> SessionData:
    seen = SESSIONS[index]
    return SessionData(
        map_name=map_name,
        robot="spot",
        session_id=f"pass-{index + 1}",
        started_at=datetime(2026, 1, 1, tzinfo=UTC) + timedelta(hours=index),
        objects=tuple(
            ObjectNode(symbol=symbol, semantic_label=label, position=np.array(position))
            for symbol, (label, position, _) in seen.items()
        ),
        rooms=tuple(
            SceneNode(layer=LAYER_ROOMS, symbol=room, semantic_label=label, position=np.array(position))
            for room, (label, position) in ROOMS.items()
        ),
        edges=tuple(Edge(source=symbol, target=room) for symbol, (_, _, room) in seen.items()),
    )


@dataclass
class Parity:
    """One map with two applied sessions and one open, the app's planners over both transports."""

    map_name: str
    http: HttpPlanner
    zenoh: ZenohPlanner
    uploads: list[ChangeSetRead]
    open_session: uuid.UUID
    between: datetime
    followed: list[MapEvents]
    published: list[MapEvents]


@pytest.fixture(scope="module")
def parity(database_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Parity]:
    """Upload sessions 1 and 2 over HTTP, store session 3 without ending it; follow the map's events both ways."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    state = tmp_path_factory.mktemp("parity")
    settings = Settings(
        state_dir=state,
        database=DatabaseSettings(url=database_url, pool_size=4),
        zenoh=ZenohSettings(listen=[endpoint]),
        auth=AuthSettings(enabled=False),
        preload_model=False,
    )
    map_name = f"parity-{uuid.uuid4().hex[:8]}"
    config = zenoh_config(connect=[endpoint])
    with TestClient(create_app(settings)) as client, zenoh.open(config) as listener:
        ingestor: Ingestor = client.app.state.resources.ingestor  # type: ignore[attr-defined]
        followed: list[MapEvents] = []
        ingestor.events.subscribe(map_name, followed.append)
        events = listener.declare_subscriber(Keys().events(map_name), zenoh.handlers.FifoChannel(16))
        with HttpPlanner("http://testserver", client=client) as http, ZenohPlanner(config) as planner:
            uploads = [http.upload(map_name, write_dump(_session(map_name, 0), state / "s1"))]
            between = datetime.now(UTC)
            uploads.append(http.upload(map_name, write_dump(_session(map_name, 1), state / "s2")))
            open_session = ingestor.store(_session(map_name, 2))
            published: list[MapEvents] = []

            def both_published() -> bool | None:
                sample = events.try_recv()
                if sample is not None:
                    published.append(decode(MapEvents, sample.payload.to_bytes()))
                return True if len(published) == 2 else None

            wait_for(both_published, what="the events of both sessions on zenoh")
            yield Parity(map_name, http, planner, uploads, open_session, between, followed, published)


def test_parity_where_every_object_equal(parity: Parity) -> None:
    """Where is each object (present, moved, absent, new): the same record over HTTP and zenoh."""
    objects = parity.http.objects(parity.map_name)
    assert len(objects) == 5
    for obj in objects:
        assert parity.zenoh.where(parity.map_name, obj.id) == parity.http.where(parity.map_name, obj.id)
    lamp = next(o for o in objects if o.semantic_label == "lamp")
    gone = parity.zenoh.where(parity.map_name, lamp.id)
    assert gone.object.state == "absent" and gone.sessions_since_seen == 1
    assert gone.room is not None and gone.room.semantic_label == "hall"


def test_parity_find_each_filter_equal(parity: Parity) -> None:
    """Find answers the same records over HTTP and zenoh for each filter: the objects HTTP's list keeps."""
    first = parity.uploads[0].session_id
    filters: list[dict[str, Any]] = [
        {},
        {"label": "chair"},
        {"state": "absent"},
        {"state": ["present", "absent"]},
        {"room": "R(2)"},
        {"room": "kitchen"},
        {"region": (-1.0, -1.0, -1.0, 2.0, 2.0, 1.0)},
        {"as_of": parity.between},
        {"as_of_session": first},
        {"as_of_session": first, "label": "lamp", "state": "present"},
        {"limit": 2, "offset": 1},
    ]
    seen_counts = []
    for given in filters:
        found = parity.zenoh.find(parity.map_name, **given)
        assert parity.http.find(parity.map_name, **given) == found, given
        assert [w.object for w in found] == parity.http.objects(parity.map_name, **given), given
        if "as_of" not in given and "as_of_session" not in given:
            assert found == [parity.http.where(parity.map_name, w.object.id) for w in found], given
        seen_counts.append(len(found))
    assert seen_counts == [5, 2, 1, 5, 3, 2, 2, 4, 4, 1, 2]


def test_parity_find_as_of_rooms_of_then_equal(parity: Parity) -> None:
    """As of session 1, find over either transport gives the room, sighting and count of then, not now's."""
    first = parity.uploads[0].session_id
    for moment in ({"as_of_session": first}, {"as_of": parity.between}):
        then = {w.object.position: w for w in parity.http.find(parity.map_name, **moment)}
        assert list(then.values()) == parity.zenoh.find(parity.map_name, **moment), moment
        chair = then[(3.0, 0.0, 0.0)]
        assert chair.room is not None and chair.room.symbol == "R(1)", moment
        assert chair.object.last_seen_session_id == first and chair.sessions_since_seen == 0, moment
    now = {w.object.position: w for w in parity.http.find(parity.map_name)}
    assert now == {w.object.position: w for w in parity.zenoh.find(parity.map_name)}
    chair_now = now[(3.0, 0.0, 0.0)]
    assert chair_now.room is not None and chair_now.room.symbol == "R(2)"
    assert chair_now.object.last_seen_session_id == parity.uploads[1].session_id


def test_parity_change_sets_stored_and_provisional_equal(parity: Parity) -> None:
    """Each session's change set (applied ones and the open one's provisional) is one document on both transports."""
    for upload in parity.uploads:
        assert parity.zenoh.changes(parity.map_name, upload.session_id) == upload
        assert parity.http.changes(parity.map_name, upload.session_id) == upload
    provisional = parity.zenoh.changes(parity.map_name, parity.open_session)
    assert provisional.provisional and provisional.sequence is None
    assert provisional == parity.http.changes(parity.map_name, parity.open_session)
    assert {m.observation for m in provisional.matched} == {"O(0)", "O(3)"}


def test_parity_events_zenoh_equal_application_layer(parity: Parity) -> None:
    """zenoh publishes exactly the events the application layer made: moved chair, absent lamp, new box."""
    assert parity.published == parity.followed
    assert [e.sequence for e in parity.published] == [1, 2]
    kinds = {e.kind: e for e in parity.published[1].events}
    assert len(parity.published[1].events) == 3
    assert {kind: e.semantic_label for kind, e in kinds.items()} == {"moved": "chair", "absent": "lamp", "new": "box"}
    assert kinds["moved"].previous_position == (0.0, 0.0, 0.0) and kinds["moved"].position == (0.6, 0.0, 0.0)


def test_parity_find_refusals_equal(parity: Parity) -> None:
    """Find on an unknown map is not found on both transports; a bad state is refused as invalid on both."""
    with pytest.raises(PlannerError) as over_http:
        parity.http.find("no-such-map")
    with pytest.raises(PlannerError) as over_zenoh:
        parity.zenoh.find("no-such-map")
    assert over_http.value.status == 404 and "no-such-map" in str(over_http.value.detail)
    assert over_zenoh.value.code is ErrorCode.NOT_FOUND and "no-such-map" in str(over_zenoh.value.detail)
    with pytest.raises(PlannerError) as bad_http:
        parity.http.find(parity.map_name, state="everywhere")  # type: ignore[arg-type]
    with pytest.raises(PlannerError) as bad_zenoh:
        parity.zenoh.find(parity.map_name, state="everywhere")  # type: ignore[arg-type]
    assert bad_http.value.status == 422 and "state" in str(bad_http.value.detail)
    assert "'everywhere'" in str(bad_http.value.detail)  # the value too, as zenoh's message quotes it
    assert [e["input"] for e in bad_http.value.problem["errors"]] == ["everywhere"]
    assert bad_zenoh.value.code is ErrorCode.INVALID_MESSAGE and "everywhere" in str(bad_zenoh.value.detail)

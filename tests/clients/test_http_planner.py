"""The HTTP planner client against the real app (auth on): typed answers, uploads, problem-details errors."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from graph_store import keys
from graph_store.models import Role
from lab.sim.robot import CameraSettings, RenderedSession, RobotSettings, render_session
from lab.sim.scenes import scene_from_name
from react_sg_client.dump import write_dump
from react_sg_client.planner import HttpPlanner, PlannerError
from react_sg_client.schemas import ChangeSetRead
from service.app import create_app
from service.settings import Settings
from tests.helpers import TINY_SCENE


@dataclass(frozen=True)
class Uploaded:
    """A map with two sessions uploaded through the planner client, and what came back."""

    client: TestClient
    map_name: str
    rendered: list[RenderedSession]
    change_sets: list[ChangeSetRead]
    tokens: dict[Role, str]

    def planner(self, role: Role | None = Role.READER) -> HttpPlanner:
        """A planner on the app with a key of ``role`` (None: no key)."""
        return HttpPlanner("http://testserver", None if role is None else self.tokens[role], client=self.client)


@pytest.fixture(scope="module")
def rendered() -> list[RenderedSession]:
    """Both sessions of a small generated room at 160×120, at most four views per object."""
    spec = scene_from_name(TINY_SCENE, sessions=2)
    settings = RobotSettings(stop_spacing=1.5, camera=CameraSettings(width=160, height=120), max_views_per_object=4)
    return [render_session(spec, index, settings) for index in range(2)]


@pytest.fixture
def uploaded(
    app_settings: Callable[..., Settings], rendered: list[RenderedSession], tmp_path: Path
) -> Iterator[Uploaded]:
    """The app with auth on; an admin creates the map, a robot key uploads both dumps with ``HttpPlanner.upload``."""
    map_name = f"planner-{uuid.uuid4().hex[:6]}"
    with TestClient(create_app(app_settings(default_visual_threshold=0.6))) as client:
        with client.app.state.resources.sessions.begin() as db:  # type: ignore[attr-defined]
            tokens = {role: keys.add_api_key(db, name=f"planner-{role.value}", role=role)[1] for role in Role}
        dumps = [write_dump(r.session, tmp_path / r.session.session_id) for r in rendered]
        # Only an admin creates maps; the robot key then uploads into it.
        admin = {"authorization": f"Bearer {tokens[Role.ADMIN]}"}
        assert client.post("/maps", json={"name": map_name}, headers=admin).status_code == 201
        with HttpPlanner("http://testserver", tokens[Role.ROBOT], client=client) as robot:
            change_sets = [robot.upload(map_name, dump) for dump in dumps]
        yield Uploaded(client, map_name, rendered, change_sets, tokens)


def test_http_planner_upload_then_where_history_changes(uploaded: Uploaded) -> None:
    """Uploads answer typed change sets; where, history and changes agree with them for a kept object."""
    first, second = uploaded.change_sets
    assert len(first.new) == len(uploaded.rendered[0].session.objects) and not first.matched
    assert second.sequence == 2 and second.matched
    kept = second.matched[0]
    observed = next(o for o in uploaded.rendered[1].session.objects if o.symbol == kept.observation)
    planner = uploaded.planner()
    here = planner.where(uploaded.map_name, kept.object_id)
    assert here.object.state == "present" and here.sessions_since_seen == 0
    assert here.object.position == pytest.approx(observed.position.tolist())
    history = planner.history(uploaded.map_name, kept.object_id)
    assert [h.sequence for h in history] == [1, 2] and history[-1].observation == kept.observation
    assert planner.changes(uploaded.map_name, second.session_id) == second


def test_http_planner_objects_filters_and_search(uploaded: Uploaded) -> None:
    """objects() filters by class, state, as-of session and box; search() (a reader may) returns k neighbours."""
    planner = uploaded.planner()
    now = planner.objects(uploaded.map_name)
    absent = planner.objects(uploaded.map_name, state="absent")
    assert {o.id for o in absent} == set(uploaded.change_sets[1].absent)
    present = planner.objects(uploaded.map_name, state=["present"])
    assert len(present) + len(absent) == len(now)
    label = present[0].semantic_label
    assert all(o.semantic_label == label for o in planner.objects(uploaded.map_name, label=label))
    past = planner.objects(uploaded.map_name, as_of_session=uploaded.change_sets[0].session_id)
    assert len(past) == len(uploaded.rendered[0].session.objects)
    everywhere = planner.objects(uploaded.map_name, region=(-100, -100, -100, 100, 100, 100))
    assert len(everywhere) == len(now)
    dim = uploaded.client.get(
        f"/maps/{uploaded.map_name}", headers={"authorization": f"Bearer {uploaded.tokens[Role.READER]}"}
    ).json()["embedding_model"]["dim"]
    hits = planner.search(uploaded.map_name, np.ones(dim).tolist(), k=3)
    assert len(hits) == 3 and hits[0].distance <= hits[-1].distance


def test_http_planner_errors_carry_problem_details(uploaded: Uploaded, tmp_path: Path) -> None:
    """404, 401, 403 and 422 raise PlannerError with status, title, detail and the problem document."""
    with pytest.raises(PlannerError) as missing:
        uploaded.planner().where(uploaded.map_name, uuid.uuid4())
    assert missing.value.status == 404 and missing.value.title == "Not Found"
    assert missing.value.problem["status"] == 404 and missing.value.detail
    with pytest.raises(PlannerError) as anonymous:
        uploaded.planner(None).objects(uploaded.map_name)
    assert anonymous.value.status == 401 and "API key" in (anonymous.value.detail or "")
    dump = write_dump(uploaded.rendered[0].session, tmp_path / "again")
    with pytest.raises(PlannerError) as reader_upload:
        uploaded.planner(Role.READER).upload(uploaded.map_name, dump)
    assert reader_upload.value.status == 403 and "reader" in (reader_upload.value.detail or "")
    with pytest.raises(PlannerError) as bad_vector:
        uploaded.planner().search(uploaded.map_name, [1.0, 2.0])
    assert bad_vector.value.status == 422 and "dimension" in (bad_vector.value.detail or "")

"""The product end to end: a real ``react-sg serve`` process, a simulated robot streaming over zenoh, planners.

The service runs as its own process on its default embedded Postgres (state in a fresh directory), auth on with
the admin key its first start mints. The simulated robot streams the two sessions of the Flat replica over real
zenoh; the HTTP planner client then reads the change sets and asks where things are; the same two
sessions uploaded over HTTP to another map give the same change sets.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from lab.fleet.service_process import ServiceProcess, free_port
from lab.sim.robot import RenderedSession, RobotSettings, render_session
from lab.sim.scenes import scene_from_name
from react_sg_client.dump import write_dump
from react_sg_client.planner import HttpPlanner
from react_sg_client.publisher import PublishResult, publish_sessions
from react_sg_client.wire import zenoh_config

SCENE = "flat"


@dataclass(frozen=True)
class Service:
    """A running service process."""

    url: str
    zenoh_endpoint: str
    token: str


@pytest.fixture(scope="module")
def service() -> Iterator[Service]:
    """``python -m service.cli serve`` with its embedded database and auth on, HTTP and zenoh on free ports."""
    # Not under pytest's basetemp: the embedded server's own user must reach it (see tests/conftest.py).
    state = Path(tempfile.mkdtemp(prefix="react-e2e-"))
    process = ServiceProcess(state / "state", free_port(), environment={"REACT_AUTH__ENABLED": "true"})
    try:
        process.start()
        token = (process.state_dir / "admin.token").read_text().strip()
        yield Service(url=process.url, zenoh_endpoint=process.zenoh_endpoint, token=token)
    finally:
        process.stop()
        shutil.rmtree(state, ignore_errors=True)


@pytest.fixture(scope="module")
def rendered() -> list[RenderedSession]:
    """The Flat replica's two sessions, rendered once."""
    spec = scene_from_name(SCENE, sessions=2)
    return [render_session(spec, i, RobotSettings(stop_spacing=1.5)) for i in range(2)]


@pytest.fixture(scope="module")
def streamed(service: Service, rendered: list[RenderedSession]) -> tuple[str, list[PublishResult]]:
    """Both sessions streamed over zenoh by the simulated robot, on a map of their own."""
    map_name = f"e2e-zenoh-{uuid.uuid4().hex[:6]}"
    sessions = [dataclasses.replace(r.session, map_name=map_name) for r in rendered]
    config = zenoh_config(connect=[service.zenoh_endpoint])
    return map_name, publish_sessions(config, sessions, token=service.token, end_timeout_s=300)


def _kind(instance: str) -> str:
    """The library kind of an instance key (``chair_1#02`` -> ``chair_1``)."""
    return instance.split("#")[0]


def _by_instance(change_set: object, rendered: list[RenderedSession], first_new: dict[str, str]) -> dict[str, set[str]]:
    """A change set as instance keys: which physical objects it matched, lost and found."""
    now = rendered[1].identities
    matched = {now[m.observation] for m in change_set.matched}  # type: ignore[attr-defined]
    absent = {first_new[str(a)] for a in change_set.absent}  # type: ignore[attr-defined]
    new = {now[n.observation] for n in change_set.new}  # type: ignore[attr-defined]
    return {"matched": matched, "absent": absent, "new": new}


def test_streamed_sessions_change_set_and_where_is_match_ground_truth(
    service: Service, streamed: tuple[str, list[PublishResult]], rendered: list[RenderedSession]
) -> None:
    """Over zenoh, session 2's matched / absent / new are the simulator's truth, and where-is agrees."""
    map_name, results = streamed
    assert results[0].final.final and results[1].final.final
    first, second = results[0].final.change_set, results[1].final.change_set
    assert not first.matched and len(first.new) == len(rendered[0].session.objects)
    instance_of = {str(n.object_id): rendered[0].identities[n.observation] for n in first.new}
    before, after = set(rendered[0].identities.values()), set(rendered[1].identities.values())
    assert before & after and before - after and after - before  # the scene moves, removes and adds objects
    assert _by_instance(second, rendered, instance_of) == {
        "matched": before & after,
        "absent": before - after,
        "new": after - before,
    }
    # Identical copies (flat's two chair_1) may trade places: looks cannot tell them apart and the assignment
    # takes the shorter travel, which the paper's counting accepts. Every match must pair the same kind.
    for match in second.matched:
        assert _kind(instance_of[str(match.object_id)]) == _kind(rendered[1].identities[match.observation])
    with HttpPlanner(service.url, service.token) as planner:
        moved = second.matched[0]
        where = planner.where(map_name, moved.object_id)
        position = next(o.position for o in rendered[1].session.objects if o.symbol == moved.observation)
        assert where.object.state == "present" and where.object.position == pytest.approx(position.tolist())
        assert [h.sequence for h in planner.history(map_name, moved.object_id)] == [1, 2]


def test_http_upload_of_the_same_sessions_gives_the_same_change_sets(
    service: Service, streamed: tuple[str, list[PublishResult]], rendered: list[RenderedSession], tmp_path: Path
) -> None:
    """Uploading the two sessions over HTTP gives what streaming them over zenoh gave (online = offline)."""
    _, results = streamed
    map_name = f"e2e-http-{uuid.uuid4().hex[:6]}"
    with HttpPlanner(service.url, service.token) as planner:
        uploaded = [
            planner.upload(map_name, write_dump(dataclasses.replace(r.session, map_name=map_name), tmp_path / str(i)))
            for i, r in enumerate(rendered)
        ]
    streamed_first = {str(n.object_id): rendered[0].identities[n.observation] for n in results[0].final.change_set.new}
    uploaded_first = {str(n.object_id): rendered[0].identities[n.observation] for n in uploaded[0].new}
    assert _by_instance(uploaded[1], rendered, uploaded_first) == _by_instance(
        results[1].final.change_set, rendered, streamed_first
    )
    pairs = {(m.observation, uploaded_first[str(m.object_id)]) for m in uploaded[1].matched}
    assert pairs == {(m.observation, streamed_first[str(m.object_id)]) for m in results[1].final.change_set.matched}
    assert uploaded[1].total_travel_distance == pytest.approx(results[1].final.change_set.total_travel_distance)

"""End to end over real zenoh: the service app streams two sessions in, planners ask where things are.

One app (its lifespan runs the stream worker against the suite's database, auth on) serves the whole module;
the two sessions of the tiny scene are streamed once by the simulated robot's publisher with that robot's key,
and every test reads what came back. Planners ask with a reader key.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh
from fastapi.testclient import TestClient

from graph_store import keys
from graph_store.models import Role
from lab.sim.robot import RenderedSession
from react_sg_client.planner import PlannerError, ZenohPlanner
from react_sg_client.publisher import PublishResult, RobotPublisher
from react_sg_client.wire import ChangeSetReply, ErrorCode, Keys, MapEvents, decode, zenoh_config
from service.app import create_app
from service.ingest import IngestOutcome
from service.settings import DatabaseSettings, Settings, ZenohSettings
from tests.stream.conftest import GAMMA, PARAMETERS, free_port, on_map, unique_map, wait_for


@dataclass(frozen=True)
class Streamed:
    """What streaming the tiny scene's two sessions produced, online and offline."""

    map_name: str
    rendered: list[RenderedSession]
    results: list[PublishResult]
    events: MapEvents
    offline: list[IngestOutcome]
    endpoint: str
    robot_token: str
    reader_token: str
    metrics: str

    def config(self) -> zenoh.Config:
        """A client config reaching the app's worker."""
        return zenoh_config(connect=[self.endpoint])

    def planner(self) -> ZenohPlanner:
        """A zenoh planner with a reader key."""
        return ZenohPlanner(self.config(), token=self.reader_token)

    def instance_of_object(self) -> dict[uuid.UUID, str]:
        """Map object id → physical instance, from session 1's new objects."""
        identities = self.rendered[0].identities
        return {n.object_id: identities[n.observation] for n in self.results[0].final.change_set.new if n.object_id}


@pytest.fixture(scope="module")
def streamed(
    database_url: str, tiny_rendered: list[RenderedSession], tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Streamed]:
    """Run the app, stream both sessions with a robot key, collect events and metrics, ingest offline too."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = Settings(
        state_dir=Path(tmp_path_factory.mktemp("state")),
        database=DatabaseSettings(url=database_url, pool_size=4),
        zenoh=ZenohSettings(listen=[endpoint]),
        default_visual_threshold=GAMMA,
    )
    map_name = unique_map("stream")
    sessions = [on_map(r.session, map_name) for r in tiny_rendered]
    with TestClient(create_app(settings)) as client, zenoh.open(zenoh_config(connect=[endpoint])) as listener:
        with client.app.state.resources.sessions.begin() as db:  # type: ignore[attr-defined]
            _, robot_token = keys.add_api_key(db, name="sim", role=Role.ROBOT, robot=sessions[0].robot)
            _, reader_token = keys.add_api_key(db, name="planner", role=Role.READER)
        events = listener.declare_subscriber(Keys().events(map_name), zenoh.handlers.FifoChannel(16))
        with RobotPublisher(zenoh_config(connect=[endpoint]), token=robot_token, snapshot_every=9) as robot:
            results = [robot.publish(data, parameters=PARAMETERS) for data in sessions]

        def second_session_events() -> MapEvents | None:
            sample = events.try_recv()
            if sample is None:
                return None
            message = decode(MapEvents, sample.payload.to_bytes())
            return message if message.session == sessions[1].session_id else None

        session_2_events = wait_for(second_session_events, what="the events of session 2")
        ingestor = client.app.state.resources.ingestor  # type: ignore[attr-defined]
        offline_map = unique_map("offline")
        offline = [ingestor.ingest(on_map(r.session, offline_map)) for r in tiny_rendered]
        metrics = client.get("/metrics").text
        yield Streamed(
            map_name, tiny_rendered, results, session_2_events, offline, endpoint, robot_token, reader_token, metrics
        )


def _instances(reply: ChangeSetReply, streamed: Streamed) -> tuple[set[tuple[str, str]], set[str], set[str]]:
    """(observation instance, object instance) pairs matched, instances absent, instances new."""
    of_object = streamed.instance_of_object()
    seen = streamed.rendered[1].identities
    change_set = reply.change_set
    matched = {(seen[m.observation], of_object[m.object_id]) for m in change_set.matched}
    return matched, {of_object[a] for a in change_set.absent}, {seen[n.observation] for n in change_set.new}


def _truth(streamed: Streamed) -> tuple[set[str], set[str], set[str]]:
    before, after = (set(r.identities.values()) for r in streamed.rendered)
    return before & after, before - after, after - before


def test_stream_first_session_applied_all_new(streamed: Streamed) -> None:
    """Session 1 on an empty map is applied first and every object in it is new, with an identity."""
    reply = streamed.results[0].final
    final = reply.change_set
    assert reply.final and reply.applied_now and final.sequence == 1 and not final.provisional
    assert not final.matched and not final.absent
    assert {n.observation for n in final.new} == set(streamed.rendered[0].identities)
    assert all(n.object_id is not None for n in final.new)


def test_stream_second_session_matches_ground_truth_instances(streamed: Streamed) -> None:
    """Session 2's final change set recognises each kept object as itself, the removed one absent, the added new."""
    matched, absent, new = _instances(streamed.results[1].final, streamed)
    kept, removed, added = _truth(streamed)
    assert all(observed == known for observed, known in matched)
    assert {observed for observed, _ in matched} == kept
    assert (absent, new) == (removed, added)
    assert streamed.results[1].final.change_set.sequence == 2


def test_stream_provisional_change_sets_published_while_open(streamed: Streamed) -> None:
    """While a session is open the service publishes provisional change sets computed from its snapshots."""
    for result in streamed.results:
        assert result.provisional, "no provisional change set arrived"
        assert all(not p.final and p.snapshot_sequence is not None for p in result.provisional)
        assert all(p.change_set.provisional and p.change_set.sequence is None for p in result.provisional)
        sequences = [p.snapshot_sequence for p in result.provisional]
        assert sequences == sorted(sequences)
    assert not any(r.refusals for r in streamed.results)


def test_stream_events_after_apply_name_absent_and_new(streamed: Streamed) -> None:
    """The map's event key gets one message per applied session with its absent and new objects."""
    of_object = streamed.instance_of_object()
    seen = streamed.rendered[1].identities
    new_ids = {n.object_id: seen[n.observation] for n in streamed.results[1].final.change_set.new}
    kinds: dict[str, set[str]] = {}
    for event in streamed.events.events:
        kinds.setdefault(event.kind, set()).add(of_object.get(event.object_id) or new_ids[event.object_id])
    _, removed, added = _truth(streamed)
    assert kinds.get("absent") == removed and kinds.get("new") == added
    assert streamed.events.sequence == 2


def test_planner_where_object_answers_state_room_last_seen(streamed: Streamed) -> None:
    """Where-is over zenoh gives a kept object's new position and room, and an absent one's last sighting."""
    final = streamed.results[1].final.change_set
    kept = final.matched[0]
    observed = streamed.rendered[1].session.object(kept.observation)
    with streamed.planner() as planner:
        here = planner.where(streamed.map_name, kept.object_id)
        gone = planner.where(streamed.map_name, final.absent[0])
    assert here.object.state == "present" and here.sessions_since_seen == 0 and here.room is not None
    assert here.object.last_seen_session_id == final.session_id and here.last_seen_at is not None
    assert math.dist(here.object.position, observed.position.tolist()) < 1e-6
    assert gone.object.state == "absent" and gone.sessions_since_seen == 1
    assert gone.object.last_seen_session_id == streamed.results[0].final.change_set.session_id


def test_planner_find_by_label_lists_class(streamed: Streamed) -> None:
    """A where query by label lists every object of that class on the map."""
    labels = [o.semantic_label for o in streamed.rendered[1].session.objects]
    with streamed.planner() as planner:
        machines = planner.find(streamed.map_name, label="coffee_machine", state="present")
    assert len(machines) == labels.count("coffee_machine")
    assert {m.object.semantic_label for m in machines} == {"coffee_machine"}


def test_planner_where_unknown_object_not_found(streamed: Streamed) -> None:
    """An object id the map does not have is answered with a not_found error reply."""
    with streamed.planner() as planner, pytest.raises(PlannerError) as caught:
        planner.where(streamed.map_name, uuid.uuid4())
    assert caught.value.reply is not None and caught.value.reply.code is ErrorCode.NOT_FOUND


def test_stream_online_equals_offline(streamed: Streamed) -> None:
    """Streaming a session and ingesting it whole give the same change set, instance by instance."""
    for index, outcome in enumerate(streamed.offline):
        assert outcome.result is not None
        offline = outcome.result.change_set
        online = streamed.results[index].final.change_set
        seen = streamed.rendered[index].identities
        assert {n.observation_id for n in offline.new} == {n.observation for n in online.new}
        assert {m.observation_id for m in offline.matched} == {m.observation for m in online.matched}
        assert len(offline.absent) == len(online.absent)
        distances = {m.observation_id: m.travel_distance for m in offline.matched}
        for m in online.matched:
            assert m.travel_distance == pytest.approx(distances[m.observation], abs=1e-6), seen[m.observation]
        assert online.total_travel_distance == pytest.approx(offline.total_travel_distance, abs=1e-6)


def test_stream_repeated_session_answers_stored_change_set(streamed: Streamed) -> None:
    """Streaming an applied session again changes nothing and the end answers with the stored change set."""
    data = on_map(streamed.rendered[1].session, streamed.map_name)
    with RobotPublisher(streamed.config(), token=streamed.robot_token, snapshot_every=100) as robot:
        reply = robot.publish(data, parameters=PARAMETERS).final
    again, first = reply.change_set, streamed.results[1].final.change_set
    assert reply.applied_now is False and again.sequence == first.sequence
    assert {(m.observation, m.object_id) for m in again.matched} == {
        (m.observation, m.object_id) for m in first.matched
    }
    assert {(n.observation, n.object_id) for n in again.new} == {(n.observation, n.object_id) for n in first.new}
    assert set(again.absent) == set(first.absent)


def test_metrics_export_stream_counters(streamed: Streamed) -> None:
    """The app's /metrics carries the stream worker's counters: messages by part, frames, sessions applied."""
    frames = sum(len(r.session.frames) for r in streamed.rendered)
    assert 'react_stream_messages_received_total{part="frames"} ' + f"{float(frames)}" in streamed.metrics
    assert 'react_stream_messages_received_total{part="end"} 2.0' in streamed.metrics
    assert f"react_stream_frames_stored_total {float(frames)}" in streamed.metrics
    assert "react_stream_sessions_applied_total 2.0" in streamed.metrics
    assert "react_stream_provisional_runs_total" in streamed.metrics


def test_planner_where_without_key_unauthorized(streamed: Streamed) -> None:
    """With auth on, a where query without a token is refused as unauthorized."""
    with ZenohPlanner(streamed.config()) as planner, pytest.raises(PlannerError) as caught:
        planner.find(streamed.map_name)
    assert caught.value.code is ErrorCode.UNAUTHORIZED

"""Zenoh's own authentication (user / password): a peer without credentials cannot connect, so receives nothing.

The API keys of tests/stream/test_auth.py decide what an admitted message may do; zenoh's usrpwd decides who
may join the zenoh network at all. Map data (change sets, events) is published on open keys, so without it any
peer that subscribes to ``react/**`` would read every map.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from pydantic import SecretStr
from sqlalchemy import Engine

from graph_store import database
from lab.sim.robot import RenderedSession
from react_sg_client import wire
from react_sg_client.errors import ClientError
from react_sg_client.publisher import RobotPublisher
from service.ingest import Ingestor
from service.settings import ZenohSettings
from service.stream import StreamWorker
from tests.stream.conftest import END_WAIT_S, PARAMETERS, free_port, on_map, unique_map, wait_for


@pytest.fixture
def guarded(ingestor: Ingestor, engine: Engine, tmp_path: Path) -> Iterator[StreamWorker]:
    """A worker whose zenoh peer admits only the users of its credentials file."""
    credentials = tmp_path / "zenoh-users.txt"
    credentials.write_text("service:service-secret\nspot:spot-secret\nplanner:planner-secret\n")
    settings = ZenohSettings(
        listen=[f"tcp/127.0.0.1:{free_port()}"],
        end_wait_s=END_WAIT_S,
        user="service",
        password=SecretStr("service-secret"),
        credentials_file=credentials,
    )
    with StreamWorker(ingestor, database.make_sessionmaker(engine), settings, auth=False) as worker:
        yield worker


def test_zenoh_credentials_peer_without_them_receives_nothing_authenticated_one_everything(
    guarded: StreamWorker, tiny_rendered: list[RenderedSession]
) -> None:
    """While a robot streams a session, a credential-less subscriber of react/** gets nothing; a planner gets all."""
    data = on_map(tiny_rendered[0].session, unique_map("guarded"))
    endpoints = guarded.settings.listen
    everything = "react/**"
    with (
        zenoh.open(wire.zenoh_config(connect=endpoints)) as stranger,
        zenoh.open(wire.zenoh_config(connect=endpoints, user="spot", password="wrong")) as impostor,
        zenoh.open(wire.zenoh_config(connect=endpoints, user="planner", password="planner-secret")) as planner,
    ):
        seen_by = {
            name: session.declare_subscriber(everything, zenoh.handlers.FifoChannel(1024))
            for name, session in (("stranger", stranger), ("impostor", impostor), ("planner", planner))
        }
        config = wire.zenoh_config(connect=endpoints, user="spot", password="spot-secret")
        with RobotPublisher(config, snapshot_every=3) as robot:
            result = robot.publish(data, parameters=PARAMETERS)
        assert result.final.applied_now and result.provisional
        received: list[zenoh.Sample] = []

        def events() -> bool | None:
            while (sample := seen_by["planner"].try_recv()) is not None:
                received.append(sample)
            return any(str(s.key_expr) == wire.Keys().events(data.map_name) for s in received) or None

        wait_for(events, what="the map's events at the authenticated planner")
        keys = {str(s.key_expr) for s in received}
        assert wire.Keys().changes(data.map_name, data.robot, data.session_id) in keys
        # The events were published after every change set, by the same service session: had the others been
        # connected, they would have them by now. They never were.
        for name in ("stranger", "impostor"):
            assert seen_by[name].try_recv() is None, name
        assert list(stranger.info.peers_zid()) == [] and list(impostor.info.peers_zid()) == []
        assert len(list(planner.info.peers_zid())) >= 1


def test_zenoh_config_credentials_need_user_and_password() -> None:
    """A user without a password (or the reverse) is refused by the one config builder."""
    with pytest.raises(ClientError, match="both a user and a password"):
        wire.zenoh_config(user="spot")

"""The zenoh intake under hostile and slow input: senders checked before bodies, robots in their own lanes.

Every test waits on events (a counter of the worker, a backend waiting on a lock, a reply), never on timings.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import zenoh
from sqlalchemy import Connection, Engine, text
from sqlalchemy.orm import Session, sessionmaker

from graph_store import database, keys, maps, sessions
from graph_store.models import Role
from lab.sim.robot import RenderedSession
from react_sg_client import wire
from react_sg_client.publisher import RobotPublisher
from service.ingest import Ingestor
from service.settings import ZenohSettings
from service.stream import StreamWorker
from service.stream.lanes import Lanes
from tests.stream.conftest import (
    BLOCK,
    KEYS,
    PARAMETERS,
    Robot,
    free_port,
    on_map,
    robot_on,
    unique_map,
    wait_for,
)

#: A backend of this process's database blocked on a lock, by the start of its statement.
WAITING_SQL = """
SELECT count(*) FROM pg_stat_activity WHERE wait_event_type = 'Lock' AND query LIKE :statement
"""

#: How storing a snapshot locks its session row (graph_store.sessions.advance_snapshot_sequence).
STUCK_SNAPSHOT = "SELECT session.%FOR NO KEY UPDATE"


def _config(worker: StreamWorker) -> zenoh.Config:
    return wire.zenoh_config(connect=worker.settings.listen)


def _refused(worker: StreamWorker, code: wire.ErrorCode) -> int:
    return int(worker.stats.snapshot()["refused"].get(code, 0))


def _big_snapshot(objects: int = 20_000) -> bytes:
    """A valid snapshot body of a few MB: costly to validate, cheap to send."""
    snapshot = wire.ObjectLayerSnapshot(
        sequence=1,
        objects=[
            wire.ObjectMessage(symbol=f"O({i})", semantic_label="chair", position=(float(i), 0.0, 0.0))
            for i in range(objects)
        ],
    )
    return wire.encode(snapshot)


@contextmanager
def _locked(engine: Engine, statement: str, **params: object) -> Iterator[Connection]:
    """A connection holding the lock ``statement`` takes until the block ends (then rolled back)."""
    with engine.connect() as connection:
        connection.execute(text(statement), params)
        try:
            yield connection
        finally:
            connection.rollback()


def _waiting(engine: Engine, statement: str) -> int:
    with engine.connect() as connection:
        return int(connection.execute(text(WAITING_SQL), {"statement": f"{statement}%"}).scalar_one())


def test_intake_snapshot_without_credentials_refused_unauthorized_body_not_decoded(
    secured: StreamWorker, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """A snapshot with no credentials attachment is unauthorized even when its body is garbage: it is not read."""
    data = on_map(tiny_rendered[0].session, unique_map("gate"))
    token = mint(Role.ROBOT, robot=data.robot)
    with robot_on(_config(secured), data, token=token) as robot:
        robot.open()
        before = _refused(secured, wire.ErrorCode.UNAUTHORIZED), _refused(secured, wire.ErrorCode.INVALID_MESSAGE)
        robot.put("objects", b"{" * 1_000_000)  # malformed: decoding it would answer invalid_message
        # A token inside the body does not count either: the body is not read before the sender is known.
        body = wire.object_layer_snapshot(data, sequence=1, token=token).model_dump_json().encode()
        robot.put("objects", body)
        wait_for(
            lambda: _refused(secured, wire.ErrorCode.UNAUTHORIZED) >= before[0] + 2 or None,
            what="two unauthorized refusals",
        )
        assert _refused(secured, wire.ErrorCode.INVALID_MESSAGE) == before[1]
        assert secured.stats.snapshot()["snapshots_stored"] == 0
        robot.frames()
        robot.snapshot(1)  # with its credentials attachment
        wait_for(lambda: secured.stats.snapshot()["snapshots_stored"] == 1 or None, what="the snapshot stored")


def test_intake_flood_without_token_legit_robot_session_completes(
    secured: StreamWorker, mint: Callable[..., str], engine: Engine, tiny_rendered: list[RenderedSession]
) -> None:
    """An attacker floods multi-MB snapshots with no token while a robot streams: the robot's session completes."""
    data = on_map(tiny_rendered[0].session, unique_map("flood"))
    victim = KEYS.session(data.map_name, "intruder", "s1", "objects")
    payload = _big_snapshot()
    done, sent = threading.Event(), [0]

    def flood(session: zenoh.Session) -> None:
        while not done.is_set() and sent[0] < 2_000:
            session.put(victim, payload, congestion_control=BLOCK)
            sent[0] += 1

    before = _refused(secured, wire.ErrorCode.UNAUTHORIZED)
    with zenoh.open(_config(secured)) as attacker:
        flooding = threading.Thread(target=flood, args=(attacker,))
        flooding.start()
        try:
            wait_for(lambda: _refused(secured, wire.ErrorCode.UNAUTHORIZED) > before or None, what="the flood")
            token = mint(Role.ROBOT, robot=data.robot)
            with RobotPublisher(_config(secured), token=token, snapshot_every=2, end_timeout_s=120.0) as robot:
                result = robot.publish(data, parameters=PARAMETERS)
            flooded = sent[0]
        finally:
            done.set()
            flooding.join(timeout=60)
    assert result.final.applied_now and result.final.change_set.sequence == 1
    assert flooded > 0 and not flooding.is_alive()
    wait_for(
        lambda: _refused(secured, wire.ErrorCode.UNAUTHORIZED) >= before + sent[0] or None,
        what="every flooded snapshot refused",
    )
    assert _session_id(worker_sessions(engine), data.map_name, "intruder", "s1") is None


def test_intake_robot_stuck_in_store_other_robot_session_completes(
    worker: StreamWorker, engine: Engine, tiny_rendered: list[RenderedSession]
) -> None:
    """Robot A's snapshot is stuck on a row lock; robot B streams a whole session meanwhile, then A finishes too."""
    stuck = on_map(tiny_rendered[0].session, unique_map("stuck"))
    other = on_map(tiny_rendered[0].session, unique_map("other"))
    db = worker_sessions(engine)
    with robot_on(_config(worker), stuck) as robot_a:
        robot_a.open()
        session_id = wait_for(lambda: _session_id(db, stuck.map_name, stuck.robot, stuck.session_id), what="A open")
        robot_a.frames()
        wait_for(
            lambda: worker.stats.snapshot()["frames_stored"] == len(stuck.frames) or None, what="A's frames stored"
        )
        # Blocks A's snapshot (it locks the session row so), not the foreign-key checks of inserts.
        with _locked(engine, "SELECT 1 FROM session WHERE id = :id FOR NO KEY UPDATE", id=session_id):
            robot_a.snapshot(1)
            wait_for(lambda: _waiting(engine, STUCK_SNAPSHOT) == 1 or None, what="A's snapshot on the lock")
            with RobotPublisher(_config(worker), snapshot_every=3, end_timeout_s=120.0) as robot_b:
                result = robot_b.publish(other, parameters=PARAMETERS)
            assert result.final.applied_now and result.final.change_set.new
            assert _waiting(engine, STUCK_SNAPSHOT) == 1  # A was stuck the whole time
        end = robot_a.end(frame_count=len(stuck.frames), snapshot_sequence=1)
    assert isinstance(end, wire.ChangeSetReply) and end.final and end.applied_now, end


def test_end_while_open_waits_on_database_not_refused_unknown_session(
    ingestor: Ingestor, engine: Engine, tiny_rendered: list[RenderedSession]
) -> None:
    """An end that arrives while its open is still being stored waits for it, well past end_wait_s, then applies."""
    settings = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=0.3)
    data = on_map(tiny_rendered[0].session, unique_map("slow-open"))
    db = worker_sessions(engine)
    with (
        StreamWorker(ingestor, db, settings, auth=False) as worker,
        robot_on(_config(worker), data) as robot,
    ):
        # Creating the map waits on this lock, as an open waits on a model that loads (seconds on a busy machine).
        with _locked(engine, "LOCK TABLE map IN SHARE MODE"):
            robot.open()
            robot.frames()
            robot.snapshot(1)
            wait_for(lambda: _waiting(engine, "INSERT INTO map") == 1 or None, what="the open on the lock")
            end = wire.SessionEnd(frame_count=len(data.frames), snapshot_sequence=1)
            replies = robot.session.get(robot.key("end"), payload=wire.encode(end), timeout=120.0)
            wait_for(lambda: worker.stats.snapshot()["received"].get("end") or None, what="the end received")
            try:
                early = wait_for(replies.try_recv, timeout_s=10 * settings.end_wait_s, what="no reply")
            except AssertionError:
                early = None  # the end still waits: what this test expects
            assert early is None, "the end was answered while its open was still being stored"
        reply = wait_for(replies.try_recv, timeout_s=120.0, what="the end's reply")
    assert reply.ok is not None, wire.decode_session_reply(reply.err.payload.to_bytes()) if reply.err else reply
    final = wire.decode_session_reply(reply.ok.payload.to_bytes())
    assert isinstance(final, wire.ChangeSetReply) and final.final and final.applied_now


#: A token of the shape keys mint whose key does not exist: looking it up reads the api_key table.
STRANGER_TOKEN = "rsg_0badc0de_" + "x" * 32


def test_end_while_snapshot_waits_for_gate_waits_not_incomplete(
    ingestor: Ingestor, engine: Engine, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """An end whose snapshot still waits for the gate (behind a stranger's token lookup) waits for it, then applies."""
    settings = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=0.3, token_cache_s=600.0)
    data = on_map(tiny_rendered[0].session, unique_map("gate-end"))
    token = mint(Role.ROBOT, robot=data.robot)
    with (
        StreamWorker(ingestor, worker_sessions(engine), settings, auth=True) as worker,
        robot_on(_config(worker), data, token=token) as robot,
    ):
        robot.open()
        robot.frames()  # the robot's key is looked up once and cached: nothing of its own waits on the lock
        wait_for(lambda: worker.stats.snapshot()["frames_stored"] == len(data.frames) or None, what="frames stored")
        with _locked(engine, "LOCK TABLE api_key IN ACCESS EXCLUSIVE MODE"):
            stranger = wire.object_layer_snapshot(data, sequence=1, token=STRANGER_TOKEN)
            robot.put("objects", *wire.encode_snapshot(stranger))
            wait_for(lambda: _waiting(engine, "SELECT api_key.") == 1 or None, what="the gate on the lock")
            robot.snapshot(1)  # arrives behind the stranger's put: it waits for the gate, not yet admitted
            end = wire.SessionEnd(frame_count=len(data.frames), snapshot_sequence=1, token=token)
            replies = robot.session.get(robot.key("end"), payload=wire.encode(end), timeout=120.0)
            wait_for(lambda: worker.stats.snapshot()["received"].get("end") or None, what="the end received")
            try:
                early = wait_for(replies.try_recv, timeout_s=10 * settings.end_wait_s, what="no reply")
            except AssertionError:
                early = None  # the end still waits: what this test expects
            answered = None if early is None else early.ok or early.err
            assert answered is None, f"answered while its snapshot waited for the gate: {answered.payload.to_bytes()!r}"
        reply = wait_for(replies.try_recv, timeout_s=120.0, what="the end's reply")
    assert reply.ok is not None, wire.decode_session_reply(reply.err.payload.to_bytes()) if reply.err else reply
    final = wire.decode_session_reply(reply.ok.payload.to_bytes())
    assert isinstance(final, wire.ChangeSetReply) and final.final and final.applied_now
    assert {n.observation for n in final.change_set.new} == {o.symbol for o in data.objects}


#: How many of the flood's puts wait for the gate at once (its capacity in these tests: 256).
_FLOOD_WINDOW = 64


def _invented_token() -> str:
    """A token of the shape keys mint, new each time: each one costs the gate a lookup of the api_key table."""
    return f"rsg_{uuid.uuid4().hex[:8]}_{uuid.uuid4().hex}"


def _end_reply(robot: Robot, frame_count: int, snapshot_sequence: int) -> wire.ChangeSetReply | wire.ErrorReply:
    """The reply to an end, within a deadline far past the worker's end_wait_s."""
    end = wire.SessionEnd(frame_count=frame_count, snapshot_sequence=snapshot_sequence, token=robot.token)
    replies = robot.session.get(robot.key("end"), payload=wire.encode(end), timeout=120.0)
    reply = wait_for(replies.try_recv, timeout_s=60.0, what="the end's reply while the flood runs")
    sample = reply.ok if reply.ok is not None else reply.err
    assert sample is not None
    return wire.decode_session_reply(sample.payload.to_bytes())


def test_end_during_invented_token_flood_answers_within_its_wait(
    ingestor: Ingestor, engine: Engine, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """Puts with made-up tokens flooding a robot's key do not hold its end: incomplete, then applied, mid-flood."""
    settings = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=0.3, token_cache_s=600.0)
    data = on_map(tiny_rendered[0].session, unique_map("invented"))
    token = mint(Role.ROBOT, robot=data.robot)
    done, sent = threading.Event(), [0]

    def flood(session: zenoh.Session, key: str, refused: Callable[[], int]) -> None:
        # Always some puts waiting for the gate, never so many that it is full: the robot's own puts still get
        # in (a full gate drops them, and only the robot's resend recovers; not what this test is about).
        while not done.is_set():
            if sent[0] - refused() >= _FLOOD_WINDOW:
                done.wait(0.001)
                continue
            credentials = wire.encode(wire.Credentials(token=_invented_token()))
            session.put(key, b"{}", attachment=credentials, congestion_control=BLOCK)
            sent[0] += 1

    with (
        StreamWorker(ingestor, worker_sessions(engine), settings, auth=True) as worker,
        robot_on(_config(worker), data, token=token) as robot,
        zenoh.open(_config(worker)) as attacker,
    ):
        robot.open()
        robot.frames()
        wait_for(lambda: worker.stats.snapshot()["frames_stored"] == len(data.frames) or None, what="frames stored")
        before = _refused(worker, wire.ErrorCode.UNAUTHORIZED)

        def refused() -> int:
            return _refused(worker, wire.ErrorCode.UNAUTHORIZED) - before

        flooding = threading.Thread(target=flood, args=(attacker, robot.key("objects"), refused))
        flooding.start()
        try:
            wait_for(lambda: _refused(worker, wire.ErrorCode.UNAUTHORIZED) > before or None, what="the flood")
            # The snapshot it announces was never sent: the end must answer incomplete once the robot's own
            # messages are idle, while the stranger's puts keep arriving on the same key.
            missing = _end_reply(robot, len(data.frames), 1)
            at_reply = sent[0]
            robot.snapshot(1)
            applied = _end_reply(robot, len(data.frames), 1)
            wait_for(lambda: sent[0] > at_reply or None, what="the flood still running after the replies")
        finally:
            done.set()
            flooding.join(timeout=60)
    assert isinstance(missing, wire.ErrorReply) and missing.code is wire.ErrorCode.INCOMPLETE, missing
    assert isinstance(applied, wire.ChangeSetReply) and applied.applied_now, applied
    assert {n.observation for n in applied.change_set.new} == {o.symbol for o in data.objects}
    assert not flooding.is_alive()


def test_intake_keyless_put_while_gate_busy_refused_on_arrival_robot_snapshot_admitted(
    ingestor: Ingestor, engine: Engine, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """With auth on, a put without credentials is refused on arrival: it takes no room from a robot's puts."""
    settings = ZenohSettings(
        listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=0.3, token_cache_s=600.0, gate_bytes=1024 * 1024
    )
    data = on_map(tiny_rendered[0].session, unique_map("keyless"))
    token = mint(Role.ROBOT, robot=data.robot)
    with (
        StreamWorker(ingestor, worker_sessions(engine), settings, auth=True) as worker,
        robot_on(_config(worker), data, token=token) as robot,
    ):
        robot.open()
        robot.frames()
        wait_for(lambda: worker.stats.snapshot()["frames_stored"] == len(data.frames) or None, what="frames stored")
        before = _refused(worker, wire.ErrorCode.UNAUTHORIZED), _refused(worker, wire.ErrorCode.OVERLOADED)
        with _locked(engine, "LOCK TABLE api_key IN ACCESS EXCLUSIVE MODE"):
            stranger = wire.encode_snapshot(wire.object_layer_snapshot(data, sequence=1, token=STRANGER_TOKEN))
            robot.put("objects", *stranger)
            wait_for(lambda: _waiting(engine, "SELECT api_key.") == 1 or None, what="the gate on the lock")
            # Exactly what the gate has room left for while it holds the stranger's put: queued there, it would
            # leave none for the robot's snapshot, which would be dropped before the gate.
            robot.put("objects", b"x" * (settings.gate_bytes - sum(map(len, stranger))))
            wait_for(
                lambda: _refused(worker, wire.ErrorCode.UNAUTHORIZED) > before[0] or None,
                what="the keyless put refused while the gate still waits",
            )
            robot.snapshot(1)
        end = robot.end(frame_count=len(data.frames), snapshot_sequence=1)
    assert isinstance(end, wire.ChangeSetReply) and end.applied_now, end
    assert {n.observation for n in end.change_set.new} == {o.symbol for o in data.objects}
    assert _refused(worker, wire.ErrorCode.OVERLOADED) == before[1]


def worker_sessions(engine: Engine) -> sessionmaker[Session]:
    """Committing sessions on the suite's database."""
    return database.make_sessionmaker(engine)


def _session_id(db: sessionmaker[Session], map_name: str, robot: str, external_id: str) -> object | None:
    with db.begin() as session:
        found = maps.find_map_by_name(session, name=map_name)
        if found is None:
            return None
        info = sessions.find_session(session, map_id=found.id, robot=robot, external_id=external_id)
        return None if info is None else info.id


def test_lanes_bounded_by_count_and_bytes_one_large_item_fits_empty_lane() -> None:
    """A lane refuses past its count or byte bound, but always takes one item when empty; the total binds all."""
    lanes: Lanes[str, str] = Lanes(max_messages=2, max_bytes=100, total_bytes=250)
    assert lanes.offer("a", "huge", 1_000) is None  # alone in its lane: fits, however large
    assert "bytes" in (lanes.offer("a", "more", 1) or "")
    assert lanes.offer("b", "x", 10) is not None  # the total is spent by a's huge item
    taken = lanes.take()
    assert taken == ("a", "huge", 1_000)
    lanes.done("a", 1_000)
    assert lanes.offer("b", "x", 60) is None and lanes.offer("b", "y", 40) is None
    assert "messages" in (lanes.offer("b", "z", 1) or "")
    assert lanes.queued() == (2, 100)


def test_lanes_take_turns_and_never_hand_out_one_lane_twice() -> None:
    """Lanes are served in turn; a lane being handled is not handed to a second taker until done."""
    lanes: Lanes[str, int] = Lanes(max_messages=10, max_bytes=10, total_bytes=100)
    for item in (1, 2, 3):
        assert lanes.offer("a", item, 1) is None
    assert lanes.offer("b", 10, 1) is None
    first = lanes.take()
    second = lanes.take()
    assert first == ("a", 1, 1) and second == ("b", 10, 1)  # a is busy: b is next, not a's second item
    lanes.done("b", 1)
    got: list[tuple[str, int, int] | None] = []
    taker = threading.Thread(target=lambda: got.append(lanes.take()))
    taker.start()  # a is still busy and b is empty: the taker waits
    lanes.done("a", 1)
    taker.join(timeout=10)
    assert got == [("a", 2, 1)]
    lanes.done("a", 1)
    lanes.close()
    assert lanes.take() == ("a", 3, 1)  # closing hands out what was queued, then nothing
    lanes.done("a", 1)
    assert lanes.take() is None


def test_end_frames_missing_incomplete_names_wait_as_set(
    ingestor: Ingestor, engine: Engine, tiny_rendered: list[RenderedSession]
) -> None:
    """An end that counts a frame never sent is refused ``incomplete`` after end_wait_s, naming that wait as set."""
    settings = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=0.3)
    data = on_map(tiny_rendered[0].session, unique_map("missing-frame"))
    with (
        StreamWorker(ingestor, worker_sessions(engine), settings, auth=False) as worker,
        robot_on(_config(worker), data) as robot,
    ):
        robot.open()
        robot.frames()
        robot.snapshot(1)
        end = wire.SessionEnd(frame_count=len(data.frames) + 1, snapshot_sequence=1)
        replies = robot.session.get(robot.key("end"), payload=wire.encode(end), timeout=120.0)
        reply = wait_for(replies.try_recv, timeout_s=120.0, what="the end's reply")
    assert reply.err is not None, reply
    refusal = wire.decode_session_reply(reply.err.payload.to_bytes())
    assert isinstance(refusal, wire.ErrorReply) and refusal.code == wire.ErrorCode.INCOMPLETE, refusal
    assert f"of {len(data.frames) + 1} frames" in refusal.detail and "within 0.3 s" in refusal.detail


def _put_invented(session: zenoh.Session, key: str, count: int) -> None:
    """``count`` puts on ``key`` whose attachment claims a token nobody minted (a new one each)."""
    for _ in range(count):
        credentials = wire.encode(wire.Credentials(token=_invented_token()))
        session.put(key, b"{}", attachment=credentials, congestion_control=BLOCK)


def test_intake_gate_full_of_invented_tokens_vouched_robot_puts_kept_session_applied(
    ingestor: Ingestor, engine: Engine, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """A flood of made-up tokens fills the gate; the robot's vouched puts have room of their own: all applied."""
    settings = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=0.3, token_cache_s=600.0)
    data = on_map(tiny_rendered[0].session, unique_map("reserved"))
    token = mint(Role.ROBOT, robot=data.robot)
    db = worker_sessions(engine)
    with (
        StreamWorker(ingestor, db, settings, auth=True) as worker,
        robot_on(_config(worker), data, token=token) as robot,
        zenoh.open(_config(worker)) as attacker,
    ):
        robot.open()  # its token passes the writer check (and is cached): the robot is vouched for the session
        wait_for(lambda: _session_id(db, data.map_name, data.robot, data.session_id), what="the session opened")
        before = _refused(worker, wire.ErrorCode.OVERLOADED)
        with _locked(engine, "LOCK TABLE api_key IN ACCESS EXCLUSIVE MODE"):
            # The gate looks the first made-up token up and waits on the lock; the others fill its room until
            # zenoh's callback drops them.
            wait_for(
                lambda: (
                    _refused(worker, wire.ErrorCode.OVERLOADED) > before
                    or _put_invented(attacker, robot.key("objects"), 16)
                ),
                what="the gate full",
            )
            robot.frames()
            robot.snapshot(1)
            end = wire.SessionEnd(frame_count=len(data.frames), snapshot_sequence=1, token=token)
            replies = robot.session.get(robot.key("end"), payload=wire.encode(end), timeout=120.0)
            # zenoh delivers one peer's messages in order: once the end is received, so are the puts before it.
            wait_for(lambda: worker.stats.snapshot()["received"].get("end") or None, what="the end received")
        reply = wait_for(replies.try_recv, timeout_s=120.0, what="the end's reply")
        stored = worker.stats.snapshot()["frames_stored"]
    sample = reply.ok if reply.ok is not None else reply.err
    assert sample is not None
    final = wire.decode_session_reply(sample.payload.to_bytes())
    assert isinstance(final, wire.ChangeSetReply) and final.applied_now, final
    assert {n.observation for n in final.change_set.new} == {o.symbol for o in data.objects}
    assert stored == len(data.frames)


def test_end_sender_revoked_mid_session_flood_no_longer_holds_end(
    ingestor: Ingestor, engine: Engine, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """A vouched key revoked mid-session stops holding the end: its refused puts no longer count, incomplete answers."""
    settings = ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"], end_wait_s=0.3, token_cache_s=0.3)
    data = on_map(tiny_rendered[0].session, unique_map("revoked"))
    leaked = mint(Role.ROBOT, robot=data.robot)
    db = worker_sessions(engine)
    done, sent = threading.Event(), [0]

    with (
        StreamWorker(ingestor, db, settings, auth=True) as worker,
        robot_on(_config(worker), data, token=leaked) as robot,
        zenoh.open(_config(worker)) as attacker,
    ):
        robot.open()  # vouched with the key that then leaks
        wait_for(lambda: _session_id(db, data.map_name, data.robot, data.session_id), what="the session opened")
        with db.begin() as session:
            keys.revoke_api_key(session, prefix=leaked.split("_")[1])
        robot.token = mint(Role.ROBOT, robot=data.robot)  # the robot goes on with its new key
        before = _refused(worker, wire.ErrorCode.UNAUTHORIZED)
        settled_before = sum(worker.stats.snapshot()["refused"].values())

        def refused() -> int:
            return _refused(worker, wire.ErrorCode.UNAUTHORIZED) - before

        def settled() -> int:
            # Until its cached key expires the leaked key's puts pass the gate and fail to decode instead.
            return int(sum(worker.stats.snapshot()["refused"].values())) - settled_before

        def flood() -> None:
            # Whoever holds the leaked key keeps some of its puts waiting at all times.
            credentials = wire.encode(wire.Credentials(token=leaked))
            while not done.is_set():
                # Puts that passed while the key was still cached are refused on the robot's change-set key: drain
                # it, or its full channel would hold up the robot's session, and the end's reply with it.
                while robot.changes.try_recv() is not None:
                    pass
                if sent[0] - settled() >= _FLOOD_WINDOW:
                    done.wait(0.001)
                    continue
                attacker.put(robot.key("objects"), b"{}", attachment=credentials, congestion_control=BLOCK)
                sent[0] += 1

        flooding = threading.Thread(target=flood)
        flooding.start()
        try:
            wait_for(lambda: refused() > 0 or None, what="the leaked key refused")
            robot.frames()
            # The snapshot it announces is not sent yet: the end must answer incomplete once the robot's own puts
            # are idle, though the leaked key's puts keep waiting for the gate on the same key.
            missing = _end_reply(robot, len(data.frames), 1)
            at_reply = sent[0]
            robot.snapshot(1)
            applied = _end_reply(robot, len(data.frames), 1)
            wait_for(lambda: sent[0] > at_reply or None, what="the flood still running after the replies")
        finally:
            done.set()
            flooding.join(timeout=60)
    assert isinstance(missing, wire.ErrorReply) and missing.code is wire.ErrorCode.INCOMPLETE, missing
    assert isinstance(applied, wire.ChangeSetReply) and applied.applied_now, applied
    assert {n.observation for n in applied.change_set.new} == {o.symbol for o in data.objects}

"""What the stream worker keeps per session (only open ones), and the gate's two rooms.

The worker tests wait on replies (a published session, an end's answer), never on timings.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import replace

import zenoh

from graph_store.models import Role
from lab.sim.robot import RenderedSession
from react_sg_client import wire
from react_sg_client.publisher import RobotPublisher
from service.stream import StreamWorker
from service.stream.gate import GateQueue
from tests.stream.conftest import PARAMETERS, on_map, robot_on, unique_map, wait_for

#: Sessions streamed one after the other in the board test.
_SESSIONS = 3


def _config(worker: StreamWorker) -> zenoh.Config:
    return wire.zenoh_config(connect=worker.settings.listen)


def test_board_streamed_sessions_applied_forgotten_resent_end_answers_same_change_set(
    secured: StreamWorker, mint: Callable[..., str], tiny_rendered: list[RenderedSession]
) -> None:
    """After N sessions the board keeps none of the applied ones; their end again answers the same change set."""
    base = on_map(tiny_rendered[0].session, unique_map("board"))
    token = mint(Role.ROBOT, robot=base.robot)
    streamed = [replace(base, session_id=f"s{i}") for i in range(_SESSIONS)]
    finals = []
    with RobotPublisher(_config(secured), token=token, snapshot_every=4, end_timeout_s=120.0) as robot:
        for data in streamed:
            finals.append(robot.publish(data, parameters=PARAMETERS).final)
            # The last put of a session may settle just after its end replied: the board forgets it then.
            wait_for(lambda: secured.board.tracked() == set() or None, what=f"{data.session_id} forgotten")
    assert all(final.applied_now for final in finals)
    first = streamed[0]
    with robot_on(_config(secured), first, token=token) as again:
        repeated = again.end(frame_count=len(first.frames), snapshot_sequence=1)  # counts do not matter now
    assert isinstance(repeated, wire.ChangeSetReply) and not repeated.applied_now, repeated
    assert repeated.change_set == finals[0].change_set
    wait_for(lambda: secured.board.tracked() == set() or None, what="nothing kept after the repeated end")
    assert secured.stats.snapshot()["sessions_applied"] == _SESSIONS


def test_gate_queue_full_general_room_vouched_put_still_fits() -> None:
    """A full general room refuses more, while a vouched sender's put still gets room of its own."""
    gate: GateQueue[str, str] = GateQueue(max_messages=2, max_bytes=100, vouched_messages=1, vouched_bytes=100)
    assert gate.offer("stranger-1", "a", 1, vouched=False) is None
    assert gate.offer("stranger-2", "b", 1, vouched=False) is None
    assert "general room" in (gate.offer("stranger-3", "c", 1, vouched=False) or "")
    assert gate.offer("robot", "frame", 1, vouched=True) is None
    assert "vouched room" in (gate.offer("robot", "frame 2", 1, vouched=True) or "")
    assert gate.queued() == {"general": (2, 2), "vouched": (1, 1)}


def test_gate_queue_sender_with_general_puts_waiting_stays_in_order() -> None:
    """A sender vouched while its earlier puts wait in the general room queues behind them, not past them."""
    gate: GateQueue[str, str] = GateQueue(max_messages=10, max_bytes=100, vouched_messages=10, vouched_bytes=100)
    for item in ("stranger", "open", "frame 1"):
        assert gate.offer("robot" if item != "stranger" else "stranger", item, 1, vouched=False) is None
    assert gate.offer("robot", "frame 2", 1, vouched=True) is None  # "open" and "frame 1" still wait
    assert gate.offer("other robot", "its frame", 1, vouched=True) is None
    taken = []
    while len(taken) < 5:
        got = gate.take()
        assert got is not None
        item, size, from_vouched = got
        gate.done(size, from_vouched=from_vouched)
        taken.append(item)
    assert taken.index("open") < taken.index("frame 1") < taken.index("frame 2")
    assert taken[:2] == ["stranger", "its frame"]  # the rooms take turns
    assert gate.queued() == {"general": (0, 0), "vouched": (0, 0)}


def test_gate_queue_closed_hands_out_queued_then_none() -> None:
    """Closing refuses new puts; a blocked taker gets what was queued, then None."""
    gate: GateQueue[str, str] = GateQueue(max_messages=4, max_bytes=100, vouched_messages=4, vouched_bytes=100)
    got: list[object] = []
    taker = threading.Thread(target=lambda: got.append(gate.take()))
    taker.start()  # nothing queued: it waits
    assert gate.offer("robot", "frame", 3, vouched=True) is None
    taker.join(timeout=10)
    assert got == [("frame", 3, True)]
    gate.close()
    assert gate.offer("robot", "late", 1, vouched=True) == "the service is stopping"
    assert gate.take() is None

"""Provisional runs: re-match each session whose stored object layer changed, publish the provisional change set.

One thread takes the sessions the intake marked (:attr:`SessionBoard.dirty`), runs
:meth:`service.ingest.Ingestor.provisional` on each and publishes the result on
``{prefix}/{map}/changes/{robot}/{session}``. Snapshots stored while a run is going coalesce into one run on the
latest stored layer. A failed run is refused on the session's change-set key; the session stays open.
"""

from __future__ import annotations

import logging
import time
import uuid

from graph_store import sessions
from graph_store.models import SessionStatus
from react_sg_client.wire import ChangeSetReply, ErrorCode, SessionKey, encode
from service.change_sets import computed_change_set
from service.stream.context import StreamContext

logger = logging.getLogger(__name__)


class Provisional:
    """The provisional thread's work."""

    def __init__(self, context: StreamContext) -> None:
        self._context = context

    def loop(self) -> None:
        """Run what is marked, batch by batch, until the worker stops."""
        board = self._context.board
        while True:
            with board.progress:
                while not board.dirty and not board.stopping.is_set():
                    board.progress.wait()
                if board.stopping.is_set():
                    return
                batch, board.dirty = board.dirty, {}
            for session_id, (where, sequence) in batch.items():
                try:
                    self._run(session_id, where, sequence)
                except Exception:
                    detail = self._context.internal(f"in the provisional run of {session_id}")
                    self._context.refuse(
                        self._context.keys.session(where.map, where.robot, where.session, "objects"),
                        where,
                        ErrorCode.INTERNAL,
                        f"provisional matching failed: {detail}",
                        counted=False,
                    )

    def _run(self, session_id: uuid.UUID, where: SessionKey, sequence: int) -> None:
        context = self._context
        state = context.board.state(where)
        if state is None:
            return
        with state.lock:
            if state.closed:
                return
            with context.db.begin() as db:
                if sessions.get_session(db, session_id=session_id).status is not SessionStatus.OPEN:
                    return  # another replica applied it meanwhile
            started = time.perf_counter()
            change_set = context.ingestor.provisional(session_id)
        context.stats.add("provisional_runs")
        reply = ChangeSetReply(
            map=where.map,
            robot=where.robot,
            session=where.session,
            final=False,
            snapshot_sequence=sequence,
            change_set=computed_change_set(session_id, change_set),
        )
        context.put(context.keys.changes(where.map, where.robot, where.session), encode(reply))
        logger.info(
            "provisional change set of %s (snapshot %d) in %.0f ms: %d matched, %d absent, %d new",
            session_id,
            sequence,
            1000 * (time.perf_counter() - started),
            len(change_set.matched),
            len(change_set.absent),
            len(change_set.new),
        )

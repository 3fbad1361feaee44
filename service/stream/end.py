"""Ends: a robot's ``.../end`` query applies its session and is answered with the final change set.

The end waits until the session's announced frames and snapshots are stored (for as long as messages of the
session still wait for the gate, are queued or are being stored, then ``end_wait_s`` more; with auth on, only
messages whose token passed the session's writer check count, see :mod:`service.stream.sessions`), applies it
in one transaction (:meth:`service.ingest.Ingestor.finish`, which also hands the map's events to whoever follows
them), publishes the change set on the session's change-set key and then replies with it. Once it is applied
the board forgets the session (it keeps only open ones): a repeated end gets the stored change set, read from
the store. An end that fails leaves the session open, and the robot may end again.
"""

from __future__ import annotations

import zenoh

from react_sg_client.schemas import ChangeSetRead
from react_sg_client.wire import ChangeSetReply, ErrorCode, SessionEnd, SessionKey, WireError, decode, encode
from service.stream.context import StreamContext
from service.stream.sessions import SessionState, sender_of, session_name


class Ends:
    """The end thread's work: :meth:`answer` one end query."""

    def __init__(self, context: StreamContext) -> None:
        self._context = context

    def answer(self, query: zenoh.Query) -> None:
        """Apply the session the query ends and reply with its change set, or with the refusal."""
        context = self._context
        with query:
            key = str(query.key_expr)
            where: SessionKey | None = None
            try:
                where = context.keys.parse_session(key)
                context.stats.count("received", "end")
                payload = b"{}" if query.payload is None else query.payload.to_bytes()
                end = decode(SessionEnd, payload)
                with context.board.ending(where):
                    try:
                        context.check_writer(where, end.token)
                    except WireError:
                        context.board.unvouch(session_name(where), sender_of(end.token))
                        raise
                    if context.auth is not None:
                        # The end's own token: its robot's messages still waiting for the gate hold the end too.
                        context.board.vouch(session_name(where), sender_of(end.token))
                    reply = self._end(where, end)
            except Exception:
                # A transient failure (database, model) must not lose the session: it stays open.
                query.reply_err(encode(context.refuse_exception(key, where, f"applying the session of {key}")))
                return
            # Published before replying, so a robot that got its reply knows its change-set subscribers have it.
            context.put(context.keys.changes(where.map, where.robot, where.session), encode(reply))
            query.reply(query.key_expr, encode(reply))

    def _end(self, where: SessionKey, end: SessionEnd) -> ChangeSetReply:
        context = self._context
        state = self._arrived_state(where)
        if state is None:
            # Applied (by this process earlier, or another replica): answered from the store.
            session_id = context.board.find_id(where)
            assert session_id is not None  # state() returned None: the session exists, applied
            outcome = context.ingestor.finish(session_id)
            return self._reply(where, outcome.change_set, applied_now=outcome.applied_now)
        self._await_progress(state, end, where)
        with state.lock:
            outcome = context.ingestor.finish(state.id)
            state.closed = True
            with context.board.progress:
                context.board.dirty.pop(state.id, None)
                state.frames.clear()  # only the end barrier needed them
        context.board.forget(where)  # applied: the store answers from now on
        if outcome.applied_now:
            context.stats.add("sessions_applied")
        warnings = list(state.warnings) if outcome.applied_now else []
        return self._reply(where, outcome.change_set, applied_now=outcome.applied_now, warnings=warnings)

    @staticmethod
    def _reply(
        where: SessionKey, change_set: ChangeSetRead, *, applied_now: bool, warnings: list[str] | None = None
    ) -> ChangeSetReply:
        return ChangeSetReply(
            map=where.map,
            robot=where.robot,
            session=where.session,
            final=True,
            applied_now=applied_now,
            change_set=change_set,
            warnings=warnings or [],
        )

    def _arrived_state(self, where: SessionKey) -> SessionState | None:
        """The session's state, waiting for an opening still queued or being stored (see ``wait_idle``)."""
        refusal: list[WireError] = []
        found: list[SessionState | None] = []

        def arrived() -> bool:
            try:
                found.append(self._context.board.state(where))
            except WireError as exc:
                if exc.code is not ErrorCode.UNKNOWN_SESSION:
                    raise
                refusal[:] = [exc]
                return False
            return True

        if not self._context.board.wait_idle(where, arrived, locked=False):
            raise refusal[0]
        return found[0]

    def _await_progress(self, state: SessionState, end: SessionEnd, where: SessionKey) -> None:
        """Wait until what the robot says it sent has been handled; raise ``incomplete`` when it never comes."""

        def complete() -> bool:
            frames = len(state.frames) + state.frames_refused
            return frames >= end.frame_count and state.snapshot_handled >= end.snapshot_sequence

        if self._context.board.wait_idle(where, complete, locked=True):
            return
        raise WireError(
            f"received {len(state.frames)} of {end.frame_count} frames and snapshot {state.snapshot_handled} of "
            f"{end.snapshot_sequence}, and nothing more came within {self._context.settings.end_wait_s:g} s: "
            f"resend them, then end again",
            ErrorCode.INCOMPLETE,
        )

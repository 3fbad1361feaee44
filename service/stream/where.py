"""Planners' queries over zenoh: where is X, which objects match a filter, and a session's change set.

``{prefix}/{map}/where/{object_id}`` and ``{prefix}/{map}/where?label=...`` are answered by a few threads of their
own on one channel, each query on its own (one statement through :mod:`service.where`, the same use case as
HTTP's), so one slow answer does not hold up the rest and none waits behind the robots' intake.
``{prefix}/{map}/sessions/{session_id}/changes`` gets a thread of its own: a provisional change set may embed
and match first, which must not hold up where-is.
"""

from __future__ import annotations

import uuid

import zenoh
from sqlalchemy.orm import Session

from graph_store import database, maps, sessions
from graph_store.errors import NotFoundError
from graph_store.records import SessionInfo
from react_sg_client.wire import (
    ChangeSetReply,
    Credentials,
    WhereQuery,
    WhereReply,
    decode,
    encode,
    parse_parameters,
    where_query,
)
from service.stream.context import StreamContext
from service.where import ObjectFilter, find_objects, where_is


def _filter(asked: WhereQuery) -> ObjectFilter:
    return ObjectFilter(
        label=asked.label,
        states=tuple(asked.state or ()),
        room=asked.room,
        region=asked.region,
        as_of=asked.as_of,
        as_of_session=asked.as_of_session,
        limit=asked.limit,
        offset=asked.offset,
    )


class Reads:
    """Answers where, find and change-set queries; each ``answer_*`` replies to one query.

    Where and find run their one statement outside a transaction, as HTTP's where-is does: no BEGIN and COMMIT
    round trips in front of a planner's answer.
    """

    def __init__(self, context: StreamContext) -> None:
        self._context = context
        bind = context.db.kw["bind"]
        self._statements = database.make_read_sessionmaker(bind)

    def _credentials(self, query: zenoh.Query, map_name: str) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        credentials = decode(Credentials, payload) if payload else Credentials()
        self._context.check_reader(map_name, credentials.token)

    def answer_where(self, query: zenoh.Query) -> None:
        """Reply to a where (one object) or find (a filter) query with HTTP's where-is records."""
        context = self._context
        with query:
            key = str(query.key_expr)
            try:
                map_name, object_id = context.keys.parse_where(key)
                context.stats.count("received", "where")
                self._credentials(query, map_name)
                asked = where_query(object_id, parse_parameters(str(query.parameters)))
                with self._statements() as db:
                    if asked.object_id is not None:
                        objects = [where_is(db, map_name=map_name, object_id=asked.object_id)]
                    else:
                        objects = find_objects(db, map_name=map_name, filters=_filter(asked))
            except Exception:
                query.reply_err(encode(context.refuse_exception(key, None, f"answering {key}")))
                return
            query.reply(query.key_expr, encode(WhereReply(map=map_name, objects=objects)))

    def answer_change_set(self, query: zenoh.Query) -> None:
        """Reply to a change-set query with the session's change set (provisional while it is open)."""
        context = self._context
        with query:
            key = str(query.key_expr)
            try:
                map_name, session_id = context.keys.parse_change_set(key)
                context.stats.count("received", "changes")
                self._credentials(query, map_name)
                with context.db.begin() as db:
                    info = _session_of_map(db, map_name, session_id)
                change_set = context.ingestor.change_set(info)
            except Exception:
                query.reply_err(encode(context.refuse_exception(key, None, f"answering {key}")))
                return
            reply = ChangeSetReply(
                map=map_name,
                robot=info.robot,
                session=info.external_id,
                final=not change_set.provisional,
                change_set=change_set,
            )
            query.reply(query.key_expr, encode(reply))


def _session_of_map(db: Session, map_name: str, session_id: uuid.UUID) -> SessionInfo:
    found = maps.find_map_by_name(db, name=map_name)
    if found is None:
        raise NotFoundError(f"map {map_name!r} does not exist")
    info = sessions.get_session(db, session_id=session_id)
    if info.map_id != found.id:
        raise NotFoundError(f"session {session_id} is not a session of map {map_name!r}")
    return info

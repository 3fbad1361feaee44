"""The planner client, zenoh half: ask the service where objects are.

::

    with ZenohPlanner(zenoh_config(connect=["tcp/service-host:7447"])) as planner:
        chair = planner.where("flat", object_id)               # one object: position, room, state, last seen
        chairs = planner.find("flat", label="chair")           # every chair of the map

Answers come from the service's ``{prefix}/{map}/where`` queryable; errors raise :class:`PlannerError`
carrying the service's error reply.
"""

from __future__ import annotations

import contextlib
import uuid
from types import TracebackType

import zenoh

from clients.errors import ClientError
from clients.wire import (
    ErrorReply,
    Keys,
    ObjectStateName,
    ObjectWhere,
    WhereReply,
    WireError,
    decode,
)


class PlannerError(ClientError):
    """The service refused the query or never answered; ``reply`` is its error reply when it sent one."""

    def __init__(self, message: str, reply: ErrorReply | None = None) -> None:
        super().__init__(message)
        self.reply = reply


class ZenohPlanner:
    """Where-is queries over zenoh; use as a context manager (it owns its zenoh session)."""

    def __init__(self, config: zenoh.Config, *, prefix: str = "react", timeout_s: float = 10.0) -> None:
        self._config = config
        self._keys = Keys(prefix)
        self._timeout_s = timeout_s
        self._stack: contextlib.ExitStack | None = None
        self._session: zenoh.Session | None = None

    def __enter__(self) -> ZenohPlanner:
        stack = contextlib.ExitStack()
        self._session = stack.enter_context(zenoh.open(self._config))
        self._stack = stack
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        if self._stack is not None:
            self._stack.close()
        self._stack, self._session = None, None

    def where(self, map_name: str, object_id: uuid.UUID | str) -> ObjectWhere:
        """Where object ``object_id`` of ``map_name`` is now (raises PlannerError ``not_found`` if unknown)."""
        reply = self._ask(self._keys.where(map_name, uuid.UUID(str(object_id))))
        if len(reply.objects) != 1:
            raise PlannerError(f"where {object_id}: expected one object, the service sent {len(reply.objects)}")
        return reply.objects[0]

    def find(
        self, map_name: str, *, label: str | None = None, state: ObjectStateName | None = None, limit: int = 100
    ) -> list[ObjectWhere]:
        """The objects of a map, optionally of one class and state (at most ``limit``)."""
        parameters = [f"limit={limit}"]
        if label is not None:
            parameters.append(f"label={label}")
        if state is not None:
            parameters.append(f"state={state}")
        return self._ask(f"{self._keys.where(map_name)}?{';'.join(parameters)}").objects

    def _ask(self, selector: str) -> WhereReply:
        if self._session is None:
            raise RuntimeError("ZenohPlanner is used outside its with-block")
        for reply in self._session.get(selector, timeout=self._timeout_s):
            if reply.ok is not None:
                return decode(WhereReply, reply.ok.payload.to_bytes(), limit=64 * 1024 * 1024)
            assert reply.err is not None  # a reply is either ok or an error
            try:
                error = decode(ErrorReply, reply.err.payload.to_bytes())
            except WireError as exc:
                raise PlannerError(f"{selector}: unreadable error reply ({exc})") from None
            raise PlannerError(f"{selector}: {error.code}: {error.detail}", error)
        raise PlannerError(f"{selector}: no reply within {self._timeout_s:.0f} s (is the service reachable?)")

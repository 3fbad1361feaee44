"""The planner client: ask the service where objects are and what changed, over HTTP or zenoh.

::

    with HttpPlanner("http://service-host:8000", token=reader_key) as planner:
        here = planner.where("flat", object_id)              # position (and its frame), room, state, last seen
        chairs = planner.find("flat", label="chair", state="present", room="kitchen")
        change_set = planner.changes("flat", session_id)
        moves = planner.history("flat", object_id)           # every applied session's verdict on it
        nearest = planner.search("flat", clip_vector, attribute="clip")
        planner.upload("flat", Path("dumps/session_3"))      # a session dump, applied; returns its change set

    config = zenoh_config(connect=["tcp/service-host:7447"], user="planner", password=zenoh_password)
    with ZenohPlanner(config, token=reader_key) as planner:
        chair = planner.where("flat", object_id)             # WhereRead, as HTTP answers it
        chairs = planner.find("flat", label="chair", state=["present", "absent"], room="kitchen")
        change_set = planner.changes("flat", session_id)     # ChangeSetRead, as HTTP answers it

    async with AsyncHttpPlanner("http://service-host:8000", token=reader_key) as planner:
        here = await planner.where("flat", object_id)

:class:`Planner` is what both transports answer (``where``, ``find``, ``changes``, with the
:mod:`react_sg_client.schemas` models and the filters of HTTP's ``GET /maps/{map}/objects``), and
:class:`AsyncPlanner` its async twin: :class:`AsyncHttpPlanner` on ``httpx.AsyncClient``, or
:class:`ThreadedPlanner` around any planner (the zenoh one: its queries run in a worker thread). Map events
come from :class:`react_sg_client.events.MapEventSubscriber`.

HTTP planners retry 503 and 429 as :class:`Retry` says, waiting what ``Retry-After`` asks (bounded). Every
refusal raises :class:`PlannerError`: from HTTP with the problem-details fields (``status``, ``title``,
``detail``, ``problem``, ``retry_after_s``), from zenoh with the service's :class:`~react_sg_client.wire.ErrorReply`
(``reply``, ``code``).

Nothing here imports zenoh until a :class:`ZenohPlanner` opens its session (an HTTP-only planner installs
``react-sg-client`` without the ``[zenoh]`` extra).
"""

from __future__ import annotations

import asyncio
import email.utils
import io
import itertools
import tarfile
import time
import urllib.parse
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Generic, Protocol, Self, TypeVar, runtime_checkable

import httpx
from pydantic import BaseModel, ValidationError

from react_sg_client.errors import ClientError
from react_sg_client.schemas import (
    ChangeSetRead,
    HistoryEntryRead,
    NeighbourRead,
    ObjectRead,
    ObjectStateName,
    SearchCreate,
    WhereRead,
)
from react_sg_client.wire import (
    ChangeSetReply,
    Credentials,
    ErrorCode,
    ErrorReply,
    Keys,
    WhereReply,
    WireError,
    decode,
    encode,
    find_parameters,
)
from react_sg_client.zenoh_session import ZenohSessionOwner

if TYPE_CHECKING:
    import zenoh

M = TypeVar("M", bound=BaseModel)
T = TypeVar("T")

R = TypeVar("R", ChangeSetReply, WhereReply)


class PlannerError(ClientError):
    """The service refused the request or never answered.

    Over HTTP ``status``, ``title`` and ``detail`` are the problem-details fields, ``problem`` the whole
    document (``{}`` when the body was not one) and ``retry_after_s`` what its ``Retry-After`` asked (None
    without one); over zenoh ``reply`` is the service's error reply.
    """

    def __init__(
        self,
        message: str,
        reply: ErrorReply | None = None,
        *,
        status: int | None = None,
        title: str | None = None,
        detail: str | None = None,
        problem: Mapping[str, Any] | None = None,
        retry_after_s: float | None = None,
    ) -> None:
        super().__init__(message)
        self.reply = reply
        self.status = status
        self.title = title
        self.detail = detail if detail is not None or reply is None else reply.detail
        self.problem: dict[str, Any] = dict(problem or {})
        self.retry_after_s = retry_after_s

    @property
    def code(self) -> ErrorCode | None:
        """The zenoh error code, when the refusal came over zenoh."""
        return None if self.reply is None else self.reply.code


# --------------------------------------------------------------------------------------------- the protocol


@runtime_checkable
class Planner(Protocol):
    """What a planner asks the service, over either transport: the same methods, filters and result models.

    ``find`` takes the filters of HTTP's ``GET /maps/{map}/objects`` with their meanings: ``label`` a class,
    ``state`` one state or several, ``room`` a room symbol or label, ``region`` ``(x0, y0, z0, x1, y1, z1)``
    in metres, ``as_of`` a time and ``as_of_session`` an applied session (the map as it was then), ``limit``
    and ``offset`` a page in object-id order.
    """

    def where(self, map_name: str, object_id: uuid.UUID | str) -> WhereRead:
        """Where the object is now: position, state, room, when last seen, sessions since."""
        ...

    def find(
        self,
        map_name: str,
        *,
        label: str | None = None,
        state: ObjectStateName | Sequence[ObjectStateName] | None = None,
        room: str | None = None,
        region: Sequence[float] | None = None,
        as_of: datetime | None = None,
        as_of_session: uuid.UUID | str | None = None,
        limit: int = 1000,
        offset: int = 0,
    ) -> list[WhereRead]:
        """Where each object is that the filters keep."""
        ...

    def changes(self, map_name: str, session_id: uuid.UUID | str) -> ChangeSetRead:
        """A session's change set: the applied one, or a provisional one while it is open."""
        ...


@runtime_checkable
class AsyncPlanner(Protocol):
    """:class:`Planner`, awaited."""

    async def where(self, map_name: str, object_id: uuid.UUID | str) -> WhereRead:
        """Where the object is now."""
        ...

    async def find(
        self,
        map_name: str,
        *,
        label: str | None = None,
        state: ObjectStateName | Sequence[ObjectStateName] | None = None,
        room: str | None = None,
        region: Sequence[float] | None = None,
        as_of: datetime | None = None,
        as_of_session: uuid.UUID | str | None = None,
        limit: int = 1000,
        offset: int = 0,
    ) -> list[WhereRead]:
        """Where each object is that the filters keep."""
        ...

    async def changes(self, map_name: str, session_id: uuid.UUID | str) -> ChangeSetRead:
        """A session's change set."""
        ...


# --------------------------------------------------------------------------------------------- HTTP


@dataclass(frozen=True)
class Retry:
    """How an HTTP planner retries an answer that says "not now": 503 (the database is away) and 429.

    It waits what the answer's ``Retry-After`` asks (seconds or an HTTP date), ``default_wait_s`` when there is
    none, and gives up (raising the refusal as :class:`PlannerError`) after ``attempts`` retries or when an
    answer asks for more than ``max_wait_s``. ``Retry(attempts=0)`` never retries.
    """

    attempts: int = 3
    max_wait_s: float = 30.0
    default_wait_s: float = 1.0
    statuses: frozenset[int] = field(default=frozenset({429, 503}))

    def __post_init__(self) -> None:
        if self.attempts < 0:
            raise ValueError(f"attempts must be >= 0, got {self.attempts}")
        if not 0 <= self.default_wait_s <= self.max_wait_s:
            raise ValueError(f"need 0 <= default_wait_s <= max_wait_s, got {self.default_wait_s}, {self.max_wait_s}")

    def wait_s(self, response: httpx.Response, retry: int) -> float | None:
        """Seconds to wait before retry number ``retry`` (from 1) after ``response``; None: do not retry."""
        if response.status_code not in self.statuses or retry > self.attempts:
            return None
        asked = retry_after_s(response.headers.get("retry-after"))
        wait = self.default_wait_s if asked is None else asked
        return wait if wait <= self.max_wait_s else None


def retry_after_s(value: str | None, *, now: datetime | None = None) -> float | None:
    """Seconds a ``Retry-After`` header asks for (delay-seconds or an HTTP date); None when absent or unreadable."""
    if value is None:
        return None
    text = value.strip()
    if text.isdigit():
        return float(text)
    try:
        when = email.utils.parsedate_to_datetime(text)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return max(0.0, (when - (now or datetime.now(UTC))).total_seconds())


def _tar_gz(dump_dir: Path) -> bytes:
    """A gzipped tar of one session dump directory (what ``POST /maps/{map}/sessions`` takes)."""
    if not (dump_dir / "session.json").is_file():
        raise ClientError(f"{dump_dir} is not a session dump (no session.json)")
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        tar.add(dump_dir, arcname=dump_dir.name)
    return buffer.getvalue()


def _object_params(
    label: str | None,
    state: ObjectStateName | Sequence[ObjectStateName] | None,
    room: str | None,
    region: Sequence[float] | None,
    as_of: datetime | None,
    as_of_session: uuid.UUID | str | None,
    limit: int,
    offset: int,
) -> list[tuple[str, str]]:
    """The query of ``GET /maps/{map}/objects`` for these filters."""
    params: list[tuple[str, str]] = [("limit", str(limit)), ("offset", str(offset))]
    if label is not None:
        params.append(("label", label))
    states = [state] if isinstance(state, str) else list(state or ())
    params += [("state", s) for s in states]
    if as_of is not None:
        params.append(("as_of", as_of.isoformat()))
    if as_of_session is not None:
        params.append(("as_of_session", str(uuid.UUID(str(as_of_session)))))
    if room is not None:
        params.append(("room", room))
    if region is not None:
        if len(region) != 6:
            raise ValueError(f"region must be x0,y0,z0,x1,y1,z1, got {len(region)} numbers")
        params.append(("region", ",".join(repr(float(v)) for v in region)))
    return params


def _parse(model: type[M], body: Any) -> M:
    """The answer as ``model`` (PlannerError when it is not one)."""
    try:
        return model.model_validate(body)
    except ValidationError as exc:
        raise PlannerError(f"the service answered something that is not a {model.__name__}: {exc}") from exc


def _parse_list(model: type[M], body: Any) -> list[M]:
    """The items of a ``{"data": [...], "count": n}`` envelope."""
    items = body.get("data") if isinstance(body, dict) else None
    if not isinstance(items, list):
        raise PlannerError(f"the service answered something that is not a list of {model.__name__}")
    return [_parse(model, item) for item in items]


def _one(model: type[M]) -> Callable[[Any], M]:
    return lambda body: _parse(model, body)


def _many(model: type[M]) -> Callable[[Any], list[M]]:
    return lambda body: _parse_list(model, body)


@dataclass(frozen=True)
class _Call(Generic[T]):
    """One HTTP request of the API and how its answer reads, built once for the sync and the async planner."""

    method: str
    url: str
    parse: Callable[[Any], T]
    params: Sequence[tuple[str, str]] = ()
    json_body: Any = None
    content: bytes | None = None
    headers: Mapping[str, str] | None = None
    upload: bool = False


class _HttpApi:
    """What both HTTP planners share: the requests, the retry policy, and reading answers and refusals.

    Each planner only sends a :class:`_Call` (blocking or awaited) and retries it as :meth:`_wait_s` says.
    """

    def __init__(
        self, base_url: str, token: str | None, retry: Retry | None, *, owned: bool, upload_timeout_s: float
    ) -> None:
        self._base = base_url.rstrip("/")
        self._headers = {"authorization": f"Bearer {token}"} if token else {}
        self._retry = Retry() if retry is None else retry
        self._owned = owned  # a supplied client is not closed here, and its own timeouts apply
        self._upload_timeout = httpx.Timeout(upload_timeout_s) if owned else None

    def _map(self, map_name: str) -> str:
        return f"{self._base}/maps/{urllib.parse.quote(map_name, safe='')}"

    def _object_url(self, map_name: str, object_id: uuid.UUID | str) -> str:
        return f"{self._map(map_name)}/objects/{uuid.UUID(str(object_id))}"

    def _where_call(self, map_name: str, object_id: uuid.UUID | str) -> _Call[WhereRead]:
        return _Call("GET", self._object_url(map_name, object_id), _one(WhereRead))

    def _objects_call(self, map_name: str, params: list[tuple[str, str]]) -> _Call[list[ObjectRead]]:
        return _Call("GET", f"{self._map(map_name)}/objects", _many(ObjectRead), params)

    def _find_call(self, map_name: str, params: list[tuple[str, str]]) -> _Call[list[WhereRead]]:
        return _Call("GET", f"{self._map(map_name)}/where", _many(WhereRead), params)

    def _history_call(self, map_name: str, object_id: uuid.UUID | str) -> _Call[list[HistoryEntryRead]]:
        return _Call("GET", f"{self._object_url(map_name, object_id)}/history", _many(HistoryEntryRead))

    def _changes_call(self, map_name: str, session_id: uuid.UUID | str) -> _Call[ChangeSetRead]:
        url = f"{self._map(map_name)}/sessions/{uuid.UUID(str(session_id))}/changes"
        return _Call("GET", url, _one(ChangeSetRead))

    def _search_call(
        self, map_name: str, vector: Sequence[float], k: int, attribute: str | None
    ) -> _Call[list[NeighbourRead]]:
        body = SearchCreate(vector=[float(v) for v in vector], k=k, attribute=attribute)
        url = f"{self._map(map_name)}/search"
        return _Call("POST", url, _many(NeighbourRead), json_body=body.model_dump(mode="json"))

    def _upload_call(self, map_name: str, dump_dir: Path | str) -> _Call[ChangeSetRead]:
        return _Call(
            "POST",
            f"{self._map(map_name)}/sessions",
            _one(ChangeSetRead),
            content=_tar_gz(Path(dump_dir)),
            headers={"content-type": "application/gzip"},
            upload=True,
        )

    def _kwargs(self, call: _Call[Any], upload_timeout: httpx.Timeout | None) -> dict[str, Any]:
        extra: dict[str, Any] = {"timeout": upload_timeout} if call.upload and upload_timeout is not None else {}
        return {
            "params": list(call.params),
            "json": call.json_body,
            "content": call.content,
            "headers": {**self._headers, **(call.headers or {})},
            **extra,
        }

    @staticmethod
    def _transport_error(call: _Call[Any], exc: httpx.HTTPError) -> PlannerError:
        return PlannerError(f"{call.method} {call.url}: {type(exc).__name__}: {exc}")

    def _wait_s(self, call: _Call[Any], response: httpx.Response, retry: int) -> float:
        """Seconds to wait before retry number ``retry`` (from 1) of a refused call; raises the refusal instead
        when the policy does not retry it."""
        wait = self._retry.wait_s(response, retry)
        if wait is None:
            raise self._refusal(call, response)
        return wait

    @staticmethod
    def _refusal(call: _Call[Any], response: httpx.Response) -> PlannerError:
        try:
            problem = response.json()
        except ValueError:
            problem = {}
        if not isinstance(problem, dict):
            problem = {}
        title = problem.get("title") or response.reason_phrase
        detail = problem.get("detail") or response.text[:500]
        return PlannerError(
            f"{call.method} {call.url}: {response.status_code} {title}: {detail}",
            status=response.status_code,
            title=str(title),
            detail=str(detail),
            problem=problem,
            retry_after_s=retry_after_s(response.headers.get("retry-after")),
        )


class HttpPlanner(_HttpApi):
    """Typed calls of the service's HTTP API (a :class:`Planner`); use as a context manager or call :meth:`close`.

    ``client`` lets a caller supply its own ``httpx.Client`` (a test's ``TestClient``, custom TLS); it is
    then not closed here and its own timeouts apply. Otherwise ``timeout_s`` bounds every call but uploads,
    which get ``upload_timeout_s`` (embedding and matching a session takes a while). ``retry`` says how 503
    and 429 are retried (default :class:`Retry`).
    """

    def __init__(
        self,
        base_url: str,
        token: str | None = None,
        *,
        timeout_s: float = 30.0,
        upload_timeout_s: float = 600.0,
        retry: Retry | None = None,
        client: httpx.Client | None = None,
    ) -> None:
        super().__init__(base_url, token, retry, owned=client is None, upload_timeout_s=upload_timeout_s)
        self._client = client if client is not None else httpx.Client(timeout=httpx.Timeout(timeout_s))

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the HTTP connections (unless the client was supplied)."""
        if self._owned:
            self._client.close()

    def _send(self, call: _Call[T]) -> T:
        for retry in itertools.count(1):
            try:
                response = self._client.request(call.method, call.url, **self._kwargs(call, self._upload_timeout))
            except httpx.HTTPError as exc:
                raise self._transport_error(call, exc) from exc
            if response.is_success:
                return call.parse(response.json())
            time.sleep(self._wait_s(call, response, retry))
        raise AssertionError("unreachable")  # itertools.count never ends

    def where(self, map_name: str, object_id: uuid.UUID | str) -> WhereRead:
        """Where the object is now: position, state, room, when last seen, sessions since."""
        return self._send(self._where_call(map_name, object_id))

    def find(
        self,
        map_name: str,
        *,
        label: str | None = None,
        state: ObjectStateName | Sequence[ObjectStateName] | None = None,
        room: str | None = None,
        region: Sequence[float] | None = None,
        as_of: datetime | None = None,
        as_of_session: uuid.UUID | str | None = None,
        limit: int = 1000,
        offset: int = 0,
    ) -> list[WhereRead]:
        """Where each object is that the filters keep (see :class:`Planner`), in object-id order: one request
        (``GET /maps/{map}/where``), the records zenoh's find answers. With ``as_of`` or ``as_of_session`` the
        objects, their rooms, last sightings and sessions since are the map's then.
        """
        params = _object_params(label, state, room, region, as_of, as_of_session, limit, offset)
        return self._send(self._find_call(map_name, params))

    def objects(
        self,
        map_name: str,
        label: str | None = None,
        state: ObjectStateName | Sequence[ObjectStateName] | None = None,
        as_of: datetime | None = None,
        as_of_session: uuid.UUID | str | None = None,
        room: str | None = None,
        region: Sequence[float] | None = None,
        *,
        limit: int = 1000,
        offset: int = 0,
    ) -> list[ObjectRead]:
        """The map's objects alone (``GET /maps/{map}/objects``): the list :meth:`find` answers where-is records of."""
        params = _object_params(label, state, room, region, as_of, as_of_session, limit, offset)
        return self._send(self._objects_call(map_name, params))

    def history(self, map_name: str, object_id: uuid.UUID | str) -> list[HistoryEntryRead]:
        """Every applied session's verdict on the object, oldest first."""
        return self._send(self._history_call(map_name, object_id))

    def changes(self, map_name: str, session_id: uuid.UUID | str) -> ChangeSetRead:
        """A session's change set: the applied one, or a provisional one while it is open."""
        return self._send(self._changes_call(map_name, session_id))

    def search(
        self, map_name: str, vector: Sequence[float], k: int = 10, attribute: str | None = None
    ) -> list[NeighbourRead]:
        """The ``k`` objects nearest to ``vector``: by visual embedding, or by the named attribute's vectors."""
        return self._send(self._search_call(map_name, vector, k, attribute))

    def upload(self, map_name: str, dump_dir: Path | str) -> ChangeSetRead:
        """Upload a session dump directory (tarred and gzipped here), applied; returns its change set."""
        return self._send(self._upload_call(map_name, dump_dir))


class AsyncHttpPlanner(_HttpApi):
    """:class:`HttpPlanner` on ``httpx.AsyncClient`` (an :class:`AsyncPlanner`); use with ``async with``.

    The same arguments, answers, errors and retries.
    """

    def __init__(
        self,
        base_url: str,
        token: str | None = None,
        *,
        timeout_s: float = 30.0,
        upload_timeout_s: float = 600.0,
        retry: Retry | None = None,
        client: httpx.AsyncClient | None = None,
    ) -> None:
        super().__init__(base_url, token, retry, owned=client is None, upload_timeout_s=upload_timeout_s)
        self._client = client if client is not None else httpx.AsyncClient(timeout=httpx.Timeout(timeout_s))

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Close the HTTP connections (unless the client was supplied)."""
        if self._owned:
            await self._client.aclose()

    async def _send(self, call: _Call[T]) -> T:
        for retry in itertools.count(1):
            try:
                kwargs = self._kwargs(call, self._upload_timeout)
                response = await self._client.request(call.method, call.url, **kwargs)
            except httpx.HTTPError as exc:
                raise self._transport_error(call, exc) from exc
            if response.is_success:
                return call.parse(response.json())
            await asyncio.sleep(self._wait_s(call, response, retry))
        raise AssertionError("unreachable")  # itertools.count never ends

    async def where(self, map_name: str, object_id: uuid.UUID | str) -> WhereRead:
        """Where the object is now: position, state, room, when last seen, sessions since."""
        return await self._send(self._where_call(map_name, object_id))

    async def find(
        self,
        map_name: str,
        *,
        label: str | None = None,
        state: ObjectStateName | Sequence[ObjectStateName] | None = None,
        room: str | None = None,
        region: Sequence[float] | None = None,
        as_of: datetime | None = None,
        as_of_session: uuid.UUID | str | None = None,
        limit: int = 1000,
        offset: int = 0,
    ) -> list[WhereRead]:
        """Where each object is that the filters keep, in object-id order: one request (as :meth:`HttpPlanner.find`)."""
        params = _object_params(label, state, room, region, as_of, as_of_session, limit, offset)
        return await self._send(self._find_call(map_name, params))

    async def objects(
        self,
        map_name: str,
        label: str | None = None,
        state: ObjectStateName | Sequence[ObjectStateName] | None = None,
        as_of: datetime | None = None,
        as_of_session: uuid.UUID | str | None = None,
        room: str | None = None,
        region: Sequence[float] | None = None,
        *,
        limit: int = 1000,
        offset: int = 0,
    ) -> list[ObjectRead]:
        """The map's objects alone, in one request."""
        params = _object_params(label, state, room, region, as_of, as_of_session, limit, offset)
        return await self._send(self._objects_call(map_name, params))

    async def history(self, map_name: str, object_id: uuid.UUID | str) -> list[HistoryEntryRead]:
        """Every applied session's verdict on the object, oldest first."""
        return await self._send(self._history_call(map_name, object_id))

    async def changes(self, map_name: str, session_id: uuid.UUID | str) -> ChangeSetRead:
        """A session's change set: the applied one, or a provisional one while it is open."""
        return await self._send(self._changes_call(map_name, session_id))

    async def search(
        self, map_name: str, vector: Sequence[float], k: int = 10, attribute: str | None = None
    ) -> list[NeighbourRead]:
        """The ``k`` objects nearest to ``vector``."""
        return await self._send(self._search_call(map_name, vector, k, attribute))

    async def upload(self, map_name: str, dump_dir: Path | str) -> ChangeSetRead:
        """Upload a session dump directory, applied; returns its change set."""
        return await self._send(self._upload_call(map_name, dump_dir))


class ThreadedPlanner:
    """Any :class:`Planner` as an :class:`AsyncPlanner`: each call runs in a worker thread (``asyncio.to_thread``).

    For the zenoh planner, whose queries block: ``ThreadedPlanner(zenoh_planner)`` inside its ``with`` block.
    The event loop stays free while a query waits for its reply.
    """

    def __init__(self, planner: Planner) -> None:
        self.planner = planner

    async def _run(self, call: Callable[[], T]) -> T:
        return await asyncio.to_thread(call)

    async def where(self, map_name: str, object_id: uuid.UUID | str) -> WhereRead:
        """Where the object is now."""
        return await self._run(lambda: self.planner.where(map_name, object_id))

    async def find(
        self,
        map_name: str,
        *,
        label: str | None = None,
        state: ObjectStateName | Sequence[ObjectStateName] | None = None,
        room: str | None = None,
        region: Sequence[float] | None = None,
        as_of: datetime | None = None,
        as_of_session: uuid.UUID | str | None = None,
        limit: int = 1000,
        offset: int = 0,
    ) -> list[WhereRead]:
        """Where each object is that the filters keep."""
        return await self._run(
            lambda: self.planner.find(
                map_name,
                label=label,
                state=state,
                room=room,
                region=region,
                as_of=as_of,
                as_of_session=as_of_session,
                limit=limit,
                offset=offset,
            )
        )

    async def changes(self, map_name: str, session_id: uuid.UUID | str) -> ChangeSetRead:
        """A session's change set."""
        return await self._run(lambda: self.planner.changes(map_name, session_id))


# --------------------------------------------------------------------------------------------- zenoh


class ZenohPlanner(ZenohSessionOwner):
    """Where-is, find and change-set queries over zenoh; use as a context manager (it owns its zenoh session).

    The answers are HTTP's models (:class:`~react_sg_client.schemas.WhereRead`,
    :class:`~react_sg_client.schemas.ChangeSetRead`) with the same values, and ``find`` takes the filters of
    HTTP's object list. ``token`` (a reader key of the map at least) travels as each query's
    :class:`~react_sg_client.wire.Credentials` payload.
    """

    def __init__(
        self, config: zenoh.Config, *, prefix: str = "react", token: str | None = None, timeout_s: float = 10.0
    ) -> None:
        super().__init__(config)
        self._keys = Keys(prefix)
        self._credentials = encode(Credentials(token=token))
        self._timeout_s = timeout_s

    def where(self, map_name: str, object_id: uuid.UUID | str) -> WhereRead:
        """Where object ``object_id`` of ``map_name`` is now (raises PlannerError ``not_found`` if unknown)."""
        reply = self._ask(self._keys.where(map_name, uuid.UUID(str(object_id))), WhereReply)
        if len(reply.objects) != 1:
            raise PlannerError(f"where {object_id}: expected one object, the service sent {len(reply.objects)}")
        return reply.objects[0]

    def find(
        self,
        map_name: str,
        *,
        label: str | None = None,
        state: ObjectStateName | Sequence[ObjectStateName] | None = None,
        room: str | None = None,
        region: Sequence[float] | None = None,
        as_of: datetime | None = None,
        as_of_session: uuid.UUID | str | None = None,
        limit: int = 1000,
        offset: int = 0,
    ) -> list[WhereRead]:
        """Where each object of the map is that HTTP's object list keeps for the same filters, in id order.

        ``state`` one state or several; ``room`` a room symbol or label; ``region`` ``(x0, y0, z0, x1, y1, z1)``
        in metres; ``as_of`` a time, ``as_of_session`` an applied session: the map as it was then.
        """
        parameters = find_parameters(
            label=label,
            state=state,
            room=room,
            region=region,
            as_of=as_of,
            as_of_session=as_of_session,
            limit=limit,
            offset=offset,
        )
        return self._ask(f"{self._keys.where(map_name)}?{parameters}", WhereReply).objects

    def changes(self, map_name: str, session_id: uuid.UUID | str) -> ChangeSetRead:
        """A session's change set: the applied one, or a provisional one while it is open."""
        return self._ask(self._keys.change_set(map_name, uuid.UUID(str(session_id))), ChangeSetReply).change_set

    def _ask(self, selector: str, model: type[R]) -> R:
        for reply in self.session.get(selector, payload=self._credentials, timeout=self._timeout_s):
            if reply.ok is not None:
                return decode(model, reply.ok.payload.to_bytes(), limit=64 * 1024 * 1024)
            assert reply.err is not None  # a reply is either ok or an error
            try:
                error = decode(ErrorReply, reply.err.payload.to_bytes())
            except WireError as exc:
                raise PlannerError(f"{selector}: unreadable error reply ({exc})") from None
            raise PlannerError(f"{selector}: {error.code}: {error.detail}", error)
        raise PlannerError(f"{selector}: no reply within {self._timeout_s:.0f} s (is the service reachable?)")

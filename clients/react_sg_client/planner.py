"""The planner client: ask the service where objects are and what changed, over HTTP or zenoh.

::

    with HttpPlanner("http://service-host:8000", token=reader_key) as planner:
        here = planner.where("flat", object_id)              # position, room, state, last seen, sessions since
        chairs = planner.objects("flat", label="chair", state="present")
        moves = planner.history("flat", object_id)           # every applied session's verdict on it
        change_set = planner.changes("flat", session_id)
        nearest = planner.search("flat", clip_vector, attribute="clip")
        planner.upload("flat", Path("dumps/session_3"))      # a session dump, applied; returns its change set

    config = zenoh_config(connect=["tcp/service-host:7447"], user="planner", password=zenoh_password)
    with ZenohPlanner(config, token=reader_key) as planner:
        chair = planner.where("flat", object_id)             # WhereRead, as HTTP answers it
        chairs = planner.find("flat", label="chair", state=["present", "absent"], room="kitchen")
        change_set = planner.changes("flat", session_id)     # ChangeSetRead, as HTTP answers it

Both transports answer with the :mod:`react_sg_client.schemas` models. Every refusal raises :class:`PlannerError`:
from HTTP with the problem-details fields (``status``, ``title``, ``detail``, ``problem``), from zenoh with the
service's :class:`~react_sg_client.wire.ErrorReply` (``reply``, ``code``).
"""

from __future__ import annotations

import io
import tarfile
import urllib.parse
import uuid
from collections.abc import Mapping, Sequence
from datetime import datetime
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

import httpx
import zenoh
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

M = TypeVar("M", bound=BaseModel)
R = TypeVar("R", ChangeSetReply, WhereReply)


class PlannerError(ClientError):
    """The service refused the request or never answered.

    Over HTTP ``status``, ``title`` and ``detail`` are the problem-details fields and ``problem`` the whole
    document (``{}`` when the body was not one); over zenoh ``reply`` is the service's error reply.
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
    ) -> None:
        super().__init__(message)
        self.reply = reply
        self.status = status
        self.title = title
        self.detail = detail if detail is not None or reply is None else reply.detail
        self.problem: dict[str, Any] = dict(problem or {})

    @property
    def code(self) -> ErrorCode | None:
        """The zenoh error code, when the refusal came over zenoh."""
        return None if self.reply is None else self.reply.code


# --------------------------------------------------------------------------------------------- HTTP


def _tar_gz(dump_dir: Path) -> bytes:
    """A gzipped tar of one session dump directory (what ``POST /maps/{map}/sessions`` takes)."""
    if not (dump_dir / "session.json").is_file():
        raise ClientError(f"{dump_dir} is not a session dump (no session.json)")
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        tar.add(dump_dir, arcname=dump_dir.name)
    return buffer.getvalue()


class HttpPlanner:
    """Typed calls of the service's HTTP API; use as a context manager or call :meth:`close`.

    ``client`` lets a caller supply its own ``httpx.Client`` (a test's ``TestClient``, custom TLS); it is
    then not closed here and its own timeouts apply. Otherwise ``timeout_s`` bounds every call but uploads,
    which get ``upload_timeout_s`` (embedding and matching a session takes a while).
    """

    def __init__(
        self,
        base_url: str,
        token: str | None = None,
        *,
        timeout_s: float = 30.0,
        upload_timeout_s: float = 600.0,
        client: httpx.Client | None = None,
    ) -> None:
        self._base = base_url.rstrip("/")
        self._headers = {"authorization": f"Bearer {token}"} if token else {}
        self._upload_timeout = httpx.Timeout(upload_timeout_s)
        self._owned = client is None
        self._client = client if client is not None else httpx.Client(timeout=httpx.Timeout(timeout_s))

    def __enter__(self) -> HttpPlanner:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the HTTP connections (unless the client was supplied)."""
        if self._owned:
            self._client.close()

    def _map(self, map_name: str) -> str:
        return f"{self._base}/maps/{urllib.parse.quote(map_name, safe='')}"

    def _request(
        self,
        method: str,
        url: str,
        *,
        params: Sequence[tuple[str, str]] = (),
        json_body: Any = None,
        content: bytes | None = None,
        headers: Mapping[str, str] | None = None,
        timeout: httpx.Timeout | None = None,
    ) -> Any:
        extra: dict[str, Any] = {"timeout": timeout} if timeout is not None and self._owned else {}
        try:
            response = self._client.request(
                method,
                url,
                params=list(params),
                json=json_body,
                content=content,
                headers={**self._headers, **(headers or {})},
                **extra,
            )
        except httpx.HTTPError as exc:
            raise PlannerError(f"{method} {url}: {type(exc).__name__}: {exc}") from exc
        if response.is_success:
            return response.json()
        try:
            problem = response.json()
        except ValueError:
            problem = {}
        if not isinstance(problem, dict):
            problem = {}
        title = problem.get("title") or response.reason_phrase
        detail = problem.get("detail") or response.text[:500]
        raise PlannerError(
            f"{method} {url}: {response.status_code} {title}: {detail}",
            status=response.status_code,
            title=str(title),
            detail=str(detail),
            problem=problem,
        )

    @staticmethod
    def _parse(model: type[M], body: Any) -> M:
        try:
            return model.model_validate(body)
        except ValidationError as exc:
            raise PlannerError(f"the service answered something that is not a {model.__name__}: {exc}") from exc

    @classmethod
    def _parse_list(cls, model: type[M], body: Any) -> list[M]:
        """The items of a ``{"data": [...], "count": n}`` envelope."""
        items = body.get("data") if isinstance(body, dict) else None
        if not isinstance(items, list):
            raise PlannerError(f"the service answered something that is not a list of {model.__name__}")
        return [cls._parse(model, item) for item in items]

    def where(self, map_name: str, object_id: uuid.UUID | str) -> WhereRead:
        """Where the object is now: position, state, room, when last seen, sessions since."""
        body = self._request("GET", f"{self._map(map_name)}/objects/{uuid.UUID(str(object_id))}")
        return self._parse(WhereRead, body)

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
        """The map's objects now (or as of a time or session), by class, state(s), room and box.

        ``region`` is ``(x0, y0, z0, x1, y1, z1)`` in metres; ``room`` a room symbol or label.
        """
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
        return self._parse_list(ObjectRead, self._request("GET", f"{self._map(map_name)}/objects", params=params))

    def history(self, map_name: str, object_id: uuid.UUID | str) -> list[HistoryEntryRead]:
        """Every applied session's verdict on the object, oldest first."""
        url = f"{self._map(map_name)}/objects/{uuid.UUID(str(object_id))}/history"
        return self._parse_list(HistoryEntryRead, self._request("GET", url))

    def changes(self, map_name: str, session_id: uuid.UUID | str) -> ChangeSetRead:
        """A session's change set: the applied one, or a provisional one while it is open."""
        url = f"{self._map(map_name)}/sessions/{uuid.UUID(str(session_id))}/changes"
        return self._parse(ChangeSetRead, self._request("GET", url))

    def search(
        self, map_name: str, vector: Sequence[float], k: int = 10, attribute: str | None = None
    ) -> list[NeighbourRead]:
        """The ``k`` objects nearest to ``vector``: by visual embedding, or by the named attribute's vectors."""
        body = SearchCreate(vector=[float(v) for v in vector], k=k, attribute=attribute)
        answer = self._request("POST", f"{self._map(map_name)}/search", json_body=body.model_dump(mode="json"))
        return self._parse_list(NeighbourRead, answer)

    def upload(self, map_name: str, dump_dir: Path | str) -> ChangeSetRead:
        """Upload a session dump directory (tarred and gzipped here), applied; returns its change set."""
        answer = self._request(
            "POST",
            f"{self._map(map_name)}/sessions",
            content=_tar_gz(Path(dump_dir)),
            headers={"content-type": "application/gzip"},
            timeout=self._upload_timeout,
        )
        return self._parse(ChangeSetRead, answer)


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

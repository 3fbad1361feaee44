"""The zenoh worker's lifecycle: one zenoh session, its subscriber and queryables, and the threads of each job.

Each thread drains its own queue (nothing runs in a zenoh callback but the intake's measuring one):

=========================  ====================================================  ==============================
thread                     drains                                                job
=========================  ====================================================  ==============================
``zenoh-gate``             every inbound put                                     :mod:`service.stream.intake`
``zenoh-intake-N``         the robots' lanes                                     :mod:`service.stream.intake`
``zenoh-provisional``      sessions whose layer changed                          :mod:`service.stream.provisional`
``zenoh-end``              ``.../end`` queries                                   :mod:`service.stream.end`
``zenoh-where-N``          ``.../where`` queries                                 :mod:`service.stream.where`
``zenoh-changes``          ``.../sessions/{id}/changes`` queries                 :mod:`service.stream.where`
=========================  ====================================================  ==============================

Map events are published from the thread that applied the session (:mod:`service.stream.events`).
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable, Iterator
from types import TracebackType
from typing import Any, TypeVar

import zenoh
from prometheus_client.registry import CollectorRegistry
from sqlalchemy.orm import Session, sessionmaker

from react_sg_client.wire import Keys
from service.ingest import Ingestor
from service.settings import ZenohSettings
from service.stream.auth import StreamAuth
from service.stream.context import StreamContext
from service.stream.end import Ends
from service.stream.events import EventPublisher
from service.stream.intake import Intake
from service.stream.provisional import Provisional
from service.stream.sessions import SessionBoard
from service.stream.stats import StreamCollector, StreamStats
from service.stream.where import Reads

logger = logging.getLogger(__name__)

_JOIN_TIMEOUT_S = 10.0
#: Threads answering where-is: planners ask at their own rates, each answer waits on a database round trip, so
#: a few drain the one channel (its receive is thread-safe) and one slow answer holds up no other.
_WHERE_THREADS = 4
T = TypeVar("T")


class StreamWorker:
    """The zenoh side of the service; use as a context manager (``with StreamWorker(...):``)."""

    def __init__(self, ingestor: Ingestor, db: sessionmaker[Session], settings: ZenohSettings, *, auth: bool) -> None:
        self._context = StreamContext(
            ingestor=ingestor,
            db=db,
            settings=settings,
            keys=Keys(settings.prefix),
            board=SessionBoard(ingestor, db, end_wait_s=settings.end_wait_s, vouched_only=auth),
            auth=StreamAuth(db, ttl_s=settings.token_cache_s) if auth else None,
        )
        self._intake = Intake(self._context)
        self._provisional = Provisional(self._context)
        self._ends = Ends(self._context)
        self._reads = Reads(self._context)
        self._events = EventPublisher(self._context)
        self._stack: contextlib.ExitStack | None = None
        self._entities: list[Any] = []
        self._threads: list[threading.Thread] = []

    @property
    def settings(self) -> ZenohSettings:
        """The zenoh settings the worker runs with."""
        return self._context.settings

    @property
    def board(self) -> SessionBoard:
        """The sessions the worker tracks (open ones; an applied session is forgotten)."""
        return self._context.board

    @property
    def stats(self) -> StreamStats:
        """What the worker has seen since it started."""
        return self._context.stats

    @property
    def session(self) -> zenoh.Session:
        """The worker's open zenoh session (the viewer's live feed listens to its publications on it)."""
        assert self._context.session is not None, "the stream worker is not running"
        return self._context.session

    def __enter__(self) -> StreamWorker:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.stop()

    def start(self) -> None:
        """Open the zenoh session, declare the subscriber and queryables, start the threads."""
        context, settings, keys = self._context, self._context.settings, self._context.keys
        stack = contextlib.ExitStack()
        self._intake.reopen()
        try:
            session = stack.enter_context(zenoh.open(settings.config()))
            capacity = settings.channel_capacity
            inbound = session.declare_subscriber(keys.inbound(), self._intake.arrive)
            ends = session.declare_queryable(keys.end_queries(), zenoh.handlers.FifoChannel(capacity))
            wheres = session.declare_queryable(keys.where_queries(), zenoh.handlers.FifoChannel(capacity))
            change_sets = session.declare_queryable(keys.change_set_queries(), zenoh.handlers.FifoChannel(capacity))
        except BaseException:
            stack.close()
            raise
        self._stack, context.session = stack, session
        self._entities = [inbound, ends, wheres, change_sets]
        context.board.stopping.clear()
        self._events.start()
        self._threads = [
            threading.Thread(target=self._intake.gate_loop, name="zenoh-gate"),
            *(
                threading.Thread(target=self._intake.intake_loop, name=f"zenoh-intake-{i}")
                for i in range(settings.intake_threads)
            ),
            threading.Thread(target=self._drain, args=(ends.handler, self._ends.answer), name="zenoh-end"),
            threading.Thread(target=self._provisional.loop, name="zenoh-provisional"),
            *(
                threading.Thread(
                    target=self._drain, args=(wheres.handler, self._reads.answer_where), name=f"zenoh-where-{i}"
                )
                for i in range(_WHERE_THREADS)
            ),
            threading.Thread(
                target=self._drain, args=(change_sets.handler, self._reads.answer_change_set), name="zenoh-changes"
            ),
        ]
        for thread in self._threads:
            thread.start()
        logger.info(
            "zenoh worker up: %s mode, listening on %s, connecting to %s, prefix %r, auth %s",
            settings.mode,
            settings.listen,
            settings.connect,
            settings.prefix,
            "on" if context.auth is not None else "off",
        )

    def stop(self) -> None:
        """Stop taking messages, let the threads finish what they hold, close the zenoh session."""
        if self._stack is None:
            return
        self._context.board.stopping.set()
        self._context.board.notify()
        # Undeclaring closes each FifoChannel, which ends the thread draining it; closed lanes end the intake
        # threads once they have stored what was admitted.
        for entity in self._entities:
            entity.undeclare()
        self._intake.close()
        for thread in self._threads:
            thread.join(_JOIN_TIMEOUT_S)
            if thread.is_alive():
                logger.warning("zenoh worker thread %s did not stop within %.0f s", thread.name, _JOIN_TIMEOUT_S)
        self._events.stop()
        self._stack.close()
        self._stack, self._context.session, self._entities, self._threads = None, None, [], []
        logger.info("zenoh worker stopped: %s", self.stats.snapshot())

    def _drain(self, handler: zenoh.Handler[T], handle: Callable[[T], None]) -> None:
        while True:
            try:
                item = handler.recv()
            except zenoh.ZError:
                return  # the channel closed: stop() undeclared its entity
            try:
                handle(item)
            except Exception:
                # Handlers answer what they expect; this is the last line that keeps the thread alive.
                self._context.internal("handling a message")


@contextlib.contextmanager
def open_worker(
    settings: ZenohSettings,
    ingestor: Ingestor,
    db: sessionmaker[Session],
    *,
    auth: bool,
    registry: CollectorRegistry | None = None,
) -> Iterator[StreamWorker | None]:
    """The running stream worker for the app's lifespan, or None when zenoh is disabled in the settings.

    With a ``registry``, the worker's counters are on it (``react_stream_*``) while the worker runs.
    """
    if not settings.enabled:
        logger.info("zenoh ingestion disabled")
        yield None
        return
    with StreamWorker(ingestor, db, settings, auth=auth) as worker:
        collector = StreamCollector(worker.stats)
        if registry is not None:
            registry.register(collector)
        try:
            yield worker
        finally:
            if registry is not None:
                registry.unregister(collector)

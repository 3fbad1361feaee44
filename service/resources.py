"""The service's long-lived resources, built once in the app's lifespan and kept on ``app.state``."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Concatenate, ParamSpec, TypeVar

from sqlalchemy import Engine
from sqlalchemy.exc import DBAPIError
from sqlalchemy.ext.asyncio import AsyncEngine, AsyncSession, async_sessionmaker
from sqlalchemy.orm import Session, sessionmaker
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]  # ships no type hints

from graph_store import database
from graph_store.embedded import EmbeddedPostgres
from service.ingest import Ingestor
from service.retention import RetentionWorker
from service.settings import Settings
from service.training import TrainingJobs
from service.upload import UploadReader
from service.views import ViewEmbedder

logger = logging.getLogger(__name__)

P = ParamSpec("P")
T = TypeVar("T")


@dataclass
class Resources:
    """Database engine and sessions, the embedded server when the service runs one, the ingestion pipeline."""

    engine: Engine
    sessions: sessionmaker[Session]
    embedded: EmbeddedPostgres | None
    ingestor: Ingestor
    training: TrainingJobs
    embedder: ViewEmbedder
    # Statement-at-a-time sessions on the event loop for the hot read-only route ("where is"): no worker
    # thread, no BEGIN / COMMIT round trips. Their own small pool; nothing connects until the first request.
    read_engine: AsyncEngine
    reads: async_sessionmaker[AsyncSession]
    # Uploads are unpacked and read in a process of their own (started at start-up, or on the first upload).
    uploads: UploadReader
    # Applies maps' retention after their sessions are applied (setting ``retention_after_apply``), or None.
    retention: RetentionWorker | None = None
    _watching: threading.Event = field(default_factory=threading.Event, repr=False)
    _watchdog: threading.Thread | None = field(default=None, repr=False)

    @classmethod
    def open(cls, settings: Settings) -> Resources:
        """Connect to the configured database (starting the embedded one if none is) and migrate it."""
        # One BLAS thread for NumPy, i.e. the matcher, for the whole process (the limit is process-wide, so it is
        # set once here rather than around each match). On 2 cores shared with the HTTP workers, torch (its own
        # OpenMP pool, not affected) and PostgreSQL, OpenBLAS's second thread only spins against them: a full
        # re-run is slower with two threads than with one (benchmarks/online_latency.py prints both).
        threadpool_limits(limits=1, user_api="blas")
        embedded = None
        url = settings.database.url
        if url is None:
            embedded = EmbeddedPostgres(settings.state_dir.resolve()).start()
            url = embedded.url
        try:
            database.upgrade(url)
            engine = database.make_engine(url, pool_size=settings.database.pool_size)
            read_engine = database.make_async_read_engine(url, pool_size=settings.database.read_pool_size)
        except Exception:
            if embedded is not None:
                embedded.stop()
            raise
        sessions = database.make_sessionmaker(engine)
        embedder = ViewEmbedder(settings.embedding_model, num_threads=settings.torch_threads)
        if settings.preload_model:
            embedder.preload()
        ingestor = Ingestor(
            sessions,
            embedder,
            default_visual_threshold=settings.default_visual_threshold,
            matching=settings.matching.parameters(),
            min_move_distance=settings.zenoh.min_move_distance,
            default_retention_sessions=settings.default_retention_sessions,
        )
        training = TrainingJobs(sessions, embedder, settings.state_dir.resolve() / "models")
        resources = cls(
            engine=engine,
            sessions=sessions,
            embedded=embedded,
            ingestor=ingestor,
            training=training,
            embedder=embedder,
            read_engine=read_engine,
            reads=database.make_async_read_sessionmaker(read_engine),
            uploads=UploadReader(),
        )
        if settings.retention_after_apply:
            resources.retention = RetentionWorker(sessions, ingestor.events)
        if settings.start_upload_reader:
            resources.uploads.start()  # its imports take seconds: not in the first upload's time
        if embedded is not None and settings.database.embedded_watchdog_s > 0:
            resources._watch(embedded, settings.database.embedded_watchdog_s)
        return resources

    def _watch(self, embedded: EmbeddedPostgres, interval_s: float) -> None:
        """Start the thread that starts the embedded server again when it dies under the service.

        Until it is back, requests get 503 (service/problems.py); the pools' pre-ping replaces dead connections.
        """

        def watch() -> None:
            while not self._watching.wait(interval_s):
                try:
                    embedded.ensure_running()
                except Exception:
                    logger.exception(
                        "starting the embedded PostgreSQL again failed; trying again in %.0f s", interval_s
                    )

        self._watchdog = threading.Thread(target=watch, name="postgres-watchdog", daemon=True)
        self._watchdog.start()

    async def read(self, query: Callable[Concatenate[Session, P], T], *args: P.args, **kwargs: P.kwargs) -> T:
        """``query(session, ...)``, a read-only repository function, run on the event loop through ``reads``.

        Tried twice when the first try finds its connection dropped (the database restarted since it was
        opened): a read is safe to repeat, and the retry gets a fresh connection.
        """
        try:
            async with self.reads() as db:
                return await db.run_sync(query, *args, **kwargs)
        except DBAPIError as exc:
            if not exc.connection_invalidated:
                raise
        async with self.reads() as db:
            return await db.run_sync(query, *args, **kwargs)

    async def aclose(self) -> None:
        """``close``, after the event-loop pool has closed its connections (it must, on its own loop)."""
        await self.read_engine.dispose()
        self.close()

    def close(self) -> None:
        """Stop the upload reader, release connections, then stop the embedded server (a clean shutdown)."""
        self.uploads.close()
        if self.retention is not None:
            self.retention.close()
        self._watching.set()
        if self._watchdog is not None:
            self._watchdog.join()
        self.embedder.join()
        self.engine.dispose()
        if self.embedded is not None:
            self.embedded.stop()

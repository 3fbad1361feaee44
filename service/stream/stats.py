"""What the zenoh worker has seen: counters, and their Prometheus view (``react_stream_*``)."""

from __future__ import annotations

import collections
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from prometheus_client.core import CounterMetricFamily, Metric
from prometheus_client.registry import Collector


@dataclass
class StreamStats:
    """What the worker has seen since it started; read with :meth:`snapshot` (thread-safe)."""

    received: collections.Counter[str] = field(default_factory=collections.Counter)
    refused: collections.Counter[str] = field(default_factory=collections.Counter)
    duplicates: int = 0
    frames_stored: int = 0
    snapshots_stored: int = 0
    provisional_runs: int = 0
    sessions_applied: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, name: str, count: int = 1) -> None:
        """Increase a plain counter."""
        with self._lock:
            setattr(self, name, getattr(self, name) + count)

    def count(self, counter: str, key: str) -> None:
        """Increase ``received[key]`` or ``refused[key]``."""
        with self._lock:
            getattr(self, counter)[str(key)] += 1

    def snapshot(self) -> dict[str, Any]:
        """A consistent copy of every counter."""
        with self._lock:
            return {
                "received": dict(self.received),
                "refused": dict(self.refused),
                "duplicates": self.duplicates,
                "frames_stored": self.frames_stored,
                "snapshots_stored": self.snapshots_stored,
                "provisional_runs": self.provisional_runs,
                "sessions_applied": self.sessions_applied,
            }


class StreamCollector(Collector):
    """Prometheus view of a worker's :class:`StreamStats`, read at each scrape (``react_stream_*``)."""

    def __init__(self, stats: StreamStats) -> None:
        self._stats = stats

    def collect(self) -> Iterator[Metric]:
        """One counter family per statistic; received by session part or query, refused by error code."""
        snapshot = self._stats.snapshot()
        received = CounterMetricFamily(
            "react_stream_messages_received", "zenoh messages received, by key part", labels=["part"]
        )
        for part, count in sorted(snapshot["received"].items()):
            received.add_metric([part], count)
        yield received
        refused = CounterMetricFamily(
            "react_stream_messages_refused", "zenoh messages refused, by error code", labels=["code"]
        )
        for code, count in sorted(snapshot["refused"].items()):
            refused.add_metric([code], count)
        yield refused
        for name, help_text in (
            ("duplicates", "repeated or stale zenoh messages ignored"),
            ("frames_stored", "frames stored from zenoh"),
            ("snapshots_stored", "object-layer snapshots stored from zenoh"),
            ("provisional_runs", "provisional change sets computed and published"),
            ("sessions_applied", "sessions applied at the end of a zenoh stream"),
        ):
            yield CounterMetricFamily(f"react_stream_{name}", help_text, value=snapshot[name])

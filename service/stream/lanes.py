"""Lanes: per-robot FIFO queues of admitted zenoh messages, bounded by count and bytes, drained by a thread pool.

The stream worker's intake is split in two (:mod:`service.stream.intake`): one *gate* thread that only checks what is
cheap to check (the key, the sender's token, the sizes) and a few threads that do the expensive part (decode,
store). The gate puts each admitted message in its robot's lane. A lane is handled by one thread at a time, in
arrival order, so a robot's frames stay ahead of the snapshot that references them; the lanes take turns (a lane
goes to the back of the line after each message), so a robot that floods, or whose messages are slow to store,
holds up one thread and its own lane, never the other robots.

A lane holds at most ``max_messages`` messages and ``max_bytes`` bytes (one message always fits in an empty
lane, however large); all lanes together at most ``total_bytes``. :meth:`Lanes.offer` refuses what does not
fit instead of blocking: the gate must never wait on one robot.
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass, field
from typing import Generic, TypeVar

T = TypeVar("T")
L = TypeVar("L")


@dataclass
class _Lane(Generic[T]):
    items: collections.deque[tuple[T, int]] = field(default_factory=collections.deque)
    bytes: int = 0
    busy: bool = False


class Lanes(Generic[L, T]):
    """FIFO lanes keyed by ``L`` (a robot) of items ``T`` with a size each; thread-safe."""

    def __init__(self, *, max_messages: int, max_bytes: int, total_bytes: int) -> None:
        self._max_messages = max_messages
        self._max_bytes = max_bytes
        self._total_bytes = total_bytes
        self._lanes: dict[L, _Lane[T]] = {}
        self._ready: collections.deque[L] = collections.deque()
        self._bytes = 0
        self._closed = False
        self._changed = threading.Condition()

    def offer(self, lane: L, item: T, size: int) -> str | None:
        """Queue ``item`` on ``lane``; None when queued, else why it does not fit (nothing is queued then)."""
        with self._changed:
            if self._closed:
                return "the service is stopping"
            found = self._lanes.setdefault(lane, _Lane())
            if len(found.items) >= self._max_messages:
                return f"{len(found.items)} messages of this robot wait to be stored (at most {self._max_messages})"
            if found.items and found.bytes + size > self._max_bytes:
                return (
                    f"{found.bytes} bytes of this robot are waiting to be stored; {size} more exceed {self._max_bytes}"
                )
            if self._bytes and self._bytes + size > self._total_bytes:
                return f"{self._bytes} bytes are waiting to be stored; {size} more exceed {self._total_bytes}"
            found.items.append((item, size))
            found.bytes += size
            self._bytes += size
            if not found.busy and len(found.items) == 1:
                self._ready.append(lane)
                self._changed.notify()
            return None

    def take(self) -> tuple[L, T, int] | None:
        """The next item of the next lane whose turn it is; blocks; None once closed and nothing is ready.

        The lane is the caller's until it calls :meth:`done`: nobody else takes from it meanwhile.
        """
        with self._changed:
            while not self._ready:
                if self._closed:
                    return None
                self._changed.wait()
            lane = self._ready.popleft()
            found = self._lanes[lane]
            found.busy = True
            item, size = found.items.popleft()
            return lane, item, size

    def done(self, lane: L, size: int) -> None:
        """The item taken from ``lane`` (of ``size`` bytes) is handled: release its bytes, give the lane its turn."""
        with self._changed:
            found = self._lanes[lane]
            found.busy = False
            found.bytes -= size
            self._bytes -= size
            if found.items:
                self._ready.append(lane)
                self._changed.notify()
            else:
                del self._lanes[lane]  # an idle robot costs nothing

    def close(self) -> None:
        """Refuse new items; :meth:`take` hands out what is queued, then returns None."""
        with self._changed:
            self._closed = True
            self._changed.notify_all()

    def queued(self) -> tuple[int, int]:
        """``(messages, bytes)`` waiting in every lane."""
        with self._changed:
            return sum(len(lane.items) for lane in self._lanes.values()), self._bytes

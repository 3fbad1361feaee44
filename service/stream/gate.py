"""What waits for the intake's gate: two rooms, one that only vouched senders may use.

Anyone on the zenoh network may put on a robot's keys with a token made up, and every such put waits for the
gate's check like the robot's own. In one shared queue an unpaced flood fills it, and the robot's own puts are
dropped as ``overloaded`` (its end answers ``incomplete`` until it resends). So a put whose sender has already
passed the writer check of its session (:meth:`service.stream.sessions.SessionBoard.vouched`) waits in a room
of its own, which the others cannot take; everything else (first puts of a session, strangers, auth off) waits
in the general room. Each room is bounded by count and bytes (one put always fits in an empty room, however
large), so the gate holds at most the sum of both.

Order: the gate handles one put at a time, taking from the rooms in turn. A sender's put goes to the vouched room
only while none of that sender's puts of the same session still waits in the general room (the robot's frames
that arrived before its open passed the gate, say), so one sender's puts on one session are checked in the order
they arrived.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

T = TypeVar("T")
K = TypeVar("K", bound=Hashable)


@dataclass
class _Room(Generic[K, T]):
    name: str
    max_messages: int
    max_bytes: int
    items: collections.deque[tuple[K, T, int]] = field(default_factory=collections.deque)
    bytes: int = 0

    def refusal(self, size: int) -> str | None:
        if len(self.items) >= self.max_messages:
            return f"{len(self.items)} puts wait for the gate in the {self.name} room (at most {self.max_messages})"
        if self.items and self.bytes + size > self.max_bytes:
            return f"{self.bytes} bytes wait for the gate in the {self.name} room; {size} more exceed {self.max_bytes}"
        return None


class GateQueue(Generic[K, T]):
    """Puts waiting for the gate, keyed by ``K`` (a session and its sender), in a general and a vouched room."""

    def __init__(self, *, max_messages: int, max_bytes: int, vouched_messages: int, vouched_bytes: int) -> None:
        self._general: _Room[K, T] = _Room("general", max_messages, max_bytes)
        self._vouched: _Room[K, T] = _Room("vouched", vouched_messages, vouched_bytes)
        #: Puts of each key waiting in the general room (their later puts must not overtake them).
        self._in_general: collections.Counter[K] = collections.Counter()
        self._vouched_turn = False
        self._closed = False
        self._changed = threading.Condition()

    def offer(self, key: K, item: T, size: int, *, vouched: bool) -> str | None:
        """Queue ``item``; None when queued, else why it does not fit (nothing is queued then). Never blocks.

        ``vouched``: its sender passed the writer check of its session, so it may wait in the vouched room.
        """
        with self._changed:
            if self._closed:
                return "the service is stopping"
            room = self._vouched if vouched and not self._in_general[key] else self._general
            refusal = room.refusal(size)
            if refusal is not None:
                return refusal
            room.items.append((key, item, size))
            room.bytes += size
            if room is self._general:
                self._in_general[key] += 1
            self._changed.notify()
            return None

    def take(self) -> tuple[T, int, bool] | None:
        """The next put, the rooms in turn: ``(item, size, from_vouched_room)``; blocks; None once closed and empty.

        Its bytes stay counted until :meth:`done`.
        """
        with self._changed:
            while not self._general.items and not self._vouched.items:
                if self._closed:
                    return None
                self._changed.wait()
            from_vouched = bool(self._vouched.items) and (self._vouched_turn or not self._general.items)
            self._vouched_turn = not from_vouched
            room = self._vouched if from_vouched else self._general
            key, item, size = room.items.popleft()
            if not from_vouched:
                self._in_general[key] -= 1
                if self._in_general[key] <= 0:
                    del self._in_general[key]
            return item, size, from_vouched

    def done(self, size: int, *, from_vouched: bool) -> None:
        """The put taken (of ``size`` bytes) is checked: release its bytes."""
        with self._changed:
            (self._vouched if from_vouched else self._general).bytes -= size

    def close(self) -> None:
        """Refuse new puts; :meth:`take` hands out what is queued, then returns None."""
        with self._changed:
            self._closed = True
            self._changed.notify_all()

    def queued(self) -> dict[str, tuple[int, int]]:
        """``{"general": (messages, bytes), "vouched": (messages, bytes)}`` waiting (or being checked)."""
        with self._changed:
            return {room.name: (len(room.items), room.bytes) for room in (self._general, self._vouched)}

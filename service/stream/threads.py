"""zenoh's receive threads at a lower CPU priority than the rest of the service (Linux; off by default).

zenoh reads and reassembles what peers send on its own Rust threads (named ``rx-N``, started with the first
link). A peer may send large messages that are refused only once they have arrived: 30 snapshots of 100 MB, a
legitimate size, cost those threads seconds of CPU, which on two busy cores competes with the HTTP event loop
(``benchmarks/abuse.py``, the ``zenoh-30x100MB-*`` rows). With a higher nice value the scheduler would give the
event loop the CPU first while both want it. ``REACT_ZENOH__RECEIVE_NICE`` (default 0: off) sets it, so that it
can be measured: on the shared development machine, at load 13-15 and at load 1-3, it made no difference the
benchmark could see (README, the abuse table), so it is not on by default.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

logger = logging.getLogger(__name__)

#: The prefix of the names of zenoh's receive threads (its "rx" runtime: ``rx-0``, ``rx-1``, ...).
RECEIVE_THREAD_PREFIX = "rx-"
_TASKS = Path("/proc/self/task")
_MAX_NICE = 19


def receive_threads() -> list[int]:
    """The thread ids of zenoh's receive threads in this process (none where /proc does not list threads)."""
    found = []
    try:
        tasks = list(_TASKS.iterdir())
    except OSError:
        return []
    for task in tasks:
        try:
            name = (task / "comm").read_text().strip()
        except OSError:
            continue  # the thread ended meanwhile
        if name.startswith(RECEIVE_THREAD_PREFIX):
            found.append(int(task.name))
    return found


def lower_receive_priority(increment: int) -> list[int]:
    """Set zenoh's receive threads ``increment`` nice levels below the process (at most 19); those it changed.

    Idempotent: the threads are shared by every zenoh session of the process, and a worker started again (or a
    second one) must not push them further down. Never fails: a platform without per-thread priorities leaves
    them as they are (logged).
    """
    if increment <= 0:
        return []
    target = min(os.getpriority(os.PRIO_PROCESS, os.getpid()) + increment, _MAX_NICE)
    changed = []
    for tid in receive_threads():
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) >= target:
                continue
            os.setpriority(os.PRIO_PROCESS, tid, target)
        except OSError as exc:
            logger.info("zenoh receive thread %s keeps its priority: %s", tid, exc)
            continue
        changed.append(tid)
    if changed:
        logger.info("zenoh receive threads %s: nice +%d", changed, increment)
    return changed

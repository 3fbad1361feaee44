"""zenoh's receive threads: found by name once a link exists, and lowered in priority once, however often asked."""

from __future__ import annotations

import os

import zenoh

from react_sg_client import wire
from service.stream.threads import lower_receive_priority, receive_threads
from tests.stream.conftest import BLOCK, free_port, wait_for


def test_lower_receive_priority_after_a_put_lowers_rx_threads_once() -> None:
    """With a link up, zenoh's rx threads exist and end one nice level below the process; asking again changes none."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    received: list[bytes] = []
    with (
        zenoh.open(wire.zenoh_config(listen=[endpoint])) as listener,
        zenoh.open(wire.zenoh_config(connect=[endpoint])) as sender,
    ):
        listener.declare_subscriber("threads-test/**", lambda sample: received.append(sample.payload.to_bytes()))
        # Put again until one arrives: puts made before the subscription reaches the sender are not delivered.
        wait_for(lambda: (sender.put("threads-test/x", b"ping", congestion_control=BLOCK), received)[1] or None)
        threads = receive_threads()
        assert threads, "no zenoh rx thread found although a sample was received"
        target = min(os.getpriority(os.PRIO_PROCESS, os.getpid()) + 1, 19)
        lower_receive_priority(1)
        assert all(os.getpriority(os.PRIO_PROCESS, tid) >= target for tid in threads)
        assert lower_receive_priority(1) == []  # idempotent: the threads are shared by every session
        assert lower_receive_priority(0) == []

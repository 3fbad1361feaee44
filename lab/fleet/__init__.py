"""The fleet harness: a real ``react-sg serve`` process, robots streaming into it, planners asking it.

Shared by the tests (``tests/concurrency``, ``tests/reliability``) and the benchmarks (``benchmarks/reliability.py``),
so that a benchmark never imports ``tests``: :mod:`lab.fleet.service_process` (the service as a process, with its
embedded Postgres, for fault injection), :mod:`lab.fleet.scenario` (overlapping image-less robot sessions, a
sequential replay, a fingerprint of a map's state), :mod:`lab.fleet.load` (robots streaming over zenoh while
planners ask "where is") and :mod:`lab.fleet.sessions` (tiny hand-built sessions and their upload tarballs).

May import ``react_sg_client``, ``graph_store`` and ``service`` (the replay runs the service's ingestion); the
service never imports it.
"""

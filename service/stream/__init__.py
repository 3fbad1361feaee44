"""The zenoh adapter: robots stream sessions in; change sets, events and where-is answers go out.

Owns the zenoh side of the service and nothing else: keys and wire messages in, the application layer's use
cases called (:mod:`service.ingest`, :mod:`service.where`, :mod:`service.change_sets`, :mod:`service.events`),
wire messages out. One module per job, each readable on its own:

- :mod:`~service.stream.intake` — the gate (cheap checks of every put) and the lanes that store what it admits;
- :mod:`~service.stream.provisional` — provisional change sets while a session is open;
- :mod:`~service.stream.end` — a session's end: apply it, answer with the final change set;
- :mod:`~service.stream.where` — planners' queries: where is X, find, a session's change set;
- :mod:`~service.stream.events` — map events published as the application layer makes them;
- :mod:`~service.stream.stats` — counters and their Prometheus view;
- :mod:`~service.stream.sessions`, :mod:`~service.stream.context`, :mod:`~service.stream.lanes`,
  :mod:`~service.stream.auth` — what the jobs share: the session board, publishing and refusing, the robots'
  queues, the sender checks;
- :mod:`~service.stream.worker` — the lifecycle: the zenoh session and the threads.

A bad message is logged, counted, kept as a warning of its session (returned with the final change set) and
answered: an error reply to a query, an :class:`~react_sg_client.wire.ErrorReply` on the session's change-set key
for a put. No message stops a worker. With auth on, every message's token is checked before anything of it is
decoded, stored or looked up; a refused message changes nothing and is not published on a robot's keys (its
sender may not be that robot). An unexpected failure is answered ``internal`` with an incident id only.

May import: zenoh, the wire (:mod:`react_sg_client.wire`), :mod:`graph_store` for the session lookups of the
intake and the queries, and the application layer and settings of :mod:`service`; never :mod:`service.api`,
FastAPI or the lab.
"""

from service.stream.intake import snapshot_records
from service.stream.stats import StreamCollector, StreamStats
from service.stream.worker import StreamWorker, open_worker

__all__ = ["StreamCollector", "StreamStats", "StreamWorker", "open_worker", "snapshot_records"]

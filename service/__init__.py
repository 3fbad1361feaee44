"""The composition root: an application layer of use cases that knows no transport, and thin adapters around it.

The application layer (no FastAPI, no zenoh):

- :mod:`service.ingest` — the session use cases: store a session's parts, embed, the provisional change set,
  apply (:class:`~service.ingest.Ingestor`); :mod:`service.matching` runs the matcher on a stored session and
  applies its result under the map's lock; :mod:`service.convert` turns sessions and stored rows into records
  and matcher values; :mod:`service.views` embeds views;
- :mod:`service.change_sets` — the change-set read model (stored, provisional, just applied);
- :mod:`service.where` — where is X and find, the object read model;
- :mod:`service.events` — map events (moved, returned, absent, new), made once per applied session, and the hub
  that hands them to whoever follows a map (:meth:`~service.events.MapEventHub.follow` for an HTTP stream);
- :mod:`service.training`, :mod:`service.export`, :mod:`service.upload` — a map's own model, graph export,
  reading uploaded archives.

The adapters decode, call a use case and encode: :mod:`service.api` (FastAPI routers, with :mod:`service.app`,
:mod:`service.auth`, :mod:`service.guard`, :mod:`service.problems`, :mod:`service.boundary` and
:mod:`service.metrics`), :mod:`service.stream` (zenoh), :mod:`service.cli` (``react-sg``) and
:mod:`service.viewer` (the web viewer's static files). :mod:`service.settings` and :mod:`service.resources`
build what they share.

May import :mod:`matcher`, :mod:`graph_store` and :mod:`react_sg_client`; the application layer never imports
an adapter, and nothing here imports the lab (``react-sg simulate``, ``evaluate`` and ``train`` load it lazily).
"""

__version__ = "0.1.0"

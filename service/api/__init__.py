"""The HTTP adapter: FastAPI routes, one module per resource, each one ``APIRouter``.

Routes validate their input, call the application layer (:mod:`service.ingest`, :mod:`service.where`,
:mod:`service.change_sets`, ...) or a read-only repository function, and answer :mod:`react_sg_client.schemas`
models. May import FastAPI, :mod:`graph_store` and the rest of :mod:`service`; never :mod:`service.stream`.
"""

"""Persistence of maps, sessions and their scene graphs in Postgres + pgvector: every line of SQL lives here.

Owns the models, the repository functions (get/find/list/add/set naming, frozen records in and out), the pgvector
indexes, API keys and the embedded PostgreSQL. It may import ``matcher`` (its value types) and
``react_sg_client.session``; never ``service`` or ``lab``.
"""

"""Alembic revisions of the graph_store schema (0001 creates the vector extension and every table)."""

"""Persistence of maps, sessions and their scene graphs in Postgres + pgvector: every line of SQL lives here."""

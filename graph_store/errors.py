"""Errors raised by the graph store; the service maps them to problem details."""


class StoreError(Exception):
    """Base class of every graph-store error."""


class NotFoundError(StoreError):
    """A map, session, object or other row that was asked for does not exist."""


class ConflictError(StoreError):
    """The request contradicts stored state (a duplicate name, a session already applied)."""


class GoneError(StoreError):
    """A row that exists but whose data retention dropped (a frame's image once its map's policy passed it)."""


class InvalidDataError(StoreError, ValueError):
    """Data that cannot be stored as given (wrong embedding dimension, unknown reference)."""


class DatabaseStartError(StoreError):
    """The embedded PostgreSQL server could not be started."""

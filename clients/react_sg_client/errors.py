"""Errors the clients raise on input they cannot trust; each names the offending file, field and value."""


class ClientError(Exception):
    """Base class of every error raised by ``react_sg_client``."""


class InvalidSessionError(ClientError, ValueError):
    """Session data is malformed: a missing or mistyped field, a bad shape, a dangling reference.

    The message starts with where the problem is (file and field path, e.g.
    ``dump/backend/dsg.json: nodes[3].attributes.position``) and says what was expected and what was found.
    """


class UnsafePathError(InvalidSessionError):
    """A path inside a dump is absolute or leaves the dump directory (``..``, a symlink pointing outside)."""


class DumpTooLargeError(InvalidSessionError):
    """A dump asks for more than a reader's limit allows (pixels to decode, objects); ``limit`` names which."""

    def __init__(self, message: str, *, limit: str) -> None:
        super().__init__(message)
        self.limit = limit


class SceneSpecError(ClientError, ValueError):
    """A simulated scene name or generated-scene spec is unknown or malformed."""


class MissingExtraError(ClientError, ImportError):
    """An optional dependency is not installed; the message names the extra that brings it."""

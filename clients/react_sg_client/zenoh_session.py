"""A client that owns one zenoh session for the life of a ``with`` block (the robot publisher, the planner)."""

from __future__ import annotations

import contextlib
from types import TracebackType
from typing import TYPE_CHECKING, Self

from react_sg_client.extras import require_zenoh

if TYPE_CHECKING:
    import zenoh


class ZenohSessionOwner:
    """Opens its zenoh session on ``__enter__`` and closes it on ``__exit__``."""

    def __init__(self, config: zenoh.Config) -> None:
        self._config = config
        self._stack: contextlib.ExitStack | None = None
        self._session: zenoh.Session | None = None

    def __enter__(self) -> Self:
        require_zenoh()
        import zenoh

        stack = contextlib.ExitStack()
        self._session = stack.enter_context(zenoh.open(self._config))
        self._stack = stack
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        if self._stack is not None:
            self._stack.close()
        self._stack, self._session = None, None

    @property
    def session(self) -> zenoh.Session:
        """The open zenoh session (only inside the with-block)."""
        if self._session is None:
            raise RuntimeError(f"{type(self).__name__} is used outside its with-block")
        return self._session

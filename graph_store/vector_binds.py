"""Vectors sent to PostgreSQL in pgvector's binary form, for the statements that write many of them.

pgvector's SQLAlchemy types bind a vector as text: 1,280 numbers formatted one by one in Python, then parsed
again by the server, where the binary form (int16 dimension, int16 unused, then big-endian float32 for
``vector`` or float16 for ``halfvec``) takes NumPy one copy and the server its ``*_recv`` function. Writing a
session's view embeddings spent more in that formatting than in the rest of the statement (the README's Scale
table has the profile). The values stored are the same bit for bit: a ``halfvec`` gets the float16 rounding its
text input would have given (both round to nearest).

The parameter goes untyped (oid 0) in binary: the server takes its type from the column it is assigned to.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from psycopg.adapt import Dumper
from psycopg.pq import Format
from sqlalchemy.orm import Session
from sqlalchemy.types import UserDefinedType


@dataclass(frozen=True, eq=False)
class BinaryVector:
    """A (d,) vector to be written in binary; ``half``: to a ``halfvec`` column, else to a ``vector`` one."""

    values: np.ndarray[Any, Any]
    half: bool


class _BinaryVectorDumper(Dumper):
    format = Format.BINARY

    def dump(self, obj: BinaryVector) -> bytes:
        values = np.asarray(obj.values).reshape(-1)
        header = int(values.shape[0]).to_bytes(2, "big") + b"\0\0"
        return header + values.astype(">f2" if obj.half else ">f4").tobytes()


class BinaryVectorType(UserDefinedType[BinaryVector]):
    """The type of a bind parameter that carries a :class:`BinaryVector` to the driver as it is."""

    cache_ok = True

    def get_col_spec(self, **kw: Any) -> str:
        return "vector"

    def bind_processor(self, dialect: Any) -> None:
        return None  # the driver's dumper (registered by use_binary_vectors) writes it


def use_binary_vectors(session: Session) -> None:
    """Let the session's connection send :class:`BinaryVector` parameters (idempotent; call before the statement)."""
    driver = session.connection().connection.driver_connection
    if driver is None:
        raise RuntimeError("the session's connection has no driver connection to register a dumper on")
    driver.adapters.register_dumper(BinaryVector, _BinaryVectorDumper)

"""What every store of ours can hold: text without NUL characters, JSON with finite numbers and string keys.

PostgreSQL refuses NUL in ``text`` and ``jsonb`` and NaN / infinities in ``jsonb`` and ``vector``; Python's
``json`` module reads ``NaN`` and unbounded integers. Every boundary that accepts untrusted data (the dump
reader, the Spark-DSG importer, the wire schema, the HTTP schemas) runs these checks, so such values are refused
with the offending field named instead of failing later inside a database write.
"""

from __future__ import annotations

import math
import re
from typing import Any

from react_sg_client.errors import InvalidSessionError

#: Longest name (map, robot, session id, semantic label, attribute key) any store column holds.
MAX_NAME_LENGTH = 200
#: Deepest nesting of a JSON attribute value.
MAX_JSON_DEPTH = 64
#: A map name is a URL path segment and a zenoh key chunk: ASCII letters, digits, '_', '.' and '-' only, so no
#: whitespace, control, bidi-override or key-expression characters, and never '.' or '..' (which URLs resolve).
MAP_NAME = re.compile(rf"[A-Za-z0-9_.\-]{{1,{MAX_NAME_LENGTH}}}")


def finite_number(value: object) -> bool:
    """Whether ``value`` is an int or float (not a bool) that is finite as a float64."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an int beyond float64
        return False


def storable_text(value: object, where: str, *, max_length: int | None = MAX_NAME_LENGTH) -> str:
    """``value`` if it is a string without NUL characters (and at most ``max_length`` long); raises otherwise.

    ``where`` (e.g. ``session.robot``) starts the error message; empty when the caller already names the field.
    """
    where = f"{where}: " if where else ""
    if not isinstance(value, str):
        raise InvalidSessionError(f"{where}expected a string, got {value!r}"[:300])
    if "\x00" in value:
        raise InvalidSessionError(f"{where}text may not contain NUL characters, got {value!r}"[:300])
    if max_length is not None and len(value) > max_length:
        raise InvalidSessionError(f"{where}at most {max_length} characters, got {len(value)}")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as exc:  # a lone surrogate from a "\ud800" JSON escape
        raise InvalidSessionError(f"{where}not valid Unicode text ({exc.reason})") from None
    return value


def map_name(value: object, where: str = "map name") -> str:
    """``value`` if it is a valid map name (see :data:`MAP_NAME`); raises :class:`InvalidSessionError` otherwise.

    The one rule for every way a map comes to be: ``POST /maps``, an upload, a stream.
    """
    text = storable_text(value, where)
    if MAP_NAME.fullmatch(text) is None or text in (".", ".."):
        raise InvalidSessionError(
            f"{where}: {text!r} is not a valid map name: 1 to {MAX_NAME_LENGTH} of A-Z, a-z, 0-9, '_', '.', '-', "
            "and not '.' or '..'"
        )
    return text


def storable_json(value: Any, where: str, *, depth: int = 0, others: bool = False) -> Any:
    """``value`` if it is JSON that PostgreSQL stores as written: finite numbers, string keys, no NUL text.

    ``where`` names the value in error messages (nested values get ``where.key`` and ``where[i]``). With
    ``others`` values of other types (a UUID given to a pydantic model in Python) pass unchecked.
    """
    at = f"{where}: " if where else ""
    if depth > MAX_JSON_DEPTH:
        raise InvalidSessionError(f"{at}nested deeper than {MAX_JSON_DEPTH} levels")
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, int | float):
        if not finite_number(value):
            raise InvalidSessionError(f"{at}expected a finite number, got {value!r}"[:300])
        return value
    if isinstance(value, str):
        return storable_text(value, where, max_length=None)
    if isinstance(value, list | tuple):
        for index, item in enumerate(value):
            storable_json(item, f"{where}[{index}]", depth=depth + 1, others=others)
        return value
    if isinstance(value, dict):
        for key, item in value.items():
            if others and not isinstance(key, str):
                continue
            storable_text(key, f"{where} key" if where else "key", max_length=None)
            storable_json(item, f"{where}.{key}" if where else str(key), depth=depth + 1, others=others)
        return value
    if others:
        return value
    raise InvalidSessionError(f"{at}{type(value).__name__} is not a JSON value")

"""The optional dependencies, imported only when a caller needs them, with a one-line error naming the extra.

An HTTP-only planner installs ``react-sg-client`` without extras, so nothing outside the functions below may
import ``zenoh`` or ``spark_dsg`` at module level (``tests/clients/test_distribution.py`` checks it).
"""

from __future__ import annotations

import importlib
from typing import Any

from react_sg_client.errors import MissingExtraError

#: Importable module → the distribution and the extra of react-sg-client that brings it.
EXTRAS = {"zenoh": ("eclipse-zenoh", "zenoh"), "spark_dsg": ("spark-dsg", "spark-dsg")}


def require(module: str, what: str) -> None:
    """Make sure the optional ``module`` imports; else raise :class:`MissingExtraError` naming the extra.

    Callers then import it themselves, inside the function that needs it, so that mypy sees its real types.
    """
    distribution, extra = EXTRAS[module]
    try:
        importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{what} needs {distribution}, which is not installed: pip install 'react-sg-client[{extra}]'"
        ) from exc


def require_zenoh(what: str = "the zenoh transport") -> None:
    """Make sure ``zenoh`` imports (extra ``[zenoh]``)."""
    require("zenoh", what)


def import_spark_dsg(what: str = "reading and writing Spark-DSG graphs") -> Any:
    """The ``spark_dsg`` module (extra ``[spark-dsg]``); untyped, as the library ships no type stubs."""
    require("spark_dsg", what)
    return importlib.import_module("spark_dsg")

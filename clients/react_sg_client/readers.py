"""One way in for every session format on disk: detect what a path holds, then read it as a session.

========================  ==================================================================
path                      read as
========================  ==================================================================
folder with session.json  this project's dump (:func:`react_sg_client.dump.read_dump`)
folder with backend/      a REACT reference folder (:func:`react_sg_client.react_folder.read_react_folder`)
dsg*.json + instance_views
``*.json`` file           a Spark-DSG graph, e.g. Hydra's ``dsg.json`` (positions and classes only)
``*.sparkdsg`` file       a binary Spark-DSG graph
folder of such folders    each session folder inside, in name order (:func:`expand_session_paths`)
========================  ==================================================================

Map, robot, session id and start time come from the arguments when given, else from the data (a dump's
``session.json``), else from defaults: the session id is the folder's name or the file's stem, the map is the
parent folder's name, the robot ``hydra``, the start time the graph file's modification time. Every error is
an :class:`react_sg_client.errors.InvalidSessionError` whose one-line message names the path.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from enum import Enum
from pathlib import Path
from typing import Any

from react_sg_client.dump import SESSION_FILE, read_dump
from react_sg_client.errors import InvalidSessionError
from react_sg_client.react_folder import DEFAULT_ROBOT, GRAPH_FILES, is_react_folder, read_react_folder
from react_sg_client.session import SessionData
from react_sg_client.spark_dsg import read_spark_dsg


class SessionFormat(Enum):
    """The formats :func:`read_session` reads."""

    DUMP = "session dump"
    REACT_FOLDER = "REACT folder"
    SPARK_DSG_JSON = "Spark-DSG JSON"
    SPARK_DSG_BINARY = "Spark-DSG binary"


#: File suffixes of Spark-DSG graphs.
SPARK_DSG_SUFFIXES = {".json": SessionFormat.SPARK_DSG_JSON, ".sparkdsg": SessionFormat.SPARK_DSG_BINARY}


@dataclass(frozen=True)
class SessionSource:
    """A path and the format detected there."""

    path: Path
    format: SessionFormat

    @property
    def description(self) -> str:
        """What was detected, for people: ``REACT folder (backend/dsg.json)``."""
        if self.format is SessionFormat.REACT_FOLDER:
            graph = next((rel for rel in GRAPH_FILES if (self.path / rel).is_file()), GRAPH_FILES[0])
            return f"{self.format.value} ({graph})"
        if self.format is SessionFormat.DUMP:
            return f"{self.format.value} ({SESSION_FILE})"
        return f"{self.format.value} graph (positions and classes, no images)"


def _folder_format(directory: Path) -> SessionFormat | None:
    if (directory / SESSION_FILE).is_file():
        return SessionFormat.DUMP
    if is_react_folder(directory):
        return SessionFormat.REACT_FOLDER
    return None


def detect_session(path: str | Path) -> SessionSource:
    """The format of the one session at ``path``; raises naming the path when it holds none."""
    path = Path(path)
    if path.is_dir():
        found = _folder_format(path)
        if found is None:
            raise InvalidSessionError(
                f"{path}: not a session folder (expected {SESSION_FILE}, or {' or '.join(GRAPH_FILES)} with "
                "instance_views/instance_views.json)"
            )
        return SessionSource(path, found)
    if path.is_file():
        found = SPARK_DSG_SUFFIXES.get(path.suffix.lower())
        if found is None:
            raise InvalidSessionError(
                f"{path}: not a session file (expected a Spark-DSG graph, {' or '.join(SPARK_DSG_SUFFIXES)})"
            )
        return SessionSource(path, found)
    raise InvalidSessionError(f"{path}: no such file or directory")


def expand_session_paths(paths: Iterable[str | Path]) -> list[SessionSource]:
    """Every session at ``paths``, in the order given; a folder of session folders gives its sessions in name order.

    Raises on the first path that holds no session (a folder of folders must hold at least one).
    """
    sources: list[SessionSource] = []
    for given in paths:
        path = Path(given)
        if path.is_dir() and _folder_format(path) is None:
            children = sorted((child for child in path.iterdir() if child.is_dir()), key=lambda p: p.name)
            inside = [SessionSource(child, found) for child in children if (found := _folder_format(child))]
            if inside:
                sources.extend(inside)
                continue
        sources.append(detect_session(path))
    return sources


def find_session_root(directory: Path) -> Path:
    """The one session folder at or under ``directory`` (an unpacked upload); raises unless exactly one."""
    if _folder_format(directory) is not None:
        return directory
    markers = [*directory.rglob(SESSION_FILE), *directory.rglob("instance_views.json")]
    roots = sorted({marker.parent if marker.name == SESSION_FILE else marker.parent.parent for marker in markers})
    roots = [root for root in roots if _folder_format(root) is not None]
    if len(roots) != 1:
        raise InvalidSessionError(
            f"expected exactly one session folder ({SESSION_FILE}, or backend/ and instance_views/), found {len(roots)}"
        )
    return roots[0]


def read_session(
    path: str | Path | SessionSource,
    *,
    map_name: str | None = None,
    robot: str | None = None,
    session_id: str | None = None,
    started_at: datetime | None = None,
) -> SessionData:
    """Detect the format at ``path`` and read its session; given names override what the data says."""
    source = path if isinstance(path, SessionSource) else detect_session(path)
    location = source.path.resolve()
    if source.format is SessionFormat.REACT_FOLDER:
        return read_react_folder(location, map_name=map_name, robot=robot, session_id=session_id, started_at=started_at)
    if source.format is SessionFormat.DUMP:
        data = read_dump(location)
    else:
        data = read_spark_dsg(location)
        data = dataclasses.replace(
            data,
            map_name=location.parent.name or location.stem,
            robot=DEFAULT_ROBOT,
            session_id=location.stem,
            started_at=datetime.fromtimestamp(location.stat().st_mtime, tz=UTC),
        )
    named: dict[str, Any] = {"map_name": map_name, "robot": robot, "session_id": session_id, "started_at": started_at}
    given = {key: value for key, value in named.items() if value is not None}
    if not given:
        return data
    try:
        return dataclasses.replace(data, **given)
    except InvalidSessionError as exc:
        raise InvalidSessionError(f"{location}: {exc}") from exc

"""What the user can get wrong in the settings, checked before anything starts (no Postgres, no zenoh, no model).

``react-sg serve`` would otherwise start and migrate the embedded server before uvicorn finds its port taken,
or before zenoh fails on its listen endpoint with some forty lines of ``zenoh.ZError``. Each check raises
:class:`PreflightError` with one line naming the setting, its value and what is wrong; the CLI prints it and
exits with code 2. A port that is free now may still be taken a moment later: the checks catch the common
mistakes (a second service, a stale one, a typo), not every race.
"""

from __future__ import annotations

import errno
import os
import re
import socket
from pathlib import Path

from service.settings import Settings

#: Seconds to wait for a configured database server to answer.
CONNECT_TIMEOUT_S = 5
#: ``tcp/host:port`` and ``udp/host:port`` zenoh endpoints (IPv6 hosts in brackets), config suffixes after ``#``.
_ENDPOINT = re.compile(r"^(?P<protocol>tcp|udp)/(?P<host>\[[^\]]+\]|[^:/#\[\]]+):(?P<port>\d+)(?:#.*)?$")


class PreflightError(ValueError):
    """A setting the service cannot start with; the message is one line."""


def check_state_dir(path: Path) -> None:
    """The state directory exists (or can be made) and is a writable directory."""
    where = f"state dir {str(path)!r} (--state-dir, REACT_STATE_DIR)"
    if path.exists() and not path.is_dir():
        raise PreflightError(f"{where}: is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PreflightError(f"{where}: cannot be created: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise PreflightError(f"{where}: is not writable by this user")


def _bind(host: str, port: int, kind: socket.SocketKind) -> OSError | None:
    """Bind ``host:port`` the way a server would (address reuse on, as uvicorn sets it); the error if it fails."""
    try:
        family, _, _, _, address = socket.getaddrinfo(host, port, type=kind)[0]
    except socket.gaierror as exc:
        return exc
    with socket.socket(family, kind) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(address)
        except OSError as exc:
            return exc
    return None


def _reason(exc: OSError) -> str:
    if isinstance(exc, socket.gaierror):
        return f"unknown host: {exc.strerror}"
    if exc.errno == errno.EADDRINUSE:
        return "already in use (by another service, or an earlier one still running?)"
    return exc.strerror or str(exc)


def check_http_address(host: str, port: int) -> None:
    """Nothing else listens on the HTTP address and this user may bind it."""
    if not 0 < port < 65536:
        raise PreflightError(f"HTTP port {port} (--port, REACT_PORT): expected 1 to 65535")
    failed = _bind(host, port, socket.SOCK_STREAM)
    if failed is not None:
        raise PreflightError(f"HTTP address {host}:{port} (--host/--port, REACT_HOST/REACT_PORT): {_reason(failed)}")


def check_zenoh_listen(endpoints: list[str]) -> None:
    """Each tcp/udp zenoh listen endpoint is free (other protocols are left to zenoh)."""
    for endpoint in endpoints:
        found = _ENDPOINT.match(endpoint)
        if found is None:
            continue
        host, port = found["host"].strip("[]"), int(found["port"])
        kind = socket.SOCK_STREAM if found["protocol"] == "tcp" else socket.SOCK_DGRAM
        failed = _bind(host, port, kind)
        if failed is not None:
            raise PreflightError(f"zenoh listen endpoint {endpoint!r} (REACT_ZENOH__LISTEN): {_reason(failed)}")


def check_files(settings: Settings) -> None:
    """Files the settings name exist."""
    for name, path in (
        ("REACT_ZENOH__CONFIG_FILE", settings.zenoh.config_file),
        ("REACT_ZENOH__CREDENTIALS_FILE", settings.zenoh.credentials_file),
    ):
        if path is not None and not path.is_file():
            raise PreflightError(f"{name} {str(path)!r}: no such file")


def check_database(url: str) -> None:
    """The configured database server answers (within :data:`CONNECT_TIMEOUT_S`); the password is never shown."""
    import psycopg
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        parsed = make_url(url)
    except ArgumentError:
        raise PreflightError(
            "REACT_DATABASE__URL: not a database URL (expected postgresql://user:pw@host/db)"
        ) from None
    shown = parsed.render_as_string(hide_password=True)
    if not parsed.drivername.startswith("postgresql"):
        raise PreflightError(f"REACT_DATABASE__URL {shown!r}: expected a postgresql:// URL")
    libpq = parsed.set(drivername="postgresql").render_as_string(hide_password=False)
    try:
        psycopg.connect(libpq, connect_timeout=CONNECT_TIMEOUT_S).close()
    except psycopg.Error as exc:
        detail = " ".join(str(exc).split()) or type(exc).__name__
        if parsed.password:
            detail = detail.replace(parsed.password, "***")
        raise PreflightError(f"REACT_DATABASE__URL {shown!r}: cannot connect: {detail}") from None


def check_storage(settings: Settings) -> None:
    """What every command that opens the store needs: its state dir, and the database server when one is set."""
    check_state_dir(settings.state_dir)
    if settings.database.url is not None:
        check_database(settings.database.url)


def check_serve(settings: Settings) -> None:
    """Everything ``react-sg serve`` can check before it starts: paths, ports, then the database."""
    check_state_dir(settings.state_dir)
    check_files(settings)
    check_http_address(settings.host, settings.port)
    # A zenoh client only connects (docker-compose.yml runs the service so, listening nowhere): leave it be.
    if settings.zenoh.enabled and settings.zenoh.mode != "client":
        check_zenoh_listen(settings.zenoh.listen)
    if settings.database.url is not None:
        check_database(settings.database.url)

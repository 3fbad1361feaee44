"""Service configuration: one pydantic-settings class, environment prefix ``REACT_`` with ``__`` nesting.

``REACT_DATABASE__URL=postgresql://...`` uses that server; without it an embedded PostgreSQL runs in
``REACT_STATE_DIR`` (default ``./var``). Tests build ``Settings`` objects directly.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class DatabaseSettings(BaseModel):
    """Where the scene graphs are stored."""

    url: str | None = Field(default=None, description="PostgreSQL URL; None starts the embedded server")
    pool_size: int = Field(default=10, ge=1, le=200)


class Settings(BaseSettings):
    """Everything the service reads from its environment."""

    model_config = SettingsConfigDict(env_prefix="REACT_", env_nested_delimiter="__", extra="ignore")

    state_dir: Path = Field(default=Path("var"), description="embedded database and other local state")
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    log_level: str = "INFO"
    default_visual_threshold: float = Field(default=1.0, gt=0)
    database: DatabaseSettings = DatabaseSettings()

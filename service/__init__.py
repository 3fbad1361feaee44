"""The composition root: settings, FastAPI app, zenoh ingestion, CLI and web viewer."""

__version__ = "0.1.0"

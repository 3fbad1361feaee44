"""The composition root: settings, FastAPI app, zenoh ingestion, CLI and web viewer."""

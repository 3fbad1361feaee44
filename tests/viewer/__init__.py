"""Browser tests of the web viewer."""

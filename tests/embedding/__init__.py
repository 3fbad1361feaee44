"""Tests of matcher.embedding (a package so its module names cannot clash with other test folders)."""

"""Errors the matcher raises on input it cannot trust; each names the offending field and value."""


class MatcherError(Exception):
    """Base class of every matcher error."""


class InvalidInputError(MatcherError, ValueError):
    """An input value is malformed: NaN/inf, wrong shape, mismatched embedding dimension, bad parameter."""

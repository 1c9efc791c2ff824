"""Quoting values from documents in messages, short enough to read."""

from __future__ import annotations

QUOTE_LIMIT = 80


def quote(value: object, limit: int = QUOTE_LIMIT) -> str:
    """repr(value), cut to `limit` characters: a megabyte attribute must not become a megabyte
    warning."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"

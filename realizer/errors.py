"""The one error type of the realizer's public API."""

from __future__ import annotations

CODES = (
    "unknown_character",
    "duplicate_character",
    "unknown_pawn",
    "bad_skeleton",
    "bad_value",
    "limit",
    "bad_bml",
)


class WorldError(ValueError):
    """A request the world cannot carry out; `code` is one of `CODES`, the message says what
    was wrong and what was expected."""

    def __init__(self, code: str, message: str) -> None:
        if code not in CODES:
            raise ValueError(f"unknown WorldError code {code!r}; expected one of {CODES}")
        super().__init__(message)
        self.code = code
        self.message = message

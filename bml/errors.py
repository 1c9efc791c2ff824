"""The one error type of bml/: a BML document that cannot run at all."""

from __future__ import annotations

# The warningFeedback type constants of BML 1.0 (OpenBMLParser BMLWarningFeedback.java).
PARSING_FAILURE = "PARSING_FAILURE"
NO_SUCH_TARGET = "NO_SUCH_TARGET"
IMPOSSIBLE_TO_SCHEDULE = "IMPOSSIBLE_TO_SCHEDULE"
BEHAVIOR_TYPE_NOT_SUPPORTED = "BEHAVIOR_TYPE_NOT_SUPPORTED"
CUSTOM_BEHAVIOUR_NOT_SUPPORTED = "CUSTOM_BEHAVIOUR_NOT_SUPPORTED"
CUSTOM_ATTRIBUTE_NOT_SUPPORTED = "CUSTOM_ATTRIBUTE_NOT_SUPPORTED"
CANNOT_CREATE_BEHAVIOR = "CANNOT_CREATE_BEHAVIOR"

WARNING_TYPES = (
    PARSING_FAILURE,
    NO_SUCH_TARGET,
    IMPOSSIBLE_TO_SCHEDULE,
    BEHAVIOR_TYPE_NOT_SUPPORTED,
    CUSTOM_BEHAVIOUR_NOT_SUPPORTED,
    CUSTOM_ATTRIBUTE_NOT_SUPPORTED,
    CANNOT_CREATE_BEHAVIOR,
)


class BMLError(Exception):
    """A whole BML block was rejected.

    `type` is one of the warningFeedback types (usually PARSING_FAILURE or IMPOSSIBLE_TO_SCHEDULE);
    `message` says what was wrong and what was expected; `block_id` is the block's id when it was
    read before the failure; `line` and `column` locate the problem in the document when known.
    """

    def __init__(
        self,
        type: str,
        message: str,
        *,
        block_id: str | None = None,
        line: int | None = None,
        column: int | None = None,
    ) -> None:
        self.type = type
        self.message = message
        self.block_id = block_id
        self.line = line
        self.column = column
        super().__init__(str(self))

    def __str__(self) -> str:
        where = ""
        if self.line is not None:
            where = f" (line {self.line}" + (
                f", column {self.column})" if self.column is not None else ")"
            )
        return f"{self.type}: {self.message}{where}"

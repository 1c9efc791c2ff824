"""Feedback records: one BML feedback element each, with what a server needs to route it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from bml import feedback as bml_feedback
from bml.plan import Block

FeedbackKind = Literal["block_start", "block_end", "sync", "warning", "prediction"]


@dataclass(frozen=True)
class Feedback:
    """One feedback element. `xml` is a complete BML 1.0 feedback document.

    `block_id` names the block it is about (None for a warning about no block);
    `status` is set for `block_end` ("complete" or "interrupted") and for the warning
    of a block refused as a whole ("rejected": it was never queued and gets no other feedback).
    """

    character: str
    xml: str
    kind: FeedbackKind
    block_id: str | None = None
    status: str | None = None


def block_start(character: str, block_id: str, global_time: float) -> Feedback:
    """blockProgress `<block>:start`."""
    xml = bml_feedback.block_progress(block_id, "start", global_time, character)
    return Feedback(character, xml, "block_start", block_id)


def block_end(character: str, block_id: str, global_time: float, status: str) -> Feedback:
    """blockProgress `<block>:end`; `status` says how the block ended."""
    xml = bml_feedback.block_progress(block_id, "end", global_time, character)
    return Feedback(character, xml, "block_end", block_id, status)


def sync(
    character: str, block_id: str, behaviour_id: str, name: str, local: float, global_time: float
) -> Feedback:
    """syncPointProgress `<block>:<behaviour>:<sync>` at block-local `local` seconds."""
    xml = bml_feedback.sync_point_progress(
        block_id, behaviour_id, name, local, global_time, character
    )
    return Feedback(character, xml, "sync", block_id)


def warning(
    character: str,
    type_: str,
    id_: str,
    text: str,
    block_id: str | None,
    status: str | None = None,
) -> Feedback:
    """warningFeedback of BML type `type_` about `id_` ("block" or "block:behaviour");
    `status` "rejected" when the whole block was refused and never queued."""
    xml = bml_feedback.warning_feedback(type_, id_, text, character)
    return Feedback(character, xml, "warning", block_id, status)


def prediction(
    character: str,
    block: Block,
    global_start: float,
    realized: Mapping[str, Mapping[str, float]] | None = None,
) -> Feedback:
    """predictionFeedback for a block that starts at `global_start`; `realized` gives, by
    behaviour id, the sync times the realizer predicts in place of the schedule's."""
    xml = bml_feedback.prediction_feedback(block, global_start, character, realized)
    return Feedback(character, xml, "prediction", block.id)

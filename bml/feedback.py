"""BML 1.0 feedback documents: blockProgress, syncPointProgress, predictionFeedback,
warningFeedback. Each builder returns one well-formed element in the BML 1.0 namespace."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Literal

from lxml import etree

from bml.names import BML_NS
from bml.plan import Block

# Characters XML 1.0 cannot carry at all; text from bad input may contain them.
_NOT_XML = re.compile("[^\u0009\u000a\u000d\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def _clean(text: str) -> str:
    return _NOT_XML.sub("\ufffd", text)


def format_time(seconds: float, *, name: str = "time") -> str:
    """Seconds with millisecond-and-a-bit precision and no trailing zeros ("1.25", "10")."""
    if not math.isfinite(seconds):
        raise ValueError(f"{name} must be a finite number of seconds, got {seconds!r}")
    text = f"{seconds:.4f}".rstrip("0").rstrip(".")
    return "0" if text in ("", "-0") else text


def _element(tag: str, attrs: dict[str, str], character_id: str | None) -> etree._Element:
    el = etree.Element(f"{{{BML_NS}}}{tag}", nsmap={None: BML_NS})
    for key, value in attrs.items():
        el.set(key, _clean(value))
    if character_id is not None:
        el.set("characterId", _clean(character_id))
    return el


def _string(el: etree._Element) -> str:
    return etree.tostring(el, encoding="unicode")


def block_progress(
    block_id: str,
    phase: Literal["start", "end"],
    global_time: float,
    character_id: str | None = None,
) -> str:
    """`<blockProgress id="bml1:start" globalTime=".."/>`."""
    if phase not in ("start", "end"):
        raise ValueError(f"phase must be 'start' or 'end', got {phase!r}")
    attrs = {
        "id": f"{block_id}:{phase}",
        "globalTime": format_time(global_time, name="global_time"),
    }
    return _string(_element("blockProgress", attrs, character_id))


def sync_point_progress(
    block_id: str,
    behaviour_id: str,
    sync: str,
    time: float,
    global_time: float,
    character_id: str | None = None,
) -> str:
    """`<syncPointProgress id="bml1:gaze1:ready" time=".." globalTime=".."/>`; `time` is
    block-local."""
    attrs = {
        "id": f"{block_id}:{behaviour_id}:{sync}",
        "time": format_time(time),
        "globalTime": format_time(global_time, name="global_time"),
    }
    return _string(_element("syncPointProgress", attrs, character_id))


def warning_feedback(type: str, id: str, text: str, character_id: str | None = None) -> str:
    """`<warningFeedback id="bml1:gaze2" type="..">readable text</warningFeedback>`; `id` is the
    block id, or block:behaviour when one behaviour was dropped."""
    el = _element("warningFeedback", {"id": id, "type": type}, character_id)
    el.text = _clean(text)
    return _string(el)


def prediction_feedback(
    block: Block,
    global_start: float,
    character_id: str | None = None,
    realized: Mapping[str, Mapping[str, float]] | None = None,
) -> str:
    """`<predictionFeedback>`: the block's `globalStart`/`globalEnd`, then one element per
    behaviour with its predicted sync times, block-local as in OpenBMLParser (sync references
    from the block start); a speech's marks are `<sync id=".." ref="t"/>` in its `<text>`.
    `realized` maps behaviour ids to the sync times a realizer predicts in place of the
    scheduled ones (a gaze's `ready` from its geometry)."""
    root = _element("predictionFeedback", {}, character_id)
    start = format_time(global_start, name="global_start")
    end = format_time(global_start + block.end, name="global_start")
    etree.SubElement(
        root, f"{{{BML_NS}}}bml", {"id": _clean(block.id), "globalStart": start, "globalEnd": end}
    )
    for beh in block.behaviours:
        el = etree.SubElement(root, f"{{{BML_NS}}}{beh.kind}")
        el.set("id", _clean(f"{block.id}:{beh.id}"))
        if beh.head is not None:
            el.set("lexeme", beh.head.lexeme)
        target = beh.gaze.target if beh.gaze is not None else None
        if target is not None and target.text:
            el.set("target", _clean(target.text))
        marks = beh.speech.marks if beh.speech is not None else {}
        own = realized.get(beh.id, {}) if realized else {}
        for sync, local in beh.sync.items():
            if sync not in marks:
                el.set(sync, format_time(own.get(sync, local)))
        if beh.speech is not None:
            text = etree.SubElement(el, f"{{{BML_NS}}}text")
            text.text = _clean(beh.speech.text)
            for mark, local in marks.items():
                etree.SubElement(
                    text, f"{{{BML_NS}}}sync", {"id": _clean(mark), "ref": format_time(local)}
                )
    return _string(root)

"""Gazes a later gaze of the same block hides completely (BMLRealizerTester testgazeoverlap)."""

from __future__ import annotations

import math

from bml.names import key_index
from bml.plan import GazeSpec
from bml.schedule import Draft


def _interval(d: Draft, times: dict[str, float]) -> tuple[float, float]:
    spec = d.spec
    assert isinstance(spec, GazeSpec)
    return times["start"], math.inf if spec.permanent else times["end"]


def covers(later: Draft, earlier: Draft, times: dict[str, dict[str, float]]) -> bool:
    """True if `later` (later in the document) drives every key of `earlier` at full weight
    for all of its time, lying above it as the realizer layers them."""
    a, b = later.spec, earlier.spec
    assert isinstance(a, GazeSpec) and isinstance(b, GazeSpec)
    if a.handle is not None or b.handle is not None or a.fade_in is not None:
        # A handled gaze can be faded back in later, and a later one may retarget a controller
        # whose keys only the realizer knows; a fading-in gaze lets the earlier one show.
        return False
    if any(k.blend is not None and k.blend < 1.0 for k in a.keys.values()):
        return False
    if a.permanent and not b.permanent:
        # The rest gaze (a gazeShift, a persisting SmartBody gaze) lies below every temporary
        # gaze, whatever the document order.
        return False
    if key_index(a.low) > key_index(b.low) or key_index(a.high) < key_index(b.high):
        return False
    a_start, a_end = _interval(later, times[later.id])
    b_start, b_end = _interval(earlier, times[earlier.id])
    # Gazes layer in the order they start; only at the same start does the later element go
    # above. One written later but starting earlier lies below the earlier one once it starts.
    return abs(a_start - b_start) <= 1e-9 and a_end >= b_end - 1e-9


def covered_gazes(
    drafts: list[Draft], times: dict[str, dict[str, float]]
) -> list[tuple[Draft, Draft]]:
    """(hidden gaze, the later gaze hiding it) for each gaze that could never be seen."""
    gazes = [d for d in drafts if d.kind in ("gaze", "gazeShift")]
    out: list[tuple[Draft, Draft]] = []
    kept: list[Draft] = []
    for d in reversed(gazes):
        by = next((k for k in kept if covers(k, d, times)), None)
        if by is None:
            kept.append(d)
        else:
            out.append((d, by))
    return list(reversed(out))

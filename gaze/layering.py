"""Stacking controller slots over an underlying pose (paper 3.2.6 and 3.2.2 layering).

Slots of one character apply in `order`; each blends its absolute local rotation over what is
below it by its weight. Closed form, with no loop over layers: the slot at position l keeps
w_l * prod over the slots above of (1 - w_k), the base pose keeps prod over all of (1 - w_k),
and the result is the sign-aligned, normalized weighted sum (exact for 0/1 weights).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gaze import quat
from gaze.quat import Array


@dataclass(frozen=True)
class LayerPlan:
    """Where each of M slots goes in a dense (U rows, depth, ...) stack, bottom first."""

    rows: np.ndarray  # (U,) distinct character rows
    sort: np.ndarray  # (M,) the slots in stacking order
    seg: np.ndarray  # (M,) position of each slot's row in `rows`
    rank: np.ndarray  # (M,) the slot's place in its row's stack, 0 = lowest order
    depth: int
    dense: bool  # one slot per row, the slots already in row order: no gathers needed


def layer_plan(rows: np.ndarray, order: np.ndarray, layer: np.ndarray) -> LayerPlan:
    """The stacking of slots `(M,)` by row, then `order`, then layer index."""
    if len(rows) and quat.every(rows[1:] > rows[:-1]):
        # One slot per row, in row order (a crowd's usual batch): the plan without sorting.
        positions = np.arange(len(rows))
        return LayerPlan(rows, positions, positions, np.zeros(len(rows), dtype=np.int64), 1, True)
    sort = np.lexsort((layer, order, rows))
    ranked = rows[sort]
    # The runs of equal rows in sorted order (np.unique would sort them again).
    start = np.flatnonzero(np.concatenate((ranked[:1] == ranked[:1], ranked[1:] != ranked[:-1])))
    uniq = ranked[start]
    counts = np.diff(np.append(start, len(ranked)))
    seg_sorted = np.repeat(np.arange(len(uniq)), counts)
    rank_sorted = np.arange(len(rows)) - start[seg_sorted]
    seg = np.empty(len(rows), dtype=np.int64)
    rank = np.empty(len(rows), dtype=np.int64)
    seg[sort] = seg_sorted
    rank[sort] = rank_sorted
    depth = int(counts.max()) if len(rows) else 0
    dense = depth == 1 and bool(np.all(sort == np.arange(len(rows))))
    return LayerPlan(uniq, sort, seg, rank, depth, dense)


def blend_layers(
    plan: LayerPlan, alpha: Array, rot: Array, base: Array
) -> tuple[np.ndarray, Array]:
    """Blend M slot outputs over their characters' base rotations.

    `alpha` `(M, K)` are the slots' weights per joint, `rot` `(M, K, 4)` their rotations,
    `base` `(C, K, 4)` the rotations below (for a dense plan, also just its rows
    `(U, K, 4)`). Returns the distinct rows `(U,)` and their blended rotations `(U, K, 4)`.
    """
    n_u, k = len(plan.rows), alpha.shape[1]
    if plan.depth == 1:  # one slot per row: a single blend, no stacking
        # The same arithmetic as the stacked case below, so batch contents never change a bit.
        if plan.dense:
            a, r = alpha, rot
        else:
            a, r = quat.take(alpha, plan.sort), quat.take(rot, plan.sort)
        b = base if plan.dense and n_u == len(base) else quat.take(base, plan.rows)
        sign = np.copysign(a, quat.dot(r, b))  # a >= 0 takes the dot's sign
        return plan.rows, quat.normalize((quat.ONE - a)[..., None] * b + sign[..., None] * r)
    a = np.zeros((n_u, plan.depth, k), dtype=alpha.dtype, order="F")
    r = np.zeros((n_u, plan.depth, k, 4), dtype=rot.dtype, order="F")  # as the depth-1 path
    a[plan.seg, plan.rank] = alpha
    r[plan.seg, plan.rank] = rot
    b = quat.take(base, plan.rows)
    keep_from = np.cumprod((1.0 - a)[:, ::-1], axis=1)[:, ::-1]
    above = np.concatenate((keep_from[:, 1:], np.ones((n_u, 1, k), dtype=a.dtype)), axis=1)
    weights = a * above
    sign = np.copysign(weights, quat.dot(r, b[:, None]))
    total = keep_from[:, 0, :, None] * b + np.sum(sign[..., None] * r, axis=1)
    return plan.rows, quat.normalize(total)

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


def layer_plan(rows: np.ndarray, order: np.ndarray, layer: np.ndarray) -> LayerPlan:
    """The stacking of slots `(M,)` by row, then `order`, then layer index."""
    sort = np.lexsort((layer, order, rows))
    uniq, start, counts = np.unique(rows[sort], return_index=True, return_counts=True)
    seg_sorted = np.repeat(np.arange(len(uniq)), counts)
    rank_sorted = np.arange(len(rows)) - start[seg_sorted]
    seg = np.empty(len(rows), dtype=np.int64)
    rank = np.empty(len(rows), dtype=np.int64)
    seg[sort] = seg_sorted
    rank[sort] = rank_sorted
    return LayerPlan(uniq, sort, seg, rank, int(counts.max()) if len(rows) else 0)


def blend_layers(
    plan: LayerPlan, alpha: Array, rot: Array, base: Array
) -> tuple[np.ndarray, Array]:
    """Blend M slot outputs over their characters' base rotations.

    `alpha` `(M, K)` are the slots' weights per joint, `rot` `(M, K, 4)` their rotations,
    `base` `(C, K, 4)` the rotations below. Returns the distinct rows `(U,)` and their
    blended rotations `(U, K, 4)`.
    """
    n_u, k = len(plan.rows), alpha.shape[1]
    if plan.depth == 1:  # one slot per row: a single blend, no stacking
        # The same arithmetic as the stacked case below, so batch contents never change a bit.
        a, r = alpha[plan.sort], rot[plan.sort]
        b = base[plan.rows]
        sign = np.where(quat.dot(r, b) < 0.0, -a, a)
        return plan.rows, quat.normalize((1.0 - a)[..., None] * b + sign[..., None] * r)
    a = np.zeros((n_u, plan.depth, k))
    r = np.zeros((n_u, plan.depth, k, 4))
    a[plan.seg, plan.rank] = alpha
    r[plan.seg, plan.rank] = rot
    b = base[plan.rows]
    keep_from = np.cumprod((1.0 - a)[:, ::-1], axis=1)[:, ::-1]
    above = np.concatenate((keep_from[:, 1:], np.ones((n_u, 1, k))), axis=1)
    weights = a * above
    sign = np.where(quat.dot(r, b[:, None]) < 0.0, -weights, weights)
    total = keep_from[:, 0, :, None] * b + np.sum(sign[..., None] * r, axis=1)
    return plan.rows, quat.normalize(total)

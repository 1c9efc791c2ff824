"""Stacking controller slots over an underlying pose (paper 3.2.6 and 3.2.2 layering).

Slots of one character apply in `order`; each blends its absolute local rotation over what is
below it by its weight. Closed form, with no loop over layers: the slot at position l keeps
w_l * prod over the slots above of (1 - w_k), the base pose keeps prod over all of (1 - w_k),
and the result is the sign-aligned, normalized weighted sum (exact for 0/1 weights).
"""

from __future__ import annotations

import numpy as np

from gaze import quat
from gaze.quat import Array


def blend_layers(
    rows: np.ndarray,
    order: np.ndarray,
    layer: np.ndarray,
    alpha: Array,
    rot: Array,
    base: Array,
) -> tuple[np.ndarray, Array]:
    """Blend M slot outputs over their characters' base rotations.

    `rows`, `order`, `layer` `(M,)` identify the slots; `alpha` `(M, K)` their weights per
    joint, `rot` `(M, K, 4)` their rotations; `base` `(C, K, 4)` the rotations below. Returns
    the distinct rows `(U,)` and their blended rotations `(U, K, 4)`.
    """
    sort = np.lexsort((layer, order, rows))
    rows_s = rows[sort]
    uniq, start, counts = np.unique(rows_s, return_index=True, return_counts=True)
    n_u, k = len(uniq), alpha.shape[1]
    seg = np.repeat(np.arange(n_u), counts)
    rank = np.arange(len(rows)) - start[seg]
    depth = int(counts.max())
    a = np.zeros((n_u, depth, k))
    r = np.zeros((n_u, depth, k, 4))
    a[seg, rank] = alpha[sort]
    r[seg, rank] = rot[sort]
    b = base[uniq]
    keep_from = np.cumprod((1.0 - a)[:, ::-1], axis=1)[:, ::-1]
    above = np.concatenate((keep_from[:, 1:], np.ones((n_u, 1, k))), axis=1)
    weights = a * above
    sign = np.where(np.sum(r * b[:, None], axis=-1) < 0.0, -1.0, 1.0)
    total = keep_from[:, 0, :, None] * b + np.sum((weights * sign)[..., None] * r, axis=1)
    return uniq, quat.normalize(total)

"""The forward-ray solve (paper 3.1, Figure 1): turn a joint so its forward ray meets a target.

A joint's forward ray starts at `origin` (the point in front of the eyes, relative to the joint
centre, in the joint's own frame) and runs along +Z. Rotating the joint about its centre by R
moves the ray; R is chosen as the shortest rotation taking the point of the ray at the target's
distance onto the target, which puts the target exactly on the turned ray.
"""

from __future__ import annotations

import numpy as np

from gaze import quat
from gaze.quat import EPS, Array

# Inside BUFFER times the ray's distance from the centre the aim fades to a plain direction
# aim (SmartBody's buffer zone, me_ct_gaze_alg.cpp, buffer_ratio 0.2).
BUFFER = 1.2

# Targets closer than this to a joint centre (meters) give no direction: the joint aims ahead.
MIN_DISTANCE = 1e-6


def aim(target: Array, origin: Array) -> Array:
    """Rotations `(..., 4)` making the ray (`origin` `(..., 3)`, +Z) meet `target` `(..., 3)`.

    Both are in the frame the rotation is expressed in (the parent's), relative to the joint
    centre. A target nearer the centre than the ray itself cannot be met: there the solve
    blends into pointing +Z at the target, continuously.
    """
    r2 = origin[..., 0] ** 2 + origin[..., 1] ** 2
    d2 = np.sum(target * target, axis=-1)
    d = np.sqrt(d2)
    s = np.sqrt(np.maximum(d2 - r2, 0.0))
    on_ray = np.stack((origin[..., 0], origin[..., 1], s), axis=-1)
    on_ray /= np.maximum(np.sqrt(r2 + s * s), EPS)[..., None]
    r = np.sqrt(r2)
    lam = np.clip((BUFFER * r - d) / np.maximum((BUFFER - 1.0) * r, EPS), 0.0, 1.0)
    u = (1.0 - lam)[..., None] * on_ray
    u[..., 2] += lam
    far = (d > MIN_DISTANCE)[..., None]
    return quat.between(u, np.where(far, target, u))

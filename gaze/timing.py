"""The time hint (paper 3.2.4): a head speed that completes a gaze shift in about T seconds."""

from __future__ import annotations

import numpy as np

from gaze import quat
from gaze.limits import HEADING, PITCH_DOWN, PITCH_UP, swing_twist
from gaze.motion import SMOOTH_RATE_REF
from gaze.quat import Array


def smoothing_lag(keep: Array) -> Array:
    """Time constant (s) of the decaying average with per-30 Hz-frame retention `keep`."""
    safe = np.clip(keep, 1e-12, 1.0 - 1e-12)
    return np.where(keep > 0.0, 1.0 / (SMOOTH_RATE_REF * np.log(1.0 / safe)), 0.0)


def hint_head_speed(
    to_target: Array, weights: Array, limits: Array, keep: Array, hint: Array
) -> Array:
    """Head speed (rad/s) `(n,)` for shifts that should take `hint` `(n,)` seconds.

    `to_target` `(n, 3)`: the way to the target in the head's frame (so the shift splits
    into the head's own pitch and heading, whichever way the character is turned);
    `weights` `(n, B)` task weights of the body joints (0 = inactive), `limits` `(n, B, 4)`,
    `keep` `(n, B)` their smoothing. The head speed is the head's speed relative to the body
    (paper 3.2.4). At rest each joint has turned its task weight's share of what the joints
    below it left (3.2.1), so the head travels 1 - prod(1 - w) of the angle, capped by the
    joints' limits; the speed covers that in the hint minus the smoothing lag.
    """
    swing = quat.between(np.array([0.0, 0.0, 1.0]), to_target)  # the head looks down its +Z
    sx, sy, _ = swing_twist(swing)
    theta = np.sqrt(sx * sx + sy * sy)
    share = 1.0 - np.prod(1.0 - weights, axis=-1)
    a = np.where(sx[:, None] > 0.0, limits[..., PITCH_DOWN], limits[..., PITCH_UP])
    b = limits[..., HEADING]
    c = np.where(theta > 1e-9, sx / np.maximum(theta, 1e-9), 1.0)[:, None]
    s = np.where(theta > 1e-9, sy / np.maximum(theta, 1e-9), 0.0)[:, None]
    reach = a * b / np.maximum(np.sqrt((b * c) ** 2 + (a * s) ** 2), 1e-12)
    travel = np.minimum(share * theta, np.sum(np.where(weights > 0.0, reach, 0.0), axis=-1))
    lag = np.max(np.where(weights > 0.0, smoothing_lag(keep), 0.0), axis=-1)
    available = np.maximum(hint - lag, 0.5 * hint)
    return np.maximum(travel / available, np.radians(1.0))

"""Blinks and eyelids as pure functions: blink timing and kinematics, gaze-evoked blink
probability, the upper lid's follow of eye pitch, and eye angles as look weights.

Times in seconds, angles in degrees (positive pitch looks down, positive heading turns to the
character's left: docs/conventions.md). Every function takes and returns arrays `(...)`
elementwise; none keeps state. Sources: gaze-physiology.md §4 and the bands of §5.5.
"""

from __future__ import annotations

import numpy as np

from gaze.defaults import HUMAN_LIMITS
from gaze.keys import Key

# --- spontaneous blinks ----------------------------------------------------------------

# Bentivoglio et al. 1997 (Mov Disord 12:1028): 17 blinks/min at rest, 26 in conversation.
REST_RATE_PER_MIN = 17.0
# Bentivoglio et al. 1997: inter-blink intervals are log-normal; their spread is wide, and a CV
# of 0.7 (sigma 0.63 in log units) keeps Doughty 2001's 95 % range of primary-gaze rates
# (8-21/min) around the mean (a fit of this project, not a published figure).
INTERVAL_CV = 0.7
# A blink cannot begin before the last one has reopened: intervals are at least this long
# (design choice: a little over one blink, BLINK_S).
MIN_INTERVAL_S = 0.4

# --- blink kinematics --------------------------------------------------------------------

# Stern, Walrath & Goldstein 1984 (summary in gaze-physiology.md §4): closing ~100 ms, the
# reopening slower; Evinger et al. 1991 (IOVS 32:387): the down phase is the fast one.
CLOSE_S = 0.08
CLOSED_S = 0.02
OPEN_S = 0.18
BLINK_S = CLOSE_S + CLOSED_S + OPEN_S

# --- gaze-evoked blinks ------------------------------------------------------------------

# Evinger et al. 1994 (Exp Brain Res 100:337): orbicularis activity with 97 % of gaze shifts
# over 33 deg, beginning with the movement; none is added below 15 deg (band B3: near baseline
# there), and the probability rises linearly in between (design choice).
EVOKED_FULL_DEG = 33.0
EVOKED_FULL_P = 0.97
EVOKED_NONE_DEG = 15.0

# --- lid follow ----------------------------------------------------------------------------

# Becker & Fuchs 1988: downward lid saccades match the eye's amplitude; upward ones are often
# smaller. Gains of the upper lid's pitch on the eye's pitch.
LID_GAIN_DOWN = 1.0
LID_GAIN_UP = 0.8
# Read et al. 2006 (Optom Vis Sci): the palpebral aperture narrows from 9.7 to 6.4 mm at 40 deg
# of downgaze: a closure of (9.7 - 6.4) / 9.7 over 40 deg, per degree.
NARROWING_PER_DEG = (9.7 - 6.4) / 9.7 / 40.0

# --- look weights -----------------------------------------------------------------------------

# A look weight is 1 at the human eye's range (gaze.defaults.HUMAN_LIMITS, from the
# oculomotor range of Eye (Lond) 2019): up 30, down 40, in and out 45 deg.
LOOK_UP_DEG, LOOK_DOWN_DEG, LOOK_SIDE_DEG = (HUMAN_LIMITS[Key.EYES][i] for i in (0, 1, 2))


def interval_params(
    rate_per_min: float = REST_RATE_PER_MIN, cv: float = INTERVAL_CV
) -> tuple[float, float]:
    """(mu, sigma) of the log-normal inter-blink interval (s) with mean 60 / rate and `cv`."""
    # Log-normal moments: mean = exp(mu + sigma^2 / 2), CV^2 = exp(sigma^2) - 1.
    sigma2 = np.log1p(cv * cv)
    return float(np.log(60.0 / rate_per_min) - sigma2 / 2.0), float(np.sqrt(sigma2))


def interval_s(normal: np.ndarray, mu: float, sigma: float) -> np.ndarray:
    """Inter-blink intervals (s) from standard normal draws `(...)`, at least MIN_INTERVAL_S."""
    # Bentivoglio et al. 1997: log-normal intervals.
    return np.maximum(np.exp(mu + sigma * normal), MIN_INTERVAL_S)


def smooth_step(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress 0..1 at normalised time s (clipped to 0..1)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def envelope(
    t: np.ndarray | float,
    start: np.ndarray,
    peak: np.ndarray,
    relax: np.ndarray,
    end: np.ndarray,
) -> np.ndarray:
    """Weight 0..1 of a face action at time t: a minimum-jerk rise from `start` to `peak`, 1
    until `relax`, a minimum-jerk fall to 0 at `end` (all `(...)`; 0 outside [start, end])."""
    rise = np.where(peak > start, (t - start) / np.maximum(peak - start, 1e-9), 1.0)
    fall = np.where(end > relax, (end - t) / np.maximum(end - relax, 1e-9), 1.0)
    inside = (t >= start) & (t <= end)
    return np.where(inside, np.minimum(smooth_step(rise), smooth_step(fall)), 0.0)


def blink_closure(since: np.ndarray) -> np.ndarray:
    """Lid closure 0..1 of a blink begun `since` s ago `(...)`: closing in CLOSE_S, closed for
    CLOSED_S, reopening in OPEN_S (Stern et al. 1984; Evinger et al. 1991)."""
    zero = np.zeros_like(since, dtype=float)
    return envelope(since, zero, zero + CLOSE_S, zero + CLOSE_S + CLOSED_S, zero + BLINK_S)


def evoked_probability(amplitude_deg: np.ndarray) -> np.ndarray:
    """Probability that a gaze shift of `amplitude_deg` `(...)` brings a blink with it."""
    # Evinger et al. 1994: 97 % of shifts over 33 deg; ramp from 15 deg (design choice).
    ramp = (amplitude_deg - EVOKED_NONE_DEG) / (EVOKED_FULL_DEG - EVOKED_NONE_DEG)
    return EVOKED_FULL_P * np.clip(ramp, 0.0, 1.0)


def lid_pitch(eye_pitch: np.ndarray) -> np.ndarray:
    """The upper lid's pitch (deg, positive down) for the eye's `(...)`, at the same instant."""
    # Becker & Fuchs 1988: lid and eye share position and time course (the lid ~5 ms later).
    return np.where(eye_pitch > 0.0, LID_GAIN_DOWN, LID_GAIN_UP) * eye_pitch


def downgaze_narrowing(eye_pitch: np.ndarray) -> np.ndarray:
    """Extra lid closure 0..1 (eyeBlink) from looking down `eye_pitch` deg `(...)`."""
    # Read et al. 2006: aperture 9.7 mm in primary gaze, 6.4 mm at 40 deg down.
    return np.clip(NARROWING_PER_DEG * eye_pitch, 0.0, 1.0)


def look_weight(angle_deg: np.ndarray, range_deg: float) -> np.ndarray:
    """A look channel's weight: clip(angle / range, 0, 1), elementwise `(...)`."""
    return np.clip(angle_deg / range_deg, 0.0, 1.0)
